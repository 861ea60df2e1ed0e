"""The rocket's simulation: 3-DOF point-mass flight plus 1-DOF roll, integrated with a fixed
step.

Equations (thesis ch. 2 and 4; flat earth, velocity frame, zero angle of attack)::

    dV/dt     = (T - D) / m - g sin(gamma)          D = qbar S CD(M),  qbar = rho V^2 / 2
    dgamma/dt = -(g / V) cos(gamma)                 (held at the launch angle on the rail)
    dx/dt     = V cos(gamma),   dh/dt = V sin(gamma)
    dp/dt     = qbar / I1 * ( -(l^2 S_stab / (2 V)) Clp p + sign * l_a S_a Cl_da delta + e )
    dphi/dt   = p
    T         = T_sl(t) + (P_sl - P(h)) A_exit      (back-pressure correction, while burning)
    I1        = m r^2 / 2                           (homogeneous cylinder, updated with mass)

``Clp = (Cl_alpha + Cd0) Cr / (24 S_stab) (1 + 3 lambda)`` is positive; the minus sign in the
roll equation makes the damping moment oppose p. ``qbar / (2V)`` is written ``rho V / 4`` so the
term stays finite on the pad.

The roll channel can instead be an identified transfer function (scenario ``[roll_tf]``), and
the atmosphere KSP's exponential one. ``delta`` is the servo's position, not the command
(``[servo]``); what the flight software reads comes from the sensor models (``sensors.py``);
faults are scheduled by ``faults.py``.

The plant owns simulated time (``plant_server.plant.Plant``): ``advance(fins, steps)`` integrates
a whole number of fixed steps (classical RK4, compiled, in ``_rocket_kernel.py``) and nothing
here reads a clock.
"""

from __future__ import annotations

import math

import numpy as np

from bridge.wire.atmosphere import _BASES
from bridge.wire.contract import FaultEvent
from plant_server.aero import read_drag_table
from plant_server.faults import FaultSchedule
from plant_server.motor import read_eng
from plant_server.plant import Plant
from plant_server.sensors import Baro, Inertial, PitotProbe, streams
from plant_server.vehicles import _rocket_kernel as kn
from plant_server.vehicles.rocket import ImuSample, RocketScenario, Roll, VehicleTruth

G = kn.G


