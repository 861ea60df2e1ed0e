"""``arc-sitl design pi --fly``: fly the designed PI in a SITL run and measure what it does.

The experiment is the one the design speaks of: a step of the roll-rate reference from rest.
The scenario is copied with the designed gains in its ``[controller]`` section
(``kp``/``ki``, ``kd`` = 0), ``reference_rad_s`` as the step (the flight software applies it
from its first control period, t = 0), and with everything that is not the step taken out:
no disturbance, no initial roll rate, no gyro noise or bias, no scripted faults. The copy is
flown through the launcher (three processes over Zenoh in lockstep, or ``--in-process``);
overshoot and 2 % settling time are measured from the true roll rate in the log
(``arc/plant/truth``), and the fin commands (``arc/fsw/control``) say whether the fins ever
saturated, which would make the figures those of another, non-linear loop.

Units: the design's gain A is roll rate [rad/s] per input unit of fin (``unit_deg``); the
flown preset's output unit is its ``output_scale_rad`` (10 deg for the KSP presets, 1 rad for
the Vanguard's). Kp and Ki are converted so that they mean the same fin deflection per rad/s of
error. The design works on |A|; the scenario's ``[controller] sign`` turns a negative plant
gain around, and ``check_sign`` refuses a flight in which it would not.

Three figures sit side by side: the design model's (first order, zero included), the
continuous closed loop on the scenario's own transfer function where it has one (the KSP
roll channel carries a 0.4 s lag the first-order design leaves out), and the flight's
(100 Hz backward-Euler PI, servo, sensors).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path

import control
import numpy as np

from bridge import logs
from bridge.tools.design import StepFigures, settling_time, step_figures
from bridge.wire import contract as c
from bridge.wire import scenario as scn

FIN_MARGIN = 0.5  # the step is sized so the fins reach at most this fraction of their limit


@dataclass(frozen=True)
class FlownStep:
    """What a flown reference step did, measured from its log."""

    log: str
    scenario_file: str
    reference_rad_s: float
    kp: float  # as flown, in the preset's output unit
    ki: float
    output_unit_deg: float
    overshoot_pct: float
    settling_s: float | None  # None: not within the band by the end of the flight
    peak_rad_s: float
    final_rad_s: float  # mean of the last tenth of the flight
    duration_s: float
    saturated_steps: int
    control_steps: int
    peak_fin_deg: float
    fin_limit_deg: float
    end_reason: str

    def to_json(self) -> dict:
        return asdict(self)


def model_plant(model) -> control.TransferFunction:
    """An identified ``RollModel`` as a transfer function on |A|, lag or dead time included
    (the dead time as a 5th-order Pade approximation), in the model's input unit."""
    plant = control.tf([abs(model.gain)], [model.tau_s, 1.0])
    if model.lag_s:
        plant = plant * control.tf([1.0], [model.lag_s, 1.0])
    if model.delay_s:
        num, den = control.pade(model.delay_s, 5)
        plant = plant * control.tf(num, den)
    return plant


def first_order_part(model) -> tuple[float, float]:
    """(A, tau) the design uses: with a lag, the slower of the two time constants is tau (the
    fit's model is symmetric in them)."""
    if model.lag_s is not None:
        return model.gain, max(model.tau_s, model.lag_s)
    return model.gain, model.tau_s


def output_unit_deg(sc: scn.Scenario) -> float:
    """What one controller output unit is at the fin for the scenario's preset [deg]."""
    from flightsw.laws.roll import get

    return math.degrees(get(sc.controller.preset).output_scale_rad)


def plant_sign(sc: scn.Scenario) -> int:
    """The sign of roll rate per fin deflection in the scenario's plant."""
    if sc.roll_tf is not None:
        dc = sc.roll_tf.num[-1] / sc.roll_tf.den[-1]
        return 1 if dc > 0 else -1
    return sc.roll.fin_moment_sign


