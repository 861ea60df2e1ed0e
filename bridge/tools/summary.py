"""The figures of a flight, computed from its MCAP log alone.

Reading the log rather than trusting the processes means ``summary.json`` describes exactly
what was recorded; ``arc-sitl run`` adds only what a log cannot know (the processes' exit
codes). The log's messages are decoded with the contract's types of its own flight (its
vehicle's sample and truth, its law's info record, from the scenario stored in it), so a
renamed field is an error, not a silent gap.

The common fields are the same for every vehicle; the vehicle adds its own
(``VehicleSpec.summary``: the rocket's apogee and roll rates, a state-space vehicle's
``states`` and ``settling_time_s``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bridge import logs
from bridge.logs import LogError
from bridge.wire import contract as c
from bridge.wire.screen import rejected_of


class FlightLog:
    """A flight's log, decoded: its scenario, topics, metadata and the messages of each
    contract topic (``of(key)``). A truncated log is read up to its last complete chunk.
    ``in_memory`` makes one of a flight that was never written (a campaign's)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.log = logs.read(path)
        self.scenario = logs.flight_scenario(self.log)
        self.meta = self.log.metadata.get("run", {})
        self.topics = c.topics(self.scenario, self.meta.get("controller"))
        self.truncated = not self.log.complete
        self._cache: dict[str, list] = {}

    @classmethod
    def in_memory(cls, scenario, meta: dict[str, str], messages: dict[str, list],
                  counts: dict[str, int] | None = None) -> FlightLog:
        """The messages a flight wrote, as the objects it wrote (key -> list, in order), read
        as its log would read: summarising them gives what summarising the log gives.
        ``counts``: messages per topic, when the flight wrote more than it keeps here (its
        log's decoded MAVLink copies)."""
        self = cls.__new__(cls)
        self.path = Path(f"<{scenario.name} in memory>")
        self.log = None
        self.scenario, self.meta, self.truncated = scenario, dict(meta), False
        self.topics = c.topics(scenario, self.meta.get("controller"))
        self._cache = {k: sorted(v, key=lambda m: m.seq) if v and hasattr(v[0], "seq")
                       else list(v) for k, v in messages.items() if k in self.topics.json}
        self._counts = dict(sorted(counts.items())) if counts is not None else {
            k: len(v) for k, v in sorted(messages.items()) if v}
        return self

    def of(self, key: str) -> list:
        if key not in self._cache:
            cls = self.topics.json.get(key)
            self._cache[key] = (logs.decoded(self.log, key, cls)
                                if cls is not None and self.log is not None else [])
        return self._cache[key]

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic."""
        return self.log.topic_counts() if self.log is not None else dict(self._counts)

    def report(self, key: str) -> c.NodeReport | None:
        reps = self.of(key)
        return reps[-1] if reps else None

    @property
    def truth(self) -> list:
        return self.of(c.KEY_TRUTH)

    @property
    def control(self) -> list:
        return self.of(c.KEY_FSW_CONTROL)


def summarize(path: Path | FlightLog, processes: dict[str, dict] | None = None
              ) -> dict[str, Any]:
    """The figures of a flight: a log's path, or a ``FlightLog`` already read (or made in
    memory)."""
    flight = path if isinstance(path, FlightLog) else FlightLog(path)
    path = flight.path
    truth, control, meta = flight.truth, flight.control, flight.meta
    plant = flight.report(c.KEY_PLANT_REPORT)
    fsw = flight.report(c.KEY_FSW_REPORT)
    bridge = flight.report(c.KEY_BRIDGE_REPORT)
    if not truth:
        raise LogError(f"{path}: no {c.KEY_TRUTH} messages: not a flight log of this project")
    faults = [{"t_s": f.t_ns * 1e-9, "fault": f"{f.target}:{f.kind}", "phase": f.phase}
              for f in flight.of(c.KEY_FAULT)]
    reports = [r for r in (plant, fsw, bridge) if r]
    drops: dict[str, int] = {}
    for r in reports:
        for k, v in r.counters.items():
            if k.startswith("dropped_") and v:
                drops[f"{r.node}.{k}"] = v
    rejected = {r.node: rejected_of(r.counters) for r in reports if rejected_of(r.counters)}
    sim = plant.sim_time_s if plant else truth[-1].t_ns * 1e-9
    wall = plant.wall_time_s if plant else None
    out: dict[str, Any] = {
        "scenario": meta.get("scenario", ""),
        "vehicle": flight.scenario.plant,
        "log_truncated": flight.truncated,
        "controller": meta.get("controller", ""),
        "mode": meta.get("mode", ""),
        "end_reason": _end_reason(flight, plant, bridge),
        "sim_time_s": sim,
        "wall_time_s": wall,
        "realtime_factor": sim / wall if wall else None,
        "control_steps": len(control),
        "saturated_fraction": (sum(1 for x in control if x.saturated) / len(control)
                               if control else 0.0),
    }
    out.update(flight.scenario.vehicle_spec.summary(flight.scenario, truth, control))
    events = flight.of(c.KEY_PLANT_EVENT)
    if events:
        out["events"] = [{"t_s": e.t_ns * 1e-9, "kind": e.kind, "detail": e.detail}
                         for e in events]
    out.update(messages=flight.topic_counts(), dropped_messages=sum(drops.values()),
               drops=drops, faults=faults)
    if rejected:  # messages not of the contract's form, by process and key
        out["rejected"] = rejected
    if fsw and "period_error_median_s" in fsw.stats:
        st = fsw.stats
        out["loop_period_s"] = st["period_s"]
        out["loop_period_error_median_s"] = st["period_error_median_s"]
        out["loop_period_error_p99_s"] = st["period_error_p99_s"]
        out["loop_period_error_max_s"] = st["period_error_max_s"]
        out["missed_deadlines"] = fsw.counters.get("missed_deadlines", 0)
        out["loop_overruns"] = fsw.counters.get("overruns", 0)
        out["loop_cycle_time_max_s"] = st.get("cycle_time_max_s")
        if fsw.counters.get("stalls"):
            out["loop_stalls"] = fsw.counters["stalls"]
            out["loop_longest_stall_s"] = st.get("longest_stall_s")
    if plant and "lockstep_wait_mean_s" in plant.stats:
        out.update(_lockstep_split(plant.stats, fsw.stats if fsw else {}))
    out.update(_cpu(reports, len(control)))
    out.update(_links(flight, bridge))
    if processes is not None:
        out["processes"] = processes
    out["verdict"] = verdict(flight.scenario, truth, control, meta.get("controller") or None)
    return out


def _lockstep_split(plant: dict, fsw: dict) -> dict[str, float]:
    """Where a lockstep control step's wall time goes, means of the processes' own clocks (the
    parts add up to the step): the plant's work (physics, sensors, publishing), the flight
    software's (decode, law, encode, publish), and the rest of the plant's wait for the
    answer: the two hops, the scheduler, and whatever else the cores were doing."""
    out = {"lockstep_plant_work_mean_s": plant["lockstep_work_mean_s"],
           "lockstep_answer_wait_mean_s": plant["lockstep_wait_mean_s"]}
    if "lockstep_work_mean_s" in fsw:
        out["lockstep_fsw_work_mean_s"] = fsw["lockstep_work_mean_s"]
        out["lockstep_hops_mean_s"] = max(
            plant["lockstep_wait_mean_s"] - fsw["lockstep_work_mean_s"], 0.0)
    return out


CPU_FIGURES = {"cpu_per_step_s": "loop_cpu_s", "waits_per_step": "loop_waits",
               "preempted_per_step": "loop_preempted"}


def _cpu(reports, steps: int) -> dict[str, dict[str, float]]:
    """What each process's flight loop cost the machine, per control step, by process: the
    CPU time of all its threads [s], how often its threads waited (voluntary context
    switches) and how often one was preempted. Flights of separate processes only (the
    reports of an in-process flight carry none: its step is its CPU)."""
    out: dict[str, dict[str, float]] = {}
    for name, stat in CPU_FIGURES.items():
        per = {r.node: r.stats[stat] / steps for r in reports if stat in r.stats and steps}
        if per:
            out[name] = per
    return out


def _end_reason(flight: FlightLog, plant, bridge) -> str:
    """Why the flight ended: the plant's word, or, without its report, what the log says of
    how it was cut short."""
    if plant:
        return plant.reason
    if bridge and bridge.reason.startswith("error"):
        return bridge.reason  # e.g. the plant went away without its report
    if flight.truncated:
        return "error: the log was cut short (its recorder stopped mid-flight)"
    return "no plant report (log truncated?)"


def verdict(sc, truth: list, control: list, controller: str | None = None) -> dict[str, Any]:
    """Was the flight under control? ``[verdict]`` (``bridge.wire.scenario.Verdict``) says
    what counts against it: commands at a limit too often or too long, an actuator banging
    between its stops (a limit cycle), a truth field beyond a bound. ``problems`` says each
    with its times; ``advice`` is the scenario's, said only when there is a problem."""
    v = sc.verdict
    problems: list[str] = []
    if control:
        period = sc.timing.control_period_ns * 1e-9
        frac = sum(1 for r in control if r.saturated) / len(control)
        run, longest, start, longest_start = 0, 0, 0.0, 0.0
        for r in control:
            if r.saturated:
                if run == 0:
                    start = r.t_ns * 1e-9
                run += 1
                if run > longest:
                    longest, longest_start = run, start
            else:
                run = 0
        if frac > v.max_saturated_fraction or longest * period > v.max_saturated_run_s:
            problems.append(f"commands at their limit for {100 * frac:.0f} % of the flight "
                            f"(longest {longest * period:.2f} s, from {longest_start:.2f} s)")
        law = sc.law_for(controller)
        acts = sc.vehicle_spec.actuators(sc)
        n = len(law.commands_of(control[0]))  # the roll law's one command moves both fins
        for i, act in enumerate(acts[:n]):
            name = act.name if n == len(acts) else "the command"
            swings = _swings(control, law, i, act.limit, v.limit_cycle_gap_s)
            if len(swings) >= v.limit_cycle_swings:
                problems.append(f"{name} swung between its stops {len(swings)} times from "
                                f"{swings[0]:.2f} s to {swings[-1]:.2f} s (a limit cycle)")
    for name, bound in v.max_abs.items():
        worst = max(truth, key=lambda r: abs(getattr(r, name)))
        value = getattr(worst, name)
        if not abs(value) <= bound:  # NaN too
            problems.append(f"{name} reached {value:.4g} at {worst.t_ns * 1e-9:.2f} s "
                            f"(the scenario's bound: {bound:g})")
    out: dict[str, Any] = {"under_control": not problems, "problems": problems}
    if problems and v.advice:
        out["advice"] = v.advice
    return out


