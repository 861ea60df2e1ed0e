"""One control cycle of the flight software: IMU sample in, fin command out.

This is the code the node runs every period, in lockstep, in real time and in replay alike;
time comes only from the sample. The gyro's unit conversion and axis mapping
(``roll_rate_of``), the sign correction and the output scaling live here and nowhere else;
saturation and anti-windup live in ``controller.pid_step``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from bridge.wire.contract import ControlInfo, ImuSample, float32
from bridge.wire.scenario import Scenario
from bridge.wire.units import axis_in_si
from flightsw import presets
from flightsw.controller import (
    GainSchedule,
    PidGains,
    PidLimits,
    PidState,
    pid_step,
    retune,
    scheduled_gains,
)

DT_BAND = (0.5, 2.0)  # dt from timestamps is clamped to this band around the nominal period


class LoopConfig(NamedTuple):
    controller: str
    gyro_axis: int  # index of the gyro axis that reads the body roll rate
    gyro_scale: float  # its sign times the unit conversion to rad/s
    gains: PidGains
    limits: PidLimits
    sign: int  # sign correction: fin = sign * u * output_scale_rad
    output_scale_rad: float
    reference_rad_s: float
    control_period_ns: int
    nominal_dt_s: float
    stale_periods: int  # failsafe after this many periods without a new gyro sample
    max_valid_rate_rad_s: float  # failsafe on a reading beyond this (a saturated gyro)
    output_rate_rad_s: float  # fin command slew limit, rad/s; 0: none
    fixed_fin_rad: float | None = None  # open loop: this deflection, whatever the gyro says
    schedule: GainSchedule | None = None  # Kp, Ki over the pitot's dynamic pressure
    fixed_fin_from_ns: int = 0  # open loop: neutral before this time, fixed_fin_rad from it


class LoopState(NamedTuple):
    pid: PidState = PidState()
    last_t_ns: int = -1  # time of the last sample used, -1 before the first (or after a failsafe)
    steps: int = 0
    invalid_samples: int = 0
    stale_periods: int = 0  # control periods in a row without a new sample
    failsafe: str = ""  # why the fins are held neutral; "" in normal control
    fin_rad: float = 0.0  # last command sent
    gains: PidGains | None = None  # the gains in force when scheduled (None: cfg.gains)


def make_config(sc: Scenario, controller: str | None = None,
                anti_windup: str = "conditional", fin_deg: float | None = None,
                step_at_s: float | None = None) -> LoopConfig:
    """The loop's configuration from a scenario. ``fin_deg`` (open-loop preset only) holds
    the fins at a fixed deflection, for step responses; from ``step_at_s`` on if given
    (neutral before it), so a disturbance can be told from the fins' effect."""
    name = controller or sc.controller.preset
    preset = presets.get(name)
    g = _gains(sc, preset.gains)
    if g.form == "thesis" and g.tf <= 0:
        raise ValueError(f"controller '{name}': the thesis's derivative (Kd/Tf) de/dt needs "
                         f"tf > 0, got {g.tf}")
    if fin_deg is not None and name != presets.OPEN_LOOP:
        raise ValueError(f"a fixed fin deflection goes with --controller {presets.OPEN_LOOP}, "
                         f"not {name}")
    if step_at_s is not None and (fin_deg is None or not 0 <= step_at_s < math.inf):
        raise ValueError(f"a step time goes with a fixed fin deflection (--fin-deg) and is a "
                         f"time >= 0 s, got {step_at_s}")
    limit_rad = math.radians(min(sc.controller.max_deflection_deg, sc.fins.max_deflection_deg))
    period_ns = sc.timing.control_period_ns
    gyro_axis, gyro_scale = axis_in_si(sc.controller.gyro_roll_axis, sc.controller.gyro_unit)
    return LoopConfig(
        controller=name,
        gyro_axis=gyro_axis,
        gyro_scale=gyro_scale,
        gains=_gains(sc, preset.gains),
        limits=PidLimits(output_limit=limit_rad / preset.output_scale_rad,
                         anti_windup=anti_windup),
        sign=sc.controller.sign,
        output_scale_rad=preset.output_scale_rad,
        reference_rad_s=sc.controller.reference_rad_s,
        control_period_ns=period_ns,
        nominal_dt_s=period_ns * 1e-9,
        stale_periods=sc.controller.stale_periods,
        max_valid_rate_rad_s=sc.controller.max_valid_rate_rad_s,
        output_rate_rad_s=math.radians(sc.controller.output_rate_limit_deg_s),
        fixed_fin_rad=None if fin_deg is None else
        max(-limit_rad, min(limit_rad, math.radians(fin_deg))),
        schedule=_schedule(sc, name, preset.schedule),
        fixed_fin_from_ns=0 if step_at_s is None else round(step_at_s * 1e9),
    )


def _schedule(sc: Scenario, name: str, preset: GainSchedule | None) -> GainSchedule | None:
    """The scenario's [controller] schedule if it gives one, else the preset's."""
    c = sc.controller
    if not c.schedule_qbar_pa:
        return preset
    if name == presets.OPEN_LOOP:
        raise ValueError("a gain schedule needs a controller, not open-loop")
    return GainSchedule(tuple(c.schedule_qbar_pa), tuple(c.schedule_kp), tuple(c.schedule_ki))


def _gains(sc: Scenario, preset: PidGains) -> PidGains:
    """The preset's gains, with any the scenario's [controller] section sets instead."""
    c = sc.controller
    return preset._replace(**{k: v for k, v in (("kp", c.kp), ("ki", c.ki), ("kd", c.kd),
                                                ("tf", c.tf)) if v is not None})


