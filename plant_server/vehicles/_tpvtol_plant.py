"""The tPVTOL's simulation: a ``StatePlant`` of ``tpvtol.dynamics`` whose position fix comes
at a rate of its own, read at each fix instant and held in between with its age."""

from __future__ import annotations

from plant_server.plant import Actuators, StatePlant
from plant_server.sensors import Channel, streams
from plant_server.vehicles.tpvtol import (
    FIX_SENSORS,
    IMU_SENSORS,
    body_position,
    dynamics,
    hover,
    specific_force,
    upset,
)


class TpvtolPlant(StatePlant):
    """``StatePlant`` with the fix at its own rate. The IMU and the encoder are read every
    sample; the fix at every ``fix_period_ns`` (not while a ``position_fix:off`` fault lasts),
    and each sample carries the newest one and ``fix_age_s``. The flight software sees a fix
    that is merely not new as a finite, older value, never as a gap."""

    def __init__(self, *args, fix_sensors: dict, fix_period_ns: int, **kw):
        super().__init__(*args, **kw)
        self.fix_sensors = fix_sensors
        self.fix_period_ns = fix_period_ns
        self.fix: dict[str, float] = {}
        self.fix_t_ns = 0

    def sample(self):
        seq = self.sample_seq
        self.sample_seq += 1
        values = self.read_sensors(self.sensors)
        faults = self.faults
        lost = faults.active and faults.get("position_fix:off")
        if not self.fix or (self.t_ns % self.fix_period_ns == 0 and not lost):
            self.fix = self.read_sensors(self.fix_sensors)
            self.fix_t_ns = self.t_ns
        values.update(self.fix, fix_age_s=(self.t_ns - self.fix_t_ns) * 1e-9)
        if faults.active and faults.get("sample:drop"):
            return None
        return self.sample_type(seq=seq, t_ns=self.t_ns, **values)


def build(spec, sc) -> TpvtolPlant:
    """The plant of a tPVTOL scenario, in hover at its initial state (eq. 15)."""
    p = spec.params(sc)
    t = sc.timing
    period = 1.0 / t.imu_rate_hz
    r, cam = sc.rotors, sc.camera_motor
    acts = Actuators([r.thrust_limit_n, r.thrust_limit_n, cam.torque_limit_n_m],
                     [r.rate_limit_n_s, r.rate_limit_n_s, cam.rate_limit_n_m_s],
                     [r.time_constant_s, r.time_constant_s, cam.time_constant_s],
                     t.physics_step_ns * 1e-9)
    x0 = spec.x0(sc)
    acts.position = acts.command = hover(x0[2] - x0[0], p)
    names = IMU_SENSORS + FIX_SENSORS
    rngs = dict(zip(names, streams(sc.sensors.seed, len(names)), strict=True))

    def channel(name: str, every_s: float) -> Channel:
        return Channel(name, getattr(sc.sensors, name), rngs[name], every_s)

    last: list = [None, (0.0, 0.0)]  # the accelerometer's two axes read one derivative

    def accel(t_s, x, pos, axis):
        if last[0] != (t_s, x, pos):
            last[0], last[1] = (t_s, x, pos), specific_force(x, pos, p)
        return last[1][axis]

    sensors = {
        "gyro_rad_s": (channel("gyro_rad_s", period), lambda t_s, x, pos: x[1]),
        "accel_x_m_s2": (channel("accel_x_m_s2", period),
                         lambda t_s, x, pos: accel(t_s, x, pos, 0)),
        "accel_z_m_s2": (channel("accel_z_m_s2", period),
                         lambda t_s, x, pos: accel(t_s, x, pos, 1)),
        "theta_cb_rad": (channel("theta_cb_rad", period), lambda t_s, x, pos: x[2] - x[0]),
    }
    fix_s = 1.0 / sc.position_fix.rate_hz
    fix = {"x_fix_m": (channel("x_fix_m", fix_s), lambda t_s, x, pos: body_position(x, p)[0]),
           "z_fix_m": (channel("z_fix_m", fix_s), lambda t_s, x, pos: body_position(x, p)[1])}
    return TpvtolPlant(sc, dynamics, p, x0, acts, spec.input_name, sensors, spec.sample,
                       spec.truth, spec.truth_fields, ends=upset, fix_sensors=fix,
                       fix_period_ns=1_000_000_000 // sc.position_fix.rate_hz)
