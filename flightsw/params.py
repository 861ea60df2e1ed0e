"""The flight software's parameters as a ground station sees them (MAVLink parameter
protocol), and the one function that changes one.

Each law declares its parameters (``Law.params``: name, bounds, how to read the value in
force) and how a set changes its configuration and state (``Law.apply_param``). Names follow
the autopilots' habits: a group prefix per law (``RR_`` for the rocket's roll rate, as PX4's
``FW_RR_*``), at most 16 characters, the unit in the name where it is not the law's own.
Every value travels as ``MAV_PARAM_TYPE_REAL32``; an integer one must be whole.

``apply`` is pure: the node calls it between two control steps, replay calls it at the step
the log recorded, and both get the same configuration and state. Gains change without a
kick: each law says how (the roll loop's integrator takes up the change).

A ground station's frames cost the control loop time, so the loop takes them a few at a
time: ``CommandQueue`` holds what has arrived and hands ``GCS_FRAMES_PER_STEP`` frames per
control step to ``ParamServer`` (or, for commands, FTP and stream requests, to
``gcs_services.Services``), and a PARAM_REQUEST_LIST is answered as autopilots answer
it, ``PARAM_VALUES_PER_STEP`` values per step rather than the whole list at once. Neither
changes what replay sees: a set is recorded at the step it was handled in.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any, NamedTuple

from bridge.wire import contract as c
from bridge.wire.ingress import Inbound
from bridge.wire.mavlink import COMPONENT_ID, SYSTEM_ID, Encoder, mavlink2, split_frames
from flightsw.gcs_services import SERVICE_TYPES, Services

STATUSTEXT_LEN = 50  # bytes in a STATUSTEXT's text
GCS_FRAMES_PER_STEP = 4  # ground-station frames the loop handles in one control step
GCS_PENDING_FRAMES = 64  # frames held for the next steps; more are dropped and counted
PARAM_VALUES_PER_STEP = 3  # values of a requested parameter list sent in one control step


class Param(NamedTuple):
    name: str
    lo: float
    hi: float
    get: Callable[[Any, Any], float]  # (cfg, state) -> the value in force
    integer: bool = False
    zero_off: bool = False  # 0 is accepted too, and means "no limit"
    read_only: bool = False  # shown, never set (a gain the law computes)

    def bounds(self) -> str:
        """The accepted values, as a ground station is told them."""
        return ("0 or " if self.zero_off else "") + f"{self.lo:g}..{self.hi:g}"


def table(cfg) -> tuple[Param, ...]:
    """The parameter list of a loop configuration, in ``param_index`` order."""
    return cfg.law.params(cfg)


def apply(cfg, state, name: str, value: float):
    """The configuration and state with parameter ``name`` at ``value`` (already checked)."""
    return cfg.law.apply_param(cfg, state, name, value)


def refusal(p: Param, cfg, value: float) -> tuple[str, str]:
    """Why ``value`` cannot be set, in full (for ``ParamChange.reason``) and as the STATUSTEXT
    a ground station shows, which must fit its 50 bytes whole: a cut text showed ranges that
    were not the ones checked (``0..100`` for ``0..100000``). ("", "") when it can be set."""
    head = f"PARAM_SET refused {p.name}"
    if p.read_only:
        return f"{p.name} is read-only", f"{head}: read-only"
    if not math.isfinite(value):
        return f"{p.name} {value} not finite", _fit(f"{head} {value:g}: not finite",
                                                    f"{head}: not finite")
    if not (p.lo <= value <= p.hi or (p.zero_off and value == 0.0)):
        return (f"{p.name} {value!r} outside {p.bounds()}",
                _fit(f"{head} {value:g} not in {p.bounds()}", f"{head}: {p.bounds()}"))
    if p.integer and value != int(value):
        return f"{p.name} {value!r} must be whole", _fit(f"{head} {value:g}: not whole",
                                                         f"{head}: not whole")
    return cfg.law.refuse_param(cfg, p.name, value)


def _fit(text: str, shorter: str) -> str:
    """``text``, or ``shorter`` (without the value) when a long value would not let it fit
    a STATUSTEXT."""
    return text if len(text.encode()) <= STATUSTEXT_LEN else shorter


class ParamServer:
    """Answers the MAVLink parameter protocol for the flight software.

    ``handle`` takes one accepted message and the loop's configuration and state, and returns
    them (changed by a PARAM_SET), the frames to send back (PARAM_VALUE for every request and
    every set, with the value actually in force; STATUSTEXT when a set is refused) and the
    ParamChange records to publish. Requests for another system or component are ignored.
    A PARAM_REQUEST_LIST is answered by ``stream``, a few values per control step, so a
    ground station that asks again and again costs the loop no more than one that asks once.
    """

    def __init__(self, cfg, encoder: Encoder, system_id: int = SYSTEM_ID,
                 component_id: int = COMPONENT_ID):
        self.params = table(cfg)
        self.index = {p.name: i for i, p in enumerate(self.params)}
        self.encoder = encoder
        self.ids = (system_id, component_id)
        self.seq = 0
        self._next: int | None = None  # next index of a list being sent, None: none is
        self.counters = {"param_requests": 0, "param_sets": 0, "param_sets_rejected": 0,
                         "param_not_for_us": 0, "param_lists_restarted": 0,
                         "param_values_streamed": 0}

    def _value(self, i: int, cfg, state) -> bytes:
        p = self.params[i]
        return self.encoder.param_value(p.name, p.get(cfg, state), len(self.params), i)

    def _for_us(self, msg) -> bool:
        ok = (msg.target_system in (0, self.ids[0])
              and msg.target_component in (0, self.ids[1]))
        if not ok:
            self.counters["param_not_for_us"] += 1
        return ok

    def stream(self, cfg, state,
               n: int = PARAM_VALUES_PER_STEP) -> bytes:
        """The next ``n`` values of a requested list, with the values in force now; b"" when
        no list is being sent. Called once per control step."""
        if self._next is None:
            return b""
        start, end = self._next, min(self._next + n, len(self.params))
        self._next = None if end == len(self.params) else end
        self.counters["param_values_streamed"] += end - start
        return b"".join(self._value(i, cfg, state) for i in range(start, end))

    def handle(self, msg, cfg, state, t_ns: int,
               ) -> tuple[Any, Any, bytes, list[c.ParamChange]]:
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return cfg, state, b"", []
        if not self._for_us(msg):
            return cfg, state, b"", []
        if kind == "PARAM_REQUEST_LIST":  # sent by ``stream``; a new request starts it over
            self.counters["param_requests"] += 1
            self.counters["param_lists_restarted"] += self._next is not None
            self._next = 0
            return cfg, state, b"", []
        name = _name(msg.param_id)
        if kind == "PARAM_REQUEST_READ":
            self.counters["param_requests"] += 1
            i = msg.param_index if msg.param_index >= 0 else self.index.get(name, -1)
            if not 0 <= i < len(self.params):
                return cfg, state, b"", []  # unknown: no answer, as the protocol has it
            return cfg, state, self._value(i, cfg, state), []
        self.counters["param_sets"] += 1
        source = f"mavlink {msg.get_srcSystem()}/{msg.get_srcComponent()}"
        requested = float(msg.param_value)
        i = self.index.get(name)
        if i is None:
            self.counters["param_sets_rejected"] += 1
            why = f"unknown parameter {name}"
            shown = name.encode("ascii", "replace").decode()  # 16 bytes at most
            text = self.encoder.statustext(f"unknown parameter {shown}",
                                           mavlink2.MAV_SEVERITY_WARNING)
            return cfg, state, text, [self._change(t_ns, state, name, math.nan, math.nan,
                                                   requested, source, why)]
        p = self.params[i]
        old = p.get(cfg, state)
        why, shown = refusal(p, cfg, requested)
        if why:
            self.counters["param_sets_rejected"] += 1
            frames = self._value(i, cfg, state) + self.encoder.statustext(
                shown, mavlink2.MAV_SEVERITY_WARNING)
            return cfg, state, frames, [self._change(t_ns, state, name, old, old, requested,
                                                     source, why)]
        cfg, state = apply(cfg, state, name, requested)
        return cfg, state, self._value(i, cfg, state), [
            self._change(t_ns, state, name, old, requested, requested, source, "")]

    def _change(self, t_ns, state, name, old, new, requested, source, why) -> c.ParamChange:
        ch = c.ParamChange(seq=self.seq, t_ns=t_ns, step=state.steps, name=name, old=old,
                           new=new, requested=requested, accepted=not why, source=source,
                           reason=why)
        self.seq += 1
        return ch


def _name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    return raw.split("\x00", 1)[0]


def replay_changes(cfg, state, changes: list[c.ParamChange],
                   ) -> tuple[Any, Any]:
    """Apply the accepted ones of ``changes`` (recorded at one step), in recorded order."""
    for ch in changes:
        if ch.accepted:
            cfg, state = apply(cfg, state, ch.name, ch.new)
    return cfg, state


class CommandQueue:
    """The ground station's frames, waiting for the control loop.

    ``put`` takes a payload as the bridge published it (any number of accepted frames) and
    splits it by the frames' headers alone, which is cheap; decoding and answering are not, so
    ``step`` handles at most ``per_step`` frames and the rest wait for the next steps. At most
    ``capacity`` frames wait: what arrives beyond that is dropped and counted
    (``dropped_gcs_overflow``), as a full radio link would drop it. Without this a peer
    flooding parameter requests made one control step handle hundreds of them and miss its
    deadline. ``step`` also sends the next values of a requested list (``ParamServer.stream``).
    Frames of ``SERVICE_TYPES`` go to ``services`` (by default one answering for the server's
    system and component), within the same budget.
    """

    def __init__(self, server: ParamServer, inbound: Inbound,
                 per_step: int = GCS_FRAMES_PER_STEP, capacity: int = GCS_PENDING_FRAMES,
                 services: Services | None = None):
        self.server, self.inbound = server, inbound
        self.services = services if services is not None else Services(server.encoder,
                                                                        *server.ids)
        self.per_step = per_step
        self.frames: deque[bytes] = deque()
        self.capacity = capacity
        self.counters = {"gcs_frames_handled": 0, "dropped_gcs_overflow": 0,
                         "gcs_frames_pending_max": 0}

    @property
    def pending(self) -> int:
        return len(self.frames)

    def put(self, payload: bytes) -> None:
        for _msgid, frame in split_frames(payload):
            if len(self.frames) < self.capacity:
                self.frames.append(frame)
            else:
                self.counters["dropped_gcs_overflow"] += 1
        k = self.counters
        k["gcs_frames_pending_max"] = max(k["gcs_frames_pending_max"], len(self.frames))

    def step(self, cfg, state, t_ns: int,
             ) -> tuple[Any, Any, bytes, list[c.ParamChange]]:
        """Between two control steps (the one at ``t_ns`` done): the configuration and state
        with what the next few frames set, the answers to send, the changes to publish."""
        out, changes = b"", []
        for _ in range(min(self.per_step, len(self.frames))):
            self.counters["gcs_frames_handled"] += 1
            for msg, _raw in self.inbound.feed(self.frames.popleft()):
                if msg.get_type() in SERVICE_TYPES:
                    out += self.services.handle(msg)
                    continue
                cfg, state, frames, new = self.server.handle(msg, cfg, state, t_ns)
                out += frames
                changes += new
        return cfg, state, out + self.server.stream(cfg, state), changes