def roll_rate_of(cfg: LoopConfig, sample: ImuSample) -> float:
    """The body roll rate [rad/s] in a sample, from the gyro's own axes and unit."""
    return sample.gyro[cfg.gyro_axis] * cfg.gyro_scale


def sample_order(last_seq: int, seq: int) -> tuple[str, int]:
    """Where a sample's ``seq`` stands after the last one used (-1: none yet): "duplicate",
    "old" (out of order), or "new", with the number of samples lost in between."""
    if seq == last_seq:
        return "duplicate", 0
    if seq < last_seq:
        return "old", 0
    return "new", seq - last_seq - 1 if last_seq >= 0 else 0


def gains_in_force(cfg: LoopConfig, state: LoopState) -> PidGains:
    """The gains the loop flies: the schedule's of the last step, else the configuration's."""
    return state.gains or cfg.gains


def is_control_sample(cfg: LoopConfig, sample: ImuSample) -> bool:
    """In lockstep the loop runs on the samples that fall on its own period."""
    return sample.t_ns % cfg.control_period_ns == 0


def control_step(cfg: LoopConfig, state: LoopState, sample: ImuSample | None,
                 t_ns: int | None = None) -> tuple[LoopState, float, ControlInfo, str]:
    """Run one control period. ``sample`` is the newest gyro sample, or None when none came
    this period (then ``t_ns`` says when the period is). Returns the new state, the fin command
    [rad, float32 as on the wire], what the controller computed, and a status text when the
    failsafe state changed ("" otherwise; at most 50 characters, STATUSTEXT's limit).

    Failsafe: a non-finite reading, a reading beyond ``max_valid_rate_rad_s``, or
    ``stale_periods`` periods without a sample put the fins to neutral in that same period and
    freeze the controller. The first good sample after it resumes control without a kick: the
    integrator keeps its value, dt restarts from the nominal period, the derivative from zero.
    """
    t = sample.t_ns if sample is not None else t_ns
    measurement = roll_rate_of(cfg, sample) if sample is not None else math.nan
    why = ""
    if sample is None:
        stale = state.stale_periods + 1
        if stale >= cfg.stale_periods:
            why = f"no gyro for {cfg.stale_periods} periods"
    else:
        stale = 0
        if not math.isfinite(measurement):
            why = "gyro not finite"
        elif abs(measurement) > cfg.max_valid_rate_rad_s:
            why = f"gyro {measurement:+.0f} rad/s over range"

    if sample is None and not why:
        # no new data, not yet a failsafe: hold the last command, leave the controller alone
        new_state = state._replace(steps=state.steps + 1, stale_periods=stale)
        return new_state, state.fin_rad, _info(cfg, state, t, -1, measurement, None,
                                               state.fin_rad), ""
    if why:
        status = "" if state.failsafe else f"FAILSAFE {why}: fins neutral"
        new_state = state._replace(steps=state.steps + 1, stale_periods=stale, failsafe=why,
                                   invalid_samples=state.invalid_samples + (sample is not None),
                                   fin_rad=0.0)
        return new_state, 0.0, _info(cfg, state, t, sample.seq if sample else -1, measurement,
                                     None, 0.0, why), status

    status = ""
    if state.failsafe:  # good data again: resume without a kick
        status = "FAILSAFE cleared: control resumed"
        state = state._replace(pid=state.pid._replace(started=False), last_t_ns=-1,
                               failsafe="")
    gains = gains_in_force(cfg, state)
    if cfg.schedule is not None:
        kp, ki = scheduled_gains(cfg.schedule, sample.diff_pressure_pa)
        new = gains._replace(kp=kp, ki=ki)
        if new != gains:  # bumpless: the integrator takes up the change of the P term
            state = state._replace(pid=retune(gains, new, cfg.limits, state.pid))
            gains = new
    nominal = cfg.nominal_dt_s
    if state.last_t_ns < 0:
        dt = nominal
    else:
        dt = (sample.t_ns - state.last_t_ns) * 1e-9
        dt = min(max(dt, DT_BAND[0] * nominal), DT_BAND[1] * nominal)
    pid, info = pid_step(gains, cfg.limits, state.pid, cfg.reference_rad_s, measurement, dt)
    if cfg.fixed_fin_rad is not None:
        fin = cfg.fixed_fin_rad if sample.t_ns >= cfg.fixed_fin_from_ns else 0.0
    else:
        fin = cfg.sign * info.output * cfg.output_scale_rad
        if cfg.output_rate_rad_s:
            step = cfg.output_rate_rad_s * dt
            fin = min(max(fin, state.fin_rad - step), state.fin_rad + step)
    fin = float32(fin)
    new_state = LoopState(pid, sample.t_ns, state.steps + 1, state.invalid_samples, 0, "", fin,
                          None if cfg.schedule is None else gains)
    return new_state, fin, _info(cfg, state, t, sample.seq, measurement, info, fin), status


def _info(cfg: LoopConfig, state: LoopState, t_ns: int, sample_seq: int, measurement: float,
          info, fin: float, failsafe: str = "") -> ControlInfo:
    scale = cfg.sign * cfg.output_scale_rad
    if info is None:  # the controller did not run this period
        p = i = d = 0.0
        error, raw, saturated = math.nan, fin, False
        i = state.pid.integrator
    else:
        p, i, d, error = info.p, info.i, info.d, info.error
        raw, saturated = info.output_raw * scale, info.saturated
    return ControlInfo(
        seq=state.steps, sample_seq=sample_seq, t_ns=t_ns,
        reference_rad_s=cfg.reference_rad_s, measurement_rad_s=measurement, error_rad_s=error,
        p=p, i=i, d=d, output_raw_rad=raw, output_rad=fin, saturated=saturated,
        failsafe=(failsafe or state.failsafe) if info is None else "",
    )