def check_sign(sc: scn.Scenario, identified_gain: float | None = None) -> None:
    """The flown loop is negative feedback only if the sign correction turns the plant's sign
    into a positive one."""
    s = plant_sign(sc) if identified_gain is None else (1 if identified_gain > 0 else -1)
    what = "identified gain" if identified_gain is not None else "scenario's plant gain"
    if s * sc.controller.sign < 0:
        raise ValueError(
            f"{sc.source.name}: the {what} is {'positive' if s > 0 else 'negative'} and "
            f"[controller] sign = {sc.controller.sign:+d}: the flown loop would be positive "
            f"feedback; the sign correction must be {s:+d}")


def loop_plant(sc: scn.Scenario) -> control.TransferFunction | None:
    """The scenario's roll channel as the controller sees it: controller output [preset
    unit] to roll rate [rad/s], sign correction included. None for the physics roll model,
    whose gain changes over the flight."""
    if sc.roll_tf is None:
        return None
    from flightsw.laws.roll import get

    tf = sc.roll_tf
    k = sc.controller.sign * get(sc.controller.preset).output_scale_rad \
        / math.radians(tf.input_unit_deg)
    return control.tf([k * x for x in tf.num], list(tf.den))


def convert_gains(kp: float, ki: float, unit_deg: float, to_unit_deg: float
                  ) -> tuple[float, float]:
    """Gains per input unit ``unit_deg`` as gains per ``to_unit_deg``: the same fin deflection
    per rad/s of error."""
    f = unit_deg / to_unit_deg
    return kp * f, ki * f


def step_size(fig: StepFigures, sc: scn.Scenario) -> float:
    """A reference step [rad/s] that takes the fins to FIN_MARGIN of their limit at most, on
    the loop ``fig`` describes."""
    limit_deg = min(sc.controller.max_deflection_deg, sc.fins.max_deflection_deg)
    return FIN_MARGIN * limit_deg / (fig.peak_u_per_ref * output_unit_deg(sc))


# --- the flown copy of the scenario --------------------------------------------------------

def write_step_scenario(sc: scn.Scenario, dest_dir: Path, kp: float, ki: float,
                        reference_rad_s: float, duration_s: float) -> Path:
    """A copy of the scenario that flies a reference step with these gains (preset units),
    its data files beside it; returns its path."""
    data = tomllib.loads(sc.source.read_text())
    data["description"] = (f"{sc.name}: roll-rate reference step of {reference_rad_s:.6g} rad/s "
                           f"from rest, PI Kp = {kp:.6g}, Ki = {ki:.6g}; no disturbance, "
                           "noise or faults")
    data["controller"].update(kp=float(kp), ki=float(ki), kd=0.0, tf=0.0,
                              reference_rad_s=float(reference_rad_s))
    data["timing"]["max_time_s"] = float(duration_s)
    data["timing"]["until"] = "landing"  # the step lasts duration_s, apogee or not
    if "roll_tf" in data:
        data["roll_tf"].update(disturbance_deg=0.0, initial_roll_rate_rad_s=0.0)
    if "roll" in data:
        data["roll"].update(misalignment=0.0, initial_roll_rate_rad_s=0.0)
    sensors = data.setdefault("sensors", {})
    for name, keys in (("gyro", ("noise_std", "bias")), ("accel", ("noise_std", "bias")),
                       ("baro", ("noise_std_m", "bias_m"))):
        if name in sensors:
            sensors[name].update({k: 0.0 for k in keys})
    data.pop("faults", None)
    return scn.write(data, sc.source, dest_dir / f"{sc.source.stem}-step.toml")


# --- measuring the flight ------------------------------------------------------------------

