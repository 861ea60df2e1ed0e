"""One control cycle of the flight software: IMU sample in, fin command out.

This is the code the node runs every period, in lockstep, in real time and in replay alike;
time comes only from the sample. The gyro's unit conversion and axis mapping
(``roll_rate_of``), the sign correction and the output scaling live here and nowhere else;
saturation and anti-windup live in ``controller.pid_step``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from bridge.contract import ControlInfo, ImuSample, float32
from bridge.scenario import Scenario

from . import presets
from .controller import PidGains, PidLimits, PidState, pid_step

DT_BAND = (0.5, 2.0)  # dt from timestamps is clamped to this band around the nominal period


GYRO_TO_RAD_S = {"rad/s": 1.0, "deg/s": math.pi / 180.0}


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
    fixed_fin_rad: float | None = None  # open loop: this deflection, whatever the gyro says


class LoopState(NamedTuple):
    pid: PidState = PidState()
    last_t_ns: int = -1  # time of the last sample used, -1 before the first
    steps: int = 0
    invalid_samples: int = 0


def make_config(sc: Scenario, controller: str | None = None,
                anti_windup: str = "conditional", fin_deg: float | None = None) -> LoopConfig:
    """The loop's configuration from a scenario. ``fin_deg`` (open-loop preset only) holds
    the fins at a fixed deflection, for step responses."""
    name = controller or sc.controller.preset
    preset = presets.get(name)
    if fin_deg is not None and name != presets.OPEN_LOOP:
        raise ValueError(f"a fixed fin deflection goes with --controller {presets.OPEN_LOOP}, "
                         f"not {name}")
    limit_rad = math.radians(min(sc.controller.max_deflection_deg, sc.fins.max_deflection_deg))
    period_ns = sc.timing.control_period_ns
    axis = sc.controller.gyro_roll_axis
    return LoopConfig(
        controller=name,
        gyro_axis="xyz".index(axis[1]),
        gyro_scale=(-1.0 if axis[0] == "-" else 1.0) * GYRO_TO_RAD_S[sc.controller.gyro_unit],
        gains=preset.gains,
        limits=PidLimits(output_limit=limit_rad / preset.output_scale_rad,
                         anti_windup=anti_windup),
        sign=sc.controller.sign,
        output_scale_rad=preset.output_scale_rad,
        reference_rad_s=sc.controller.reference_rad_s,
        control_period_ns=period_ns,
        nominal_dt_s=period_ns * 1e-9,
        fixed_fin_rad=None if fin_deg is None else
        max(-limit_rad, min(limit_rad, math.radians(fin_deg))),
    )


def roll_rate_of(cfg: LoopConfig, sample: ImuSample) -> float:
    """The body roll rate [rad/s] in a sample, from the gyro's own axes and unit."""
    return sample.gyro[cfg.gyro_axis] * cfg.gyro_scale


def is_control_sample(cfg: LoopConfig, sample: ImuSample) -> bool:
    """In lockstep the loop runs on the samples that fall on its own period."""
    return sample.t_ns % cfg.control_period_ns == 0


def control_step(cfg: LoopConfig, state: LoopState,
                 sample: ImuSample) -> tuple[LoopState, float, ControlInfo]:
    """Run the controller on one sample. Returns the new state, the fin command [rad, float32
    as on the wire] and what the controller computed."""
    nominal = cfg.nominal_dt_s
    if state.last_t_ns < 0:
        dt = nominal
    else:
        dt = (sample.t_ns - state.last_t_ns) * 1e-9
        dt = min(max(dt, DT_BAND[0] * nominal), DT_BAND[1] * nominal)
    measurement = roll_rate_of(cfg, sample)
    pid, info = pid_step(cfg.gains, cfg.limits, state.pid, cfg.reference_rad_s, measurement, dt)
    if cfg.fixed_fin_rad is not None:
        fin = float32(cfg.fixed_fin_rad)
        new_state = LoopState(pid, sample.t_ns, state.steps + 1, state.invalid_samples)
    elif info.valid:
        fin = float32(cfg.sign * info.output * cfg.output_scale_rad)
        new_state = LoopState(pid, sample.t_ns, state.steps + 1, state.invalid_samples)
    else:
        fin = 0.0  # a bad sample never reaches the fins: neutral
        new_state = LoopState(state.pid, state.last_t_ns, state.steps + 1,
                              state.invalid_samples + 1)
    scale = cfg.sign * cfg.output_scale_rad
    control = ControlInfo(
        seq=state.steps,
        sample_seq=sample.seq,
        t_ns=sample.t_ns,
        reference_rad_s=cfg.reference_rad_s,
        measurement_rad_s=measurement,
        error_rad_s=info.error,
        p=info.p,
        i=info.i,
        d=info.d,
        output_raw_rad=info.output_raw * scale,
        output_rad=fin,
        saturated=info.saturated,
    )
    return new_state, fin, control
