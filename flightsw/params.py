"""The flight software's parameters as a ground station sees them (MAVLink parameter
protocol), and the one function that changes one.

Names follow the autopilots' habits: a group prefix (``RR_``, roll rate, as PX4's ``FW_RR_*``
and ArduPilot's ``RLL_RATE_*``), at most 16 characters, the unit in the name where it is not
the controller's own (the project's rule for every field). Every value travels as
``MAV_PARAM_TYPE_REAL32``; the integer one (``RR_STALE_PER``) must be whole.

=================  ===============================================  ==================
name               what                                             range
=================  ===============================================  ==================
``RR_KP``          proportional gain (controller units per rad/s)   0 .. 1000
``RR_KI``          integral gain                                    0 .. 1000
``RR_KD``          derivative gain                                  0 .. 1000
``RR_TF``          derivative filter time constant [s]              0 .. 10
``RR_REF_RAD_S``   roll-rate set point [rad/s]                      -50 .. 50
``RR_OUT_LIM_DEG`` fin command limit [deg]                          0.1 .. the fins' own
``RR_SLEW_DEG_S``  fin command slew limit [deg/s], 0 none           0 .. 100000
``RR_STALE_PER``   control periods without a gyro sample before     1 .. 1000
                   the failsafe
``RR_MAX_RAD_S``   largest valid gyro reading [rad/s]               0.1 .. 1000
=================  ===============================================  ==================

``apply`` is pure: the node calls it between two control steps, replay calls it at the step
the log recorded, and both get the same configuration and state. A gain change goes through
``controller.retune``, so the fin command does not jump when a gain does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from bridge import contract as c
from bridge.mavlink_codec import COMPONENT_ID, SYSTEM_ID, Encoder, mavlink2

from .controller import retune
from .core import LoopConfig, LoopState


class Param(NamedTuple):
    name: str
    lo: float
    hi: float
    get: Callable[[LoopConfig], float]
    integer: bool = False


def _deg(rad: float) -> float:
    return math.degrees(rad)


def table(fin_limit_deg: float) -> tuple[Param, ...]:
    """The parameter list, in ``param_index`` order. ``fin_limit_deg`` bounds the command
    limit: the fins cannot go further than they go."""
    return (
        Param("RR_KP", 0.0, 1000.0, lambda k: k.gains.kp),
        Param("RR_KI", 0.0, 1000.0, lambda k: k.gains.ki),
        Param("RR_KD", 0.0, 1000.0, lambda k: k.gains.kd),
        Param("RR_TF", 0.0, 10.0, lambda k: k.gains.tf),
        Param("RR_REF_RAD_S", -50.0, 50.0, lambda k: k.reference_rad_s),
        Param("RR_OUT_LIM_DEG", 0.1, fin_limit_deg,
              lambda k: _deg(k.limits.output_limit * k.output_scale_rad)),
        Param("RR_SLEW_DEG_S", 0.0, 100_000.0, lambda k: _deg(k.output_rate_rad_s)),
        Param("RR_STALE_PER", 1.0, 1000.0, lambda k: float(k.stale_periods), integer=True),
        Param("RR_MAX_RAD_S", 0.1, 1000.0, lambda k: k.max_valid_rate_rad_s),
    )


def apply(cfg: LoopConfig, state: LoopState, name: str,
          value: float) -> tuple[LoopConfig, LoopState]:
    """The configuration and state with parameter ``name`` at ``value`` (already checked).
    Gains change bumplessly: the integrator takes up the change (``controller.retune``)."""
    gain = {"RR_KP": "kp", "RR_KI": "ki", "RR_KD": "kd", "RR_TF": "tf"}.get(name)
    if gain is not None:
        new = cfg.gains._replace(**{gain: value})
        pid = retune(cfg.gains, new, cfg.limits, state.pid)
        return cfg._replace(gains=new), state._replace(pid=pid)
    if name == "RR_REF_RAD_S":
        return cfg._replace(reference_rad_s=value), state
    if name == "RR_OUT_LIM_DEG":
        limit = math.radians(value) / cfg.output_scale_rad
        return cfg._replace(limits=cfg.limits._replace(output_limit=limit)), state
    if name == "RR_SLEW_DEG_S":
        return cfg._replace(output_rate_rad_s=math.radians(value)), state
    if name == "RR_STALE_PER":
        return cfg._replace(stale_periods=int(value)), state
    if name == "RR_MAX_RAD_S":
        return cfg._replace(max_valid_rate_rad_s=value), state
    raise KeyError(name)


def check(p: Param, cfg: LoopConfig, value: float) -> str:
    """Why ``value`` cannot be set, or "" when it can."""
    if not math.isfinite(value):
        return f"{p.name} not finite"
    if not p.lo <= value <= p.hi:
        return f"{p.name} {value:g} outside {p.lo:g}..{p.hi:g}"
    if p.integer and value != int(value):
        return f"{p.name} must be whole"
    if p.name in ("RR_KP", "RR_KI") and cfg.schedule is not None:
        return f"{p.name} follows the gain schedule"
    if p.name == "RR_TF" and cfg.gains.form == "thesis" and value <= 0:
        return "RR_TF must be > 0 for the thesis PID"
    return ""


class ParamServer:
    """Answers the MAVLink parameter protocol for the flight software.

    ``handle`` takes one accepted message and the loop's configuration and state, and returns
    them (changed by a PARAM_SET), the frames to send back (PARAM_VALUE for every request and
    every set, with the value actually in force; STATUSTEXT when a set is refused) and the
    ParamChange records to publish. Requests for another system or component are ignored.
    """

    def __init__(self, fin_limit_deg: float, encoder: Encoder, system_id: int = SYSTEM_ID,
                 component_id: int = COMPONENT_ID):
        self.params = table(fin_limit_deg)
        self.index = {p.name: i for i, p in enumerate(self.params)}
        self.encoder = encoder
        self.ids = (system_id, component_id)
        self.seq = 0
        self.counters = {"param_requests": 0, "param_sets": 0, "param_sets_rejected": 0,
                         "param_not_for_us": 0}

    def _value(self, i: int, cfg: LoopConfig) -> bytes:
        p = self.params[i]
        return self.encoder.param_value(p.name, p.get(cfg), len(self.params), i)

    def _for_us(self, msg) -> bool:
        ok = (msg.target_system in (0, self.ids[0])
              and msg.target_component in (0, self.ids[1]))
        if not ok:
            self.counters["param_not_for_us"] += 1
        return ok

    def listing(self, cfg: LoopConfig) -> bytes:
        return b"".join(self._value(i, cfg) for i in range(len(self.params)))

    def handle(self, msg, cfg: LoopConfig, state: LoopState, t_ns: int,
               ) -> tuple[LoopConfig, LoopState, bytes, list[c.ParamChange]]:
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return cfg, state, b"", []
        if not self._for_us(msg):
            return cfg, state, b"", []
        if kind == "PARAM_REQUEST_LIST":
            self.counters["param_requests"] += 1
            return cfg, state, self.listing(cfg), []
        name = _name(msg.param_id)
        if kind == "PARAM_REQUEST_READ":
            self.counters["param_requests"] += 1
            i = msg.param_index if msg.param_index >= 0 else self.index.get(name, -1)
            if not 0 <= i < len(self.params):
                return cfg, state, b"", []  # unknown: no answer, as the protocol has it
            return cfg, state, self._value(i, cfg), []
        self.counters["param_sets"] += 1
        source = f"mavlink {msg.get_srcSystem()}/{msg.get_srcComponent()}"
        requested = float(msg.param_value)
        i = self.index.get(name)
        if i is None:
            self.counters["param_sets_rejected"] += 1
            why = f"unknown parameter {name}"[:50]
            text = self.encoder.statustext(why, mavlink2.MAV_SEVERITY_WARNING)
            return cfg, state, text, [self._change(t_ns, state, name, math.nan, math.nan,
                                                   requested, source, why)]
        p = self.params[i]
        old = p.get(cfg)
        why = check(p, cfg, requested)
        if why:
            self.counters["param_sets_rejected"] += 1
            frames = self._value(i, cfg) + self.encoder.statustext(
                f"PARAM_SET refused: {why}"[:50], mavlink2.MAV_SEVERITY_WARNING)
            return cfg, state, frames, [self._change(t_ns, state, name, old, old, requested,
                                                     source, why)]
        cfg, state = apply(cfg, state, name, requested)
        return cfg, state, self._value(i, cfg), [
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


def replay_changes(cfg: LoopConfig, state: LoopState, changes: list[c.ParamChange],
                   ) -> tuple[LoopConfig, LoopState]:
    """Apply the accepted ones of ``changes`` (recorded at one step), in recorded order."""
    for ch in changes:
        if ch.accepted:
            cfg, state = apply(cfg, state, ch.name, ch.new)
    return cfg, state
