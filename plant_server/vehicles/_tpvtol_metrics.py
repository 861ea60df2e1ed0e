"""The tPVTOL's figures for ``arc-sitl compare`` (docs/vehicles.md, "The tPVTOL").

Of one flight, against the reference in force (the initial state's before
``[reference] start_s``, the target's after it):

- ``flown_s`` and ``upset`` (1 when the vehicle was lost: |theta_B| beyond 1.5 rad);
- the final errors of the camera frame's x, z and tilt, and the distance;
- ``hold_tilt_error_rad``: the largest tilt error in the flight's last second (the
  rotational subsystem held, or not, whatever the position does);
- ``rms_position_error_m`` and ``rms_tilt_error_rad`` from the step on;
- ``x_c_overshoot_m`` (the most x_C is beyond its reference), ``theta_b_peak_rad``,
  ``settling_time_s`` (``[settle]``);
- of the commands: each actuator's peak and peak use (peak over its limit), the saturated
  fraction (steps with a command limited), and the chattering of the hold: the rms change of
  each command from one step to the next over the last two seconds
  (``chatter_rotor_n``, ``chatter_tau_cb_n_m``), and what it leaves in the state: the rms
  tilt error and the rms body pitch about its mean over the same two seconds
  (``hold_tilt_rms_rad``, ``hold_theta_b_rms_rad``).
"""

from __future__ import annotations

import math

from bridge.wire.vehicle import state_figures

HOLD_S = 2.0  # the end of the flight over which chattering is measured


def _rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else math.nan


def study_metrics(spec, sc, truth: list, control: list, law):
    r, i = sc.reference, sc.initial
    start_ns = round(r.start_s * 1e9)
    t_end = truth[-1].t_ns * 1e-9

    def target(t_ns: int) -> tuple[float, float, float]:
        if t_ns >= start_ns:
            return r.x_c_m, r.z_c_m, r.theta_c_rad
        return i.x_c_m, i.z_c_m, i.theta_c_rad

    pos_err, tilt_err = [], []
    for rec in truth:
        if rec.t_ns < start_ns:
            continue
        x, z, th = target(rec.t_ns)
        pos_err.append(math.hypot(rec.x_c_m - x, rec.z_c_m - z))
        tilt_err.append(rec.theta_c_rad - th)
    last = truth[-1]
    x, z, th = target(last.t_ns)
    out: dict[str, float] = {
        "flown_s": t_end,
        "upset": 1.0 if not abs(last.theta_b_rad) < 1.5 else 0.0,
        "x_c_final_error_m": last.x_c_m - x,
        "z_c_final_error_m": last.z_c_m - z,
        "theta_c_final_error_rad": last.theta_c_rad - th,
        "position_final_error_m": math.hypot(last.x_c_m - x, last.z_c_m - z),
        "hold_tilt_error_rad": max((abs(rec.theta_c_rad - target(rec.t_ns)[2])
                                    for rec in truth if rec.t_ns * 1e-9 >= t_end - 1.0),
                                   default=math.nan),
        "rms_position_error_m": _rms(pos_err),
        "rms_tilt_error_rad": _rms(tilt_err),
        "x_c_overshoot_m": max(rec.x_c_m - target(rec.t_ns)[0] for rec in truth),
        "theta_b_peak_rad": max(abs(rec.theta_b_rad) for rec in truth),
    }
    figs = state_figures(spec, sc, truth)
    if "settling_time_s" in figs:
        out["settling_time_s"] = figs["settling_time_s"]
    acts = spec.actuators(sc)
    commands = [law.commands_of(rec) for rec in control]
    tc = [rec.t_ns * 1e-9 for rec in control]
    series: dict = {}
    for name in ("x_c_m", "z_c_m", "theta_b_rad", "theta_c_rad"):
        series[name] = ([rec.t_ns * 1e-9 for rec in truth], [getattr(rec, name)
                                                             for rec in truth])
    use = []
    for k, act in enumerate(acts):
        u = [cmd[k] for cmd in commands]
        peak = max(abs(v) for v in u)
        out[f"peak_{act.name}"] = peak
        use.append(peak / act.limit)
        series[f"{act.name} [{act.unit}]"] = (tc, u)
    out["peak_rotor_use"] = max(use[0], use[1])
    out["peak_tau_cb_use"] = use[2]
    out["saturated_fraction"] = sum(rec.saturated for rec in control) / len(control)
    hold = [cmd for rec, cmd in zip(control, commands, strict=True)
            if rec.t_ns * 1e-9 >= t_end - HOLD_S]
    steps = list(zip(hold, hold[1:], strict=False))
    out["chatter_rotor_n"] = _rms([b[k] - a[k] for a, b in steps for k in (0, 1)])
    out["chatter_tau_cb_n_m"] = _rms([b[2] - a[2] for a, b in steps])
    held = [rec for rec in truth if rec.t_ns * 1e-9 >= t_end - HOLD_S]
    out["hold_tilt_rms_rad"] = _rms([rec.theta_c_rad - target(rec.t_ns)[2] for rec in held])
    mean_b = sum(rec.theta_b_rad for rec in held) / len(held)
    out["hold_theta_b_rms_rad"] = _rms([rec.theta_b_rad - mean_b for rec in held])
    return out, series