class RocketPlant(Plant):
    """The rocket of a scenario: physics, sensors, fin servos and fault injection.
    Not thread-safe; one owner steps it."""

    def __init__(self, sc: RocketScenario):
        self.sc = sc
        v, m = sc.vehicle, sc.motor
        self.curve = read_eng(m.thrust_curve)
        drag = read_drag_table(sc.aero.drag_table)
        self.step_ns = sc.timing.physics_step_ns
        k = np.zeros(kn.N_PARAM)
        k[kn.K_WET], k[kn.K_DRY], k[kn.K_BURN] = v.wet_mass_kg, v.dry_mass_kg, m.burn_time_s
        k[kn.K_EXIT_AREA] = m.nozzle_exit_area_m2
        k[kn.K_REF_AREA] = v.reference_area_m2
        k[kn.K_RAIL] = v.launch_rail_m
        k[kn.K_RADIUS] = v.outer_diameter_m / 2.0
        atm = sc.atmosphere
        k[kn.K_ATM_EXP] = 1.0 if atm.model == "exponential" else 0.0
        k[kn.K_RHO0], k[kn.K_SCALE_H] = atm.rho0_kg_m3, atm.scale_height_m
        k[kn.K_P0], k[kn.K_SOUND] = atm.p0_pa, atm.speed_of_sound_m_s
        self.tfa = np.zeros((kn.TF_MAX_ORDER, kn.TF_MAX_ORDER))
        self.tfb = np.zeros(kn.TF_MAX_ORDER)
        self.tfc = np.zeros(kn.TF_MAX_ORDER)
        self.y = np.zeros(kn.N_STATE)
        if sc.roll is not None:
            k[kn.K_DAMPING], k[kn.K_CONTROL] = roll_coefficients(sc.roll)
            k[kn.K_MISALIGN] = sc.roll.misalignment
            self.y[kn.Y_P] = sc.roll.initial_roll_rate_rad_s
        else:
            self._set_transfer_function(k, sc.roll_tf)
        self._set_servo(k, sc)
        k[kn.K_N_ACTIVE] = kn.Y_Z0 + (len(sc.roll_tf.den) - 1 if sc.roll_tf else 0)
        fc = sc.fixed_condition
        if fc is not None:
            k[kn.K_FIXED] = 1.0
            k[kn.K_FIX_MASS], k[kn.K_FIX_SPEED], k[kn.K_FIX_QBAR] = (
                fc.mass_kg, fc.speed_m_s, fc.qbar_pa)
            self.y[kn.Y_V] = fc.speed_m_s
            self.y[kn.Y_RAIL] = v.launch_rail_m  # off the rail: nothing holds the vehicle
        self.k = k
        self.curve_t = np.array(self.curve.times_s)
        self.curve_f = np.array(self.curve.thrusts_n) * m.scale  # x 1.0 is exact
        self.mach_tab = np.array(drag.mach)
        self.cd_tab = np.array(drag.cd) * sc.aero.drag_scale
        self.layers = np.array(_BASES, dtype=float)
        self.max_fin_rad = sc.fins.max_deflection_rad
        self.t_ns = 0
        self.y[kn.Y_GAMMA] = math.radians(v.launch_angle_deg)
        self.out = np.zeros(kn.N_OUT)
        self._scratch = np.zeros((5, kn.N_STATE))
        self.fin_cmd_rad = 0.0
        self.sample_seq = 0
        self.truth_seq = 0
        self.sensors = RocketSensors(sc)
        self.faults = FaultSchedule(sc.faults)
        self._last_gyro: tuple[float, float, float] | None = None
        self._body_gyro = (0.0, 0.0, 0.0)
        kn.plan(int(sc.timing.max_time_s * 1e9) // self.step_ns)  # compiled if it pays
        self._advance(0.0, 0)

    def _set_transfer_function(self, k, tf) -> None:
        a, b, c, d = controller_canonical(tf.num, tf.den)
        n = a.shape[0]
        self.tfa[:n, :n], self.tfb[:n], self.tfc[:n] = a, b[:, 0], c[0, :]
        k[kn.K_ROLL_TF] = 1.0
        k[kn.K_TF_D] = float(d[0, 0])
        k[kn.K_TF_INPUT] = 1.0 / math.radians(tf.input_unit_deg)
        k[kn.K_TF_DIST] = math.radians(tf.disturbance_deg)
        p0 = tf.initial_roll_rate_rad_s
        if p0:
            cc = self.tfc[:n]
            self.y[kn.Y_Z0:kn.Y_Z0 + n] = cc * (p0 / float(cc @ cc))  # least-norm start
        self.y[kn.Y_P] = p0

    def _set_servo(self, k, sc: RocketScenario) -> None:
        sv = sc.servo
        self.servo_step_rad = 0.0
        k[kn.K_SERVO_ALPHA] = 1.0
        if sv.model != "ideal":
            self.servo_step_rad = 2.0 * math.pi / sv.steps_per_turn
            tau, dt = sv.time_constant_s, self.step_ns * 1e-9
            k[kn.K_SERVO_ALPHA] = 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0
            k[kn.K_SERVO_RATE] = math.radians(sv.max_rate_deg_s)
            k[kn.K_SERVO_DEADBAND] = sv.deadband_steps * self.servo_step_rad
        self.servo_rate_rad_s = k[kn.K_SERVO_RATE]

    @property
    def apogee_m(self) -> float:
        return float(self.out[kn.O_APOGEE])

    @property
    def fin_pos_rad(self) -> float:
        return float(self.y[kn.Y_FIN])

    def servo_target(self, fin_cmd_rad: float) -> float:
        """What the servo is told: the command limited to the fins' travel and, for a real
        servo, rounded to its position steps."""
        target = min(max(fin_cmd_rad, -self.max_fin_rad), self.max_fin_rad)
        if self.servo_step_rad:
            target = round(target / self.servo_step_rad) * self.servo_step_rad
            target = min(max(target, -self.max_fin_rad), self.max_fin_rad)
        return target

    @property
    def imu_seq(self) -> int:
        return self.sample_seq

    def advance(self, commands, steps: int) -> None:
        """Command the fins (one command per fin, the plant flies their mean, as its one roll
        moment takes them) and integrate ``steps`` fixed steps."""
        self._advance(sum(commands) / len(commands), steps)

    def _advance(self, fin_cmd_rad: float, steps: int) -> None:
        self.fin_cmd_rad = fin_cmd_rad
        kn.advance(self.y, self.t_ns, self.step_ns, steps, self.servo_target(fin_cmd_rad),
                   self.k, self.curve_t, self.curve_f, self.mach_tab, self.cd_tab, self.layers,
                   self.tfa, self.tfb, self.tfc, self.out, self._scratch)
        self.t_ns += steps * self.step_ns

    # --- what leaves the plant ---------------------------------------------------------------

    def stats(self) -> dict[str, float]:
        return {"apogee_m": self.apogee_m}

    def ended(self, until: str) -> str | None:
        """Why the flight is over, or None. Apogee as the thesis's loop detected it: the
        altitude has fallen 0.1 m below its maximum."""
        h = self.y[kn.Y_H]
        if self.t_ns * 1e-9 >= self.sc.timing.max_time_s:
            return "max_time"
        if until == "apogee" and self.apogee_m > 1.0 and h <= self.apogee_m - 0.1:
            return "apogee"
        if h < 0.0 and self.y[kn.Y_RAIL] >= self.sc.vehicle.launch_rail_m:
            return "landing"
        return None

    def update_faults(self) -> list[FaultEvent]:
        """Start and end faults due by now; applies servo faults; returns the events."""
        events = self.faults.update(self.t_ns)
        if events:
            jam = self.faults.get("servo:jam")
            slow = self.faults.get("servo:slow")
            self.k[kn.K_SERVO_JAM] = 1.0 if jam else 0.0
            # an ideal servo has no speed limit to slow down: take 1000 deg/s as its speed
            rate = self.servo_rate_rad_s or math.radians(1000.0)
            self.k[kn.K_SERVO_RATE] = rate * slow.value if slow else self.servo_rate_rad_s
        return events

    def sample(self) -> ImuSample | None:
        return self.imu_sample()

    def imu_sample(self) -> ImuSample | None:
        """The IMU sample of now, as the sensors deliver it; None if the IMU message is lost
        (imu:drop fault). The sequence number counts every sample, lost ones too, so the
        receiver sees the gap."""
        y, o = self.y.tolist(), self.out.tolist()
        seq = self.sample_seq
        self.sample_seq += 1
        f = self.faults
        body = (y[kn.Y_P], o[kn.O_DGAMMA], 0.0)
        if not f.active:
            gyro = self.sensors.gyro.read(body)
        else:
            noise = f.get("gyro:noise")
            delay = f.get("gyro:delay")
            gyro = self.sensors.gyro.read(
                body, noise.value if noise else 0.0,
                round(delay.value * self.sc.timing.imu_rate_hz) if delay else 0)
            if f.get("gyro:stuck"):
                gyro = self._last_gyro if self._last_gyro is not None else gyro
            if f.get("gyro:off"):
                gyro = (0.0, 0.0, 0.0)
            if f.get("gyro:nan"):
                gyro = (math.nan, math.nan, math.nan)
        self._last_gyro = gyro
        accel_body = (o[kn.O_DV] + G * math.sin(y[kn.Y_GAMMA]), 0.0, 0.0)
        sample = ImuSample(
            seq=seq,
            t_ns=self.t_ns,
            gyro=gyro,
            accel=self.sensors.accel.read(accel_body),
            baro_alt_m=self.sensors.baro.read(y[kn.Y_H]),
            diff_pressure_pa=self.sensors.pitot.read(o[kn.O_QBAR], o[kn.O_MACH]),
        )
        if f.active and f.get("imu:drop"):
            return None
        return sample

    def truth(self) -> VehicleTruth:
        y, o = self.y.tolist(), self.out.tolist()
        out = VehicleTruth(
            seq=self.truth_seq,
            t_ns=self.t_ns,
            altitude_m=y[kn.Y_H],
            downrange_m=y[kn.Y_X],
            speed_m_s=y[kn.Y_V],
            flight_path_deg=math.degrees(y[kn.Y_GAMMA]),
            mach=o[kn.O_MACH],
            qbar_pa=o[kn.O_QBAR],
            mass_kg=o[kn.O_MASS],
            thrust_n=o[kn.O_THRUST],
            drag_n=o[kn.O_DRAG],
            roll_rate_rad_s=y[kn.Y_P],
            roll_angle_rad=y[kn.Y_PHI],
            fin_cmd_rad=self.fin_cmd_rad,
            fin_pos_rad=y[kn.Y_FIN],
        )
        self.truth_seq += 1
        return out


def roll_coefficients(r: Roll) -> tuple[float, float]:
    """(k_d, k_c) of the roll equation ``I1 dp/dt = -rho V k_d p + qbar (k_c delta + e)``.

    ``qbar l^2 S / (2V) Clp`` is written ``rho V (l^2 S Clp / 4)`` so it stays finite on the pad;
    ``Clp`` (thesis eq. 4-2) is positive and the minus sign makes the damping oppose p."""
    clp = (r.cl_alpha_per_rad + r.cd0_per_rad) * r.root_chord_m / (
        24.0 * r.stabiliser_area_m2) * (1.0 + 3.0 * r.taper_ratio)
    k_d = r.reference_length_m**2 * r.stabiliser_area_m2 * clp / 4.0
    k_c = r.fin_moment_sign * r.fin_arm_m * r.fin_area_m2 * r.cl_delta_per_rad
    return k_d, k_c


def roll_first_order(sc: RocketScenario, mass_kg: float, speed_m_s: float,
                     qbar_pa: float) -> tuple[float, float]:
    """The roll equation at a fixed flight condition as ``A / (tau s + 1)``: the gain from fin
    deflection [rad] to steady roll rate [rad/s] (sign included) and the time constant [s].

    With V, qbar and m held, the roll equation is linear in p:
    ``dp/dt = -(rho V k_d / I1) p + (qbar k_c / I1) delta``, so ``tau = I1 / (rho V k_d)`` and
    ``A = qbar k_c / (rho V k_d)``. This is how the thesis's table 4.2 was made (fixed-condition
    runs, first-order fits)."""
    k_d, k_c = roll_coefficients(sc.roll)
    radius = sc.vehicle.outer_diameter_m / 2.0
    inertia = 0.5 * mass_kg * radius * radius
    rho = 2.0 * qbar_pa / (speed_m_s * speed_m_s)
    tau = inertia / (rho * speed_m_s * k_d)
    return qbar_pa * k_c / (rho * speed_m_s * k_d), tau


class RocketSensors:
    """The flight computer's gyroscope, accelerometer, barometer and pitot probe."""

    def __init__(self, sc: RocketScenario):
        gyro, accel, baro, pitot = streams(sc.sensors.seed, 4)
        period = 1.0 / sc.timing.imu_rate_hz
        self.gyro = Inertial(sc.sensors.gyro, gyro, period)
        self.accel = Inertial(sc.sensors.accel, accel, period)
        self.baro = Baro(sc.sensors.baro, baro, period)
        self.pitot = PitotProbe(sc.sensors.pitot, pitot)


def controller_canonical(num, den):
    """(A, B, C, D) of the transfer function ``num(s) / den(s)`` in the controller canonical
    form: ``scipy.signal.tf2ss``'s, to the bit (``tests/test_plant.py`` holds them equal). The
    plant does not import scipy.signal for it: that import (scipy.stats with it) costs about
    3 s of every KSP plant's start, longer than many of its flights."""
    num, den = np.atleast_1d(np.asarray(num, dtype=float)), np.asarray(den, dtype=float)
    den = np.trim_zeros(den, "f")
    num, den = num / den[0], den / den[0]
    lead = 0  # tf2ss drops a numerator's leading (near-)zeros, at least one term kept
    while lead < len(num) - 1 and abs(num[lead]) <= 1e-14:
        lead += 1
    num = num[lead:]
    if len(num) > len(den):
        raise ValueError("improper transfer function: num is longer than den")
    order = len(den) - 1
    num = np.concatenate([np.zeros(len(den) - len(num)), num])
    a = np.vstack([-den[1:][None, :], np.eye(order - 1, order)])
    b = np.eye(order, 1)
    c = num[None, 1:] - np.outer(num[:1], den[1:])
    return a, b, c, num[:1].reshape(1, 1)