def _swings(control: list, law, index: int, limit: float, gap_s: float) -> list[float]:
    """The times of the longest chain of swings of one actuator's command from one stop to
    the other (within 2 % of its limit), each within ``gap_s`` of the one before."""
    if limit <= 0:
        return []
    side, best, chain = 0, [], []
    for r in control:
        u = law.commands_of(r)[index]
        at = 1 if u >= 0.98 * limit else -1 if u <= -0.98 * limit else 0
        if at == 0 or at == side:
            continue
        t = r.t_ns * 1e-9
        if side != 0:  # from the other stop
            if chain and t - chain[-1] > gap_s:
                chain = []
            chain.append(t)
            if len(chain) > len(best):
                best = list(chain)
        side = at
    return best


def verdict_line(summary: dict[str, Any]) -> str:
    """The verdict in one line, for the end of the terminal's summary."""
    v = summary.get("verdict")
    if not v:
        return ""
    if v["under_control"]:
        return "verdict: under control"
    line = "verdict: NOT under control: " + "; ".join(v["problems"])
    return line + (f". Try: {v['advice']}" if v.get("advice") else "")


def _links(flight: FlightLog, bridge: c.NodeReport | None) -> dict[str, Any]:
    """Parameter changes, and the MAVLink links' figures from the bridge's report."""
    out: dict[str, Any] = {}
    changes = flight.of(c.KEY_FSW_PARAM)
    if changes:
        out["param_changes"] = [
            {"t_s": ch.t_ns * 1e-9, "step": ch.step, "name": ch.name, "old": ch.old,
             "new": ch.new, "accepted": ch.accepted, "source": ch.source,
             **({"reason": ch.reason} if ch.reason else {})}
            for ch in changes]
    events = flight.of(c.KEY_LINK_EVENT)
    if events:
        out["link_events"] = [{"t_s": e.t_ns * 1e-9, "link": e.link, "kind": e.kind}
                              for e in events]
    if not bridge:
        return out
    k, st = bridge.counters, bridge.stats
    gcs = {name[4:]: v for name, v in k.items() if name.startswith("gcs_")}
    gcs.update({f"dropped_{name[12:]}": v for name, v in k.items()
                if name.startswith("dropped_gcs_")})
    if gcs:
        out["gcs"] = gcs
    if "hil_samples_sent" in k:
        hil = {name[4:]: v for name, v in k.items() if name.startswith("hil_")}
        hil.update({f"dropped_{name[12:]}": v for name, v in k.items()
                    if name.startswith("dropped_hil_")})
        hil.update({name[4:]: v for name, v in st.items() if name.startswith("hil_")})
        out["hil"] = dict(sorted(hil.items()))
    return out


def table(summary: dict[str, Any]) -> str:
    """The summary as aligned text for the terminal (the verdict is ``verdict_line``'s)."""
    lines = []
    for k, v in summary.items():
        if k == "verdict":
            continue
        if isinstance(v, list):
            lines.append(f"{k:28s} {'; '.join(_fmt(x) for x in v) or '-'}")
            continue
        if isinstance(v, dict):
            if not v:
                lines.append(f"{k:28s} -")
                continue
            lines.append(f"{k}:")
            for kk, vv in v.items():
                lines.append(f"  {kk:26s} {_fmt(vv)}")
        else:
            lines.append(f"{k:28s} {_fmt(v)}")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items())
    return str(v)
