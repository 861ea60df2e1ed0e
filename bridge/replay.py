"""``arc-sitl replay LOG.mcap --verify``: re-fly the current flight software against a
recorded flight and compare every command with the one in the log. The same for every vehicle
and law: the sample, info and command types come from the log's own scenario.

The recorded sensor stream (samples, and the clock ticks that stand in for lost ones) is
fed to ``flightsw.core.control_step`` in recorded order with the recorded timestamps, on the
recorded control schedule: no wall clock, no Zenoh, the same code as the flight. Unchanged code
reproduces every command bit for bit, on lockstep and real-time logs alike. A change (another
preset, a gain, a code change) is reported as the first divergent step and the largest
difference.

The log carries what it takes: the scenario files as attachments (``scenario/<file>``) and the
run's options in the ``run`` metadata record, both written when it was recorded. Parameters a
ground station changed in flight (``arc/fsw/param``) are applied at the control steps the log
says they took effect at, so a flight with a gain change replays exactly too.

What re-flies is pluggable (``refly(..., step_with=)``): a function of the configuration that
returns the period to fly in place of ``control_step``, with its signature. ``--controller c``
(``C_LAW``) flies the log's controller in the flight computer's C law
(``flightsw.c_law.replay_step``, float32), so the report is the float32 effect, measured.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from bridge import logs
from bridge.logs import LogError
from bridge.recorder import SCENARIO_ATTACHMENT, Recorder
from bridge.wire import contract as c
from bridge.wire import scenario as scn
from flightsw.core import (
    control_step,
    initial_state,
    is_control_sample,
    law_options,
    make_config,
)
from flightsw.params import replay_changes

C_LAW = "c"  # replay --controller c: the log's controller, in the C law


@dataclass(frozen=True)
class Divergence:
    step: int  # control step counter
    t_ns: int
    sample_seq: int
    actuator: int  # the first command that differs
    recorded: float  # in the actuator's unit
    replayed: float
    recorded_step: int = -1  # the recorded step's own counter (``step`` plus the steps lost
                             # from the log before it)

    @property
    def size(self) -> float:
        return abs(self.replayed - self.recorded)


@dataclass(frozen=True)
class VerifyResult:
    steps: int  # control steps re-flown
    compared: int  # of them, with a recorded command to compare against
    first: Divergence | None
    max_abs_diff: float  # over every command, in the actuators' units
    max_at_t_ns: int
    unit: str = "rad"  # the first actuator's, for the report
    differing: int = 0  # of the steps compared, those with any command different
    lost: int = 0  # control steps the log does not have (gaps in the recorded step counter)
    first_lost: int = -1  # the recorded step counter of the first of them

    @property
    def identical(self) -> bool:
        return self.first is None and self.compared == self.steps and not self.lost

    @property
    def agrees_up_to_the_loss(self) -> bool:
        """Every step before the first one the log lost is re-flown bit for bit: what a lossy
        log can show (a law with state cannot be followed past a step whose input is unknown)."""
        d = self.first
        return d is None or (self.lost > 0 and d.recorded_step > self.first_lost)


@dataclass
class RecordedFlight:
    scenario: scn.Scenario
    meta: dict[str, str]
    sensors: list[tuple[int, object]]  # (t_ns, sample or ClockTick) in recorded order
    control: list  # the law's info records: what the flight software computed, by step
    attachments: list[tuple[str, bytes]]  # the scenario files, as stored
    truncated: bool = False  # the log was cut short; what is here is up to its last chunk
    params: list[c.ParamChange] = field(default_factory=list)  # in-flight parameter sets


def read_flight(path: Path) -> RecordedFlight:
    """The recorded flight software's inputs and outputs, and the scenario they ran with. A
    truncated log is read up to its last complete chunk."""
    log = logs.read(path)
    meta = log.metadata.get("run", {})
    attachments = [(a.name, a.data) for a in log.attachments
                   if a.name.startswith(f"{SCENARIO_ATTACHMENT}/")]
    try:
        sc = logs.flight_scenario(log)
    except LogError as exc:
        raise LogError(f"{exc}, cannot re-fly it") from None
    topics = c.topics(sc, meta.get("controller"))
    sensors: list[tuple[int, int, object]] = []
    control: list = []
    params: list[c.ParamChange] = []
    seen = set()
    for topic, _t, data in log.by_topic(topics.sample_key, c.KEY_TICK, c.KEY_FSW_CONTROL,
                                        c.KEY_FSW_PARAM):
        seen.add(topic)
        if topic == c.KEY_FSW_CONTROL:
            control.append(_decode(path, topics.info, data))
        elif topic == c.KEY_FSW_PARAM:
            params.append(_decode(path, c.ParamChange, data))
        else:
            m = _decode(path, topics.sample if topic == topics.sample_key else c.ClockTick,
                        data)
            sensors.append((m.t_ns, m.seq, m))
    for need in (topics.sample_key, c.KEY_FSW_CONTROL):
        if need not in seen:
            raise LogError(f"{path}: no {need} channel: not a flight log of this project, "
                           "or one recorded without its flight software")
    sensors.sort(key=lambda x: (x[0], x[1]))
    control.sort(key=lambda x: x.seq)
    params.sort(key=lambda x: x.seq)
    return RecordedFlight(sc, meta, [(t, m) for t, _, m in sensors], control, attachments,
                          truncated=not log.complete, params=params)


def _decode(path: Path, cls, data: bytes):
    try:
        return cls.decode(data)
    except c.ContractError as exc:
        raise LogError(f"{path}: a message does not match this version's contract: "
                       f"{exc}") from None


def parse_gains(items: list[str]) -> dict[str, float]:
    """``kp=3.5`` style overrides."""
    out = {}
    for item in items:
        k, sep, v = item.partition("=")
        if not sep or k not in ("kp", "ki", "kd", "tf"):
            raise ValueError(f"--gain {item!r}: expected kp=, ki=, kd= or tf= and a number")
        try:
            out[k] = float(v)
        except ValueError:
            raise ValueError(f"--gain {item!r}: {v!r} is not a number") from None
    return out


def refly(flight: RecordedFlight, controller: str | None = None,
          gains: dict[str, float] | None = None, step_with=None) -> list[c.ControlInfo]:
    """Run the flight software over the recorded sensor stream; its ControlInfo per step.
    ``step_with(cfg)``, if given, returns the period function flown instead of
    ``control_step`` (same arguments and results; it may keep its own state, and must give
    the state's ``steps``); such a law takes no in-flight parameter changes.

    The steps follow the recorded schedule: each recorded control step names the sample it
    used (``sample_seq``; -1 for a period without one), so a real-time log, whose loop took
    the newest sample at its own deadlines, replays as exactly as a lockstep one. Without a
    recorded schedule, every control-period sample and clock tick is a step, as in lockstep.
    """
    meta = flight.meta
    same = controller in (None, meta.get("controller"))
    fin_deg = float(meta["fin_deg"]) if meta.get("fin_deg") and same else None
    step_at = float(meta["step_at_s"]) if meta.get("step_at_s") and same else None
    cfg = make_config(flight.scenario, controller or meta.get("controller") or None,
                      **law_options(meta.get("anti_windup", "conditional"), fin_deg, step_at))
    if gains is None and same and meta.get("gains"):  # a re-flown log names its gains
        gains = parse_gains(meta["gains"].split(","))
    for name, value in (gains or {}).items():
        cfg = cfg.law.override(cfg, name, value)
    if flight.control:
        by_seq = {m.seq: m for _, m in flight.sensors if not isinstance(m, c.ClockTick)}
        schedule = [(step.t_ns, by_seq.get(step.sample_seq)) for step in flight.control
                    if step.sample_seq < 0 or step.sample_seq in by_seq]
    else:
        schedule = [(t, None if isinstance(m, c.ClockTick) else m) for t, m in flight.sensors
                    if isinstance(m, c.ClockTick) or is_control_sample(cfg, m)]
    at_step: dict[int, list[c.ParamChange]] = {}
    for ch in flight.params:
        at_step.setdefault(ch.step, []).append(ch)
    step = control_step
    if step_with is not None:
        set_in_flight = [ch.name for ch in flight.params if ch.accepted]
        if set_in_flight:
            raise ValueError(f"this flight's {', '.join(sorted(set(set_in_flight)))} changed "
                             "in flight: the law it is to be re-flown with has fixed gains")
        step = step_with(cfg)
    state = initial_state(cfg)
    out = []
    for t_ns, sample in schedule:
        changes = at_step.get(state.steps)
        if changes:  # what a ground station set in flight, at the step it took effect
            cfg, state = replay_changes(cfg, state, changes)
        state, _fin, info, _ = step(cfg, state, sample, t_ns)
        out.append(info)
    return out


def verify(flight: RecordedFlight, replayed: list) -> VerifyResult:
    """Compare step by step, matched by (time, sample used): a recorded step that the log
    lost (a real-time publisher drops rather than blocks) is counted as missing, not as a
    divergence. Time alone is not enough: in real time a period without a new sample and the
    next one that gets it can carry the same time; steps that share both are matched in
    their order."""
    first = None
    worst, worst_t = 0.0, 0
    law = flight_law(flight)
    recorded: dict[tuple[int, int], deque] = {}
    for r in flight.control:
        recorded.setdefault((r.t_ns, r.sample_seq), deque()).append(r)
    compared = differing = 0
    for k, new in enumerate(replayed):
        same = recorded.get((new.t_ns, new.sample_seq))
        if not same:
            continue
        old = same.popleft()  # the recorded steps that share a key, in their order
        compared += 1
        differs = False
        for j, (a, b) in enumerate(zip(law.commands_of(old), law.commands_of(new),
                                       strict=True)):
            if a != b and not (a != a and b != b):  # NaN equals NaN here
                differs = True
                if first is None:
                    first = Divergence(k, new.t_ns, new.sample_seq, j, a, b, old.seq)
                if abs(a - b) > worst:
                    worst, worst_t = abs(a - b), new.t_ns
        differing += differs
    steps = len(replayed)
    if flight.truncated:  # steps past the cut were never in the log
        last = max((t for t, _ in recorded), default=0)
        steps = sum(1 for r in replayed if r.t_ns <= last)
    # a real-time publisher drops rather than blocks: a step whose record was lost leaves a
    # gap in the recorded counter, and its input (which sample, if any) with it
    seqs = [r.seq for r in flight.control]
    gaps = [(a, b) for a, b in zip(seqs, seqs[1:], strict=False) if b > a + 1]
    lost = sum(b - a - 1 for a, b in gaps)
    acts = flight.scenario.vehicle_spec.actuators(flight.scenario)
    return VerifyResult(steps, compared, first, worst, worst_t, acts[0].unit if acts else "",
                        differing, lost, gaps[0][0] + 1 if gaps else -1)


def flight_law(flight: RecordedFlight):
    """The law the log's flight flew: its recorded controller's, else the scenario's."""
    name = flight.meta.get("controller")
    sc = flight.scenario
    section = sc.controllers.get(name, sc.controller) if name else sc.controller
    from bridge.wire import plugins

    return plugins.law(section.law)


def write_reflown(flight: RecordedFlight, replayed: list, path: Path,
                  controller: str | None, gains: dict[str, float], with_law: str = "") -> None:
    """A new log with the recorded sensor stream and the re-flown commands (``with_law``:
    what flew them in place of ``control_step``, e.g. ``C_LAW``)."""
    meta = dict(flight.meta, replay_of=flight.meta.get("scenario", ""),
                controller=controller or flight.meta.get("controller", ""),
                gains=",".join(f"{k}={v!r}" for k, v in gains.items()))
    if with_law:
        meta["reflown_with"] = with_law
    if controller not in (None, flight.meta.get("controller")):
        meta.update(fin_deg="", step_at_s="")  # they belonged to the open-loop preset
    topics = c.topics(flight.scenario, meta["controller"] or None)
    rec = Recorder(path, metadata=meta, topics=topics.json)
    for name, data in flight.attachments:
        rec.attach(name, data)
    for t_ns, m in flight.sensors:
        rec.write_contract(c.KEY_TICK if isinstance(m, c.ClockTick) else topics.sample_key,
                           t_ns, m.encode())
    for info in replayed:
        rec.write_contract(c.KEY_FSW_CONTROL, info.t_ns, info.encode())
    for ch in flight.params:
        rec.write_contract(c.KEY_FSW_PARAM, ch.t_ns, ch.encode())
    rec.close()


def report(result: VerifyResult, truncated: bool = False) -> str:
    note = (" (the log was cut short: these are the steps it kept, up to its last complete "
            "chunk)") if truncated else ""
    if result.identical:
        return f"identical: {result.steps} control steps, every command bit for bit{note}"
    lines = [note.strip(" ()")] if note else []
    if result.compared != result.steps:
        lines.append(f"{result.steps - result.compared} of {result.steps} steps have no "
                     "recorded command to compare (lost from the log)")
    if result.lost:
        lines.append(f"{result.lost} control steps lost from the log, the first at recorded "
                     f"step {result.first_lost}: a re-fly cannot follow the flight past a step "
                     "whose input the log does not have")
    d = result.first
    if d is not None:
        u = result.unit
        lines.append(f"first divergence at step {d.step} (t = {d.t_ns * 1e-9:.3f} s, sample "
                     f"{d.sample_seq}): actuator {d.actuator} recorded {d.recorded!r} {u}, "
                     f"now {d.replayed!r} {u}, a difference of {d.size:.6g} {u}")
        if result.lost:
            lines.append("it comes after the first lost step: every step before it agrees"
                         if result.agrees_up_to_the_loss else
                         "it comes before any lost step: the flight software differs")
        lines.append(f"largest difference {result.max_abs_diff:.6g} {u} at t = "
                     f"{result.max_at_t_ns * 1e-9:.3f} s; {result.differing} of "
                     f"{result.compared} steps differ")
    return "\n".join(lines)