def measure(mcap: Path, reference_rad_s: float) -> dict:
    """Overshoot, settling, saturation of a flown reference step, from its log."""
    log = logs.read(mcap)
    topics = c.topics(logs.flight_scenario(log))
    control_rows = logs.decoded(log, c.KEY_FSW_CONTROL, topics.info)
    try:
        truth = logs.truth_rows(log, topics)
    except logs.LogError:
        truth = []
    if not truth or not control_rows:
        raise logs.LogError(f"{mcap}: too short a flight to measure a step response")
    t = np.array([r.t_ns * 1e-9 for r in truth])
    y = np.array([r.roll_rate_rad_s for r in truth]) * math.copysign(1.0, reference_rad_s)
    r = abs(reference_rad_s)
    tail = y[-max(1, len(y) // 10):]
    return {
        "overshoot_pct": max(0.0, (float(np.max(y)) - r) / r * 100.0),
        "settling_s": settling_time(t, y, r),
        "peak_rad_s": float(np.max(y)) * math.copysign(1.0, reference_rad_s),
        "final_rad_s": float(np.mean(tail)) * math.copysign(1.0, reference_rad_s),
        "duration_s": float(t[-1]),
        "saturated_steps": sum(1 for row in control_rows if row.saturated),
        "control_steps": len(control_rows),
        "peak_fin_deg": max(math.degrees(abs(row.output_rad)) for row in control_rows),
    }


def fly(sc: scn.Scenario, kp: float, ki: float, reference_rad_s: float, duration_s: float,
        out: Path, in_process: bool = False, plot: bool = True,
        progress: bool = False) -> FlownStep:
    """Write the step scenario into ``out``, fly it through the launcher, measure it.
    ``progress``: a bar of the one flight on stderr (``bridge.tools.progress``)."""
    from bridge.tools.launcher import RunOptions, run
    from bridge.tools.progress import bar

    path = write_step_scenario(sc, out, kp, ki, reference_rad_s, duration_s)
    with bar(1, "design", "flight", progress) as done:
        result, run_dir = run(RunOptions(scenario=str(path), in_process=in_process, out=out,
                                         plot=plot))
        done.update()
    m = measure(run_dir / "flight.mcap", reference_rad_s)
    return FlownStep(
        log=str(run_dir / "flight.mcap"), scenario_file=str(path),
        reference_rad_s=reference_rad_s, kp=kp, ki=ki, output_unit_deg=output_unit_deg(sc),
        overshoot_pct=m["overshoot_pct"], settling_s=m["settling_s"],
        peak_rad_s=m["peak_rad_s"], final_rad_s=m["final_rad_s"], duration_s=m["duration_s"],
        saturated_steps=m["saturated_steps"], control_steps=m["control_steps"],
        peak_fin_deg=m["peak_fin_deg"],
        fin_limit_deg=min(sc.controller.max_deflection_deg, sc.fins.max_deflection_deg),
        end_reason=str(result.get("end_reason", "")))


# --- the command ---------------------------------------------------------------------------

@dataclass
class DesignRun:
    """Everything ``arc-sitl design pi`` found, for the text and the JSON output."""

    design: object  # design.PiDesign: the formulas' gains
    meeting: object | None  # the gains that meet the request, when the formulas miss it
    unit_deg: float | None  # the design's input unit, when known
    model: object | None = None  # identify.RollModel, with --from-log
    log: str | None = None
    model_figures: StepFigures | None = None  # the design's gains on the full identified model
    flown_design: object | None = None  # the PiDesign whose gains were flown
    plant_figures: StepFigures | None = None  # flown gains on the scenario's own TF
    flown: FlownStep | None = None
    notes: list[str] | None = None

    def to_json(self) -> dict:
        out = self.design.to_json()
        out["meets_request"] = self.design.meets()
        m = self.meeting
        out["meeting_gains"] = None if m is None else {
            "kp": m.kp, "ki": m.ki, "achieved_overshoot_pct": m.achieved_overshoot_pct,
            "achieved_settling_s": m.achieved_settling_s}
        out["unit_deg"] = self.unit_deg
        if self.model is not None:
            out["identified"] = self.model.to_json()
            out["log"] = self.log
            out["with_identified_lag"] = _figures_json(self.model_figures)
        if self.flown is not None:
            f = self.flown
            out.update(flown_log=f.log, flown_overshoot_pct=f.overshoot_pct,
                       flown_settling_s=f.settling_s,
                       flown_predicted_overshoot_pct=self.flown_design.achieved_overshoot_pct,
                       flown_predicted_settling_s=self.flown_design.achieved_settling_s,
                       flown_saturated=f.saturated_steps > 0)
            out["flight"] = f.to_json()
            out["flight"]["on_scenario_plant"] = _figures_json(self.plant_figures)
        out["notes"] = self.notes or []
        return out


def _figures_json(f: StepFigures | None) -> dict | None:
    if f is None:
        return None
    return {"overshoot_pct": f.overshoot_pct if f.stable else None,
            "settling_s": f.settling_s if math.isfinite(f.settling_s) else None,
            "stable": f.stable, "poles": [[p.real, p.imag] for p in f.poles]}


def identify_log(log: Path, kind: str, unit_deg: float | None, offset: bool,
                 scenario_dir: Path) -> tuple[object, scn.Scenario | None]:
    """Fit the log's roll response; the unit defaults to the log's scenario's controller
    unit, so that A is per the unit its presets command."""
    from bridge.tools.identify import fit, series

    flight = logs.read(log)
    t, u, y = series(flight)
    try:
        sc = logs.scenario_of(flight, scenario_dir)
    except (logs.LogError, scn.ScenarioError):
        sc = None
    if unit_deg is None:
        unit_deg = output_unit_deg(sc) if sc is not None else 1.0
    return fit(t, u, y, kind, unit_deg, offset), sc


def design_pi(gain: float | None, tau: float | None, overshoot: float, settling: float,
              unit_deg: float | None = None, log: Path | None = None, kind: str = "first",
              offset: bool = True, fly_scenario: str | None = None, fly_it: bool = False,
              use_meeting: bool = False, step_rad_s: float | None = None,
              out: Path | None = None, in_process: bool = False, plot: bool = True,
              progress: bool = False) -> DesignRun:
    """The whole command: identify (with ``log``), design, and fly (with ``fly_it``; with
    ``progress``, a bar of the flight on stderr)."""
    import tempfile

    from bridge.tools.design import evaluate, meeting
    from bridge.tools.launcher import default_out_dir

    notes: list[str] = []
    model, log_sc = None, None
    fly_sc = scn.load(fly_scenario) if fly_scenario else None
    with tempfile.TemporaryDirectory() as tmp:
        if log is not None:
            if unit_deg is None and fly_sc is not None:
                unit_deg = output_unit_deg(fly_sc)
            model, log_sc = identify_log(log, kind, unit_deg, offset, Path(tmp))
            unit_deg = model.unit_deg
            gain, tau = first_order_part(model)
            if fly_it and fly_sc is None:
                if log_sc is None:
                    raise ValueError(f"{log}: no scenario stored in the log; name the one to "
                                     "fly with --scenario")
                fly_sc = log_sc
        elif fly_it and unit_deg is None:
            unit_deg = output_unit_deg(fly_sc)
        d = evaluate(abs(gain), tau, overshoot, settling)
        alt = None if d.meets() else meeting(abs(gain), tau, overshoot, settling)
        if gain < 0:
            notes.append(f"designed on |A| = {abs(gain):g}: the plant gain is negative; the "
                         "flight software's sign correction ([controller] sign) turns it "
                         "around")
        run = DesignRun(d, alt, unit_deg, model, str(log) if log else None, notes=notes)
        if model is not None and (model.lag_s or model.delay_s):
            run.model_figures = step_figures(d.kp, d.ki, model_plant(model), 10 * settling)
            extra = (f"lag {min(model.tau_s, model.lag_s):.3g} s" if model.lag_s else
                     f"dead time {model.delay_s:.3g} s")
            mf = run.model_figures
            notes.append(
                f"the design uses the first-order part {abs(gain):.4g} / ({tau:.4g} s + 1); "
                f"the {extra} it leaves out adds phase lag at crossover, so more overshoot: "
                + (f"with it the formulas' gains give {mf.overshoot_pct:.1f} % and settle in "
                   f"{mf.settling_s:.2f} s" if mf.stable else
                   "with it the formulas' gains are unstable"))
        if not fly_it:
            return run
        chosen = alt if (use_meeting and alt is not None) else d
        run.flown_design = chosen
        check_sign(fly_sc)
        if model is not None and fly_sc is log_sc:
            check_sign(fly_sc, model.gain)
        to_unit = output_unit_deg(fly_sc)
        kp, ki = convert_gains(chosen.kp, chosen.ki, unit_deg, to_unit)
        plant = loop_plant(fly_sc)
        horizon = 10 * settling
        if plant is not None:
            run.plant_figures = pf = step_figures(kp, ki, plant, horizon)
            if not pf.stable:
                raise ValueError(
                    f"{fly_sc.source.name}: these gains make the scenario's own roll channel "
                    "unstable (closed-loop poles " + ", ".join(
                        f"{p.real:.3g}{p.imag:+.3g}j" for p in pf.poles) + "); not flying it")
        else:
            notes.append(f"{fly_sc.name}: the roll physics change with dynamic pressure over "
                         "the flight; the flown step is not the design's plant")
        if step_rad_s is None:
            sizing = run.plant_figures or step_figures(
                kp, ki, control.tf([abs(gain) * to_unit / unit_deg], [tau, 1.0]), horizon)
            step_rad_s = float(f"{step_size(sizing, fly_sc):.2g}")
        settle = [chosen.achieved_settling_s]
        if run.plant_figures is not None:
            settle.append(run.plant_figures.settling_s)
        duration = float(min(120.0, max(5.0, 3.0 * max(settle))))
        out = Path(out) if out else default_out_dir(f"{fly_sc.name}-design")
        run.flown = f = fly(fly_sc, kp, ki, step_rad_s, duration, out, in_process, plot,
                            progress)
        if f.saturated_steps:
            notes.append(f"the fins saturated in {f.saturated_steps} of {f.control_steps} "
                         "control steps: the flown loop was not linear, its figures are not "
                         "the design's; fly a smaller --step")
        return run


def _pct(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.2f} %"


def _sec(x: float | None) -> str:
    return "not settled" if x is None or not math.isfinite(x) else f"{x:.3f} s"


def format_run(run: DesignRun) -> str:
    from bridge.tools.design import format_design

    lines = []
    if run.model is not None:
        lines.append(f"identified  {run.model.describe()}  ({run.log})")
    lines.append(format_design(run.design, run.meeting))
    lines += [f"note        {n}" for n in run.notes or []]
    f = run.flown
    if f is None:
        return "\n".join(lines)
    d = run.flown_design
    which = "formulas'" if d is run.design else "meeting"
    sat = (f"saturated in {f.saturated_steps} of {f.control_steps} steps" if f.saturated_steps
           else "never saturated")
    lines += [
        f"flown       the {which} gains as Kp = {f.kp:.4f}, Ki = {f.ki:.4f} per "
        f"{f.output_unit_deg:g} deg of fin",
        f"step        {f.reference_rad_s:g} rad/s reference from rest; no disturbance, noise "
        f"or faults; {f.duration_s:.1f} s ({f.end_reason})",
        f"fins        peak {f.peak_fin_deg:.2f} deg of +-{f.fin_limit_deg:g}, {sat}",
        f"{'':12s}{'design model':>16s}{'scenario plant':>16s}{'flown':>16s}",
    ]
    pf = run.plant_figures
    lines.append(f"{'overshoot':12s}{_pct(d.achieved_overshoot_pct):>16s}"
                 f"{_pct(pf.overshoot_pct) if pf else '-':>16s}{_pct(f.overshoot_pct):>16s}")
    lines.append(f"{'settling 2%':12s}{_sec(d.achieved_settling_s):>16s}"
                 f"{_sec(pf.settling_s) if pf else '-':>16s}{_sec(f.settling_s):>16s}")
    lines.append(f"wrote       {f.log}, {f.scenario_file}")
    return "\n".join(lines)
