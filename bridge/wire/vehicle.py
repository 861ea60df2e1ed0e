"""What the shared layers know of a vehicle and of a control law: their declarations.

A vehicle module (``plant_server/vehicles/<kind>.py``) defines ``VEHICLE``, an instance of a
``VehicleSpec`` subclass; a control law (``flightsw/laws/<name>.py``) defines ``LAW``, a
``LawSpec``. The transport, MAVLink, the recorder, replay, the ground-station link, HIL and the
tools work from these and never branch on which vehicle flies (ArduPilot's SITL ``Aircraft``
and python-control's ``NonlinearIOSystem`` in spirit: named signals with units, pure
functions behind them).

A declaration costs nothing to import: a vehicle's simulation is built by ``plant(sc)`` and a
law's design by ``configure(sc)``, which import what they need when called.

Samples and truth records are the vehicle's own contract messages (units in their schemas), so
Foxglove plots them as they are. On a MAVLink link (hardware in the loop) a sample travels as
the vehicle chooses (``hil_encode``/``hil_decode``); by default as ``DEBUG_FLOAT_ARRAY``, the
sample's numbers in the order of its fields (``sample_vector``), its ``time_usec`` the sample's
time, which any vehicle can use unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgspec

from bridge.wire.contract import Message
from bridge.wire.mavlink import mavlink2

HIL_ARRAY_NAME = "sample"  # DEBUG_FLOAT_ARRAY.name of a sample on the HIL line
HIL_ARRAY_LEN = 58  # DEBUG_FLOAT_ARRAY.data


@dataclass(frozen=True)
class Actuator:
    """One command channel of a vehicle (ACTUATOR_OUTPUT_STATUS.actuator[i])."""

    name: str  # e.g. "fin1", "torque"
    unit: str  # the command's unit, e.g. "rad", "N m", "N"
    limit: float  # |command| the actuator reaches; SERVO_OUTPUT_RAW's full scale


@dataclass(frozen=True)
class Panel:
    """One panel of ``flight.png``: series by (channel, field), each ``scale`` times the value,
    ``kind`` "line" or "step"; ``limits`` draws +-limit lines."""

    ylabel: str
    series: tuple[tuple[str, str, str, float, str], ...]  # (label, channel, field, scale, kind)
    limits: float | None = None


class VehicleSpec:
    """A vehicle's declarations. Subclasses set the attributes and override what they need."""

    kind: str = ""
    description: str = ""
    scenario: type = None  # a bridge.wire.scenario.Scenario subclass: the vehicle's sections
    sample_name: str = "sample"  # samples go out on arc/plant/sensors/<sample_name>
    sample: type[Message] = None  # the sample message type
    truth: type[Message] = None  # the truth record type
    mav_type: int = mavlink2.MAV_TYPE_GENERIC  # HEARTBEAT.type of the flight software
    default_law: str = ""
    until: tuple[str, ...] = ("max_time",)  # end conditions; the first is the default
    fault_targets: dict[str, tuple[str, ...]] = {}  # target -> fault kinds it takes
    states: tuple[str, ...] = ()  # truth fields that are the model's states, in order

    def validate(self, sc) -> None:
        """Raise ``ScenarioError`` (``scenario.check``) for a section that cannot be flown."""

    def actuators(self, sc) -> tuple[Actuator, ...]:
        raise NotImplementedError

    def plant(self, sc):
        """The simulation of ``sc`` (a ``plant_server.plant.Plant``)."""
        raise NotImplementedError

    def summary(self, sc, truth: list, control: list) -> dict[str, Any]:
        """The vehicle's own figures for ``summary.json``; by default, for each model state
        its min, max and final value, and when the scenario gives tolerances
        (``sc.settle``), the settling time."""
        return state_figures(self, sc, truth)

    def study_metrics(self, sc, truth: list, control: list, law) -> tuple[dict, dict]:
        """The figures of one flight of a controller study (``arc-sitl compare``), and the
        series to plot (label -> (t, values)); by default ``state_study_metrics``."""
        return state_study_metrics(self, sc, truth, control, law)

    def panels(self, sc) -> tuple[Panel, ...]:
        """The panels of ``flight.png``: by default the commands, then each model state."""
        acts = self.actuators(sc)
        commands = Panel("commands", tuple((f"{a.name} [{a.unit}]", "commands", str(i), 1.0,
                                            "step") for i, a in enumerate(acts)))
        return (commands, *(Panel(name, ((name, "truth", name, 1.0, "line"),))
                            for name in self.states))

    def model(self, sc):
        """The vehicle's equations for design: a ``bridge.wire.vehicle.Model``, or None."""
        return None

    # --- hardware in the loop ---------------------------------------------------------------

    hil_types: frozenset[str] = frozenset({"DEBUG_FLOAT_ARRAY"})  # what carries a sample

    def hil_encode(self, sample, sc, encoder) -> bytes:
        """The frame(s) that carry ``sample`` down a HIL line."""
        data = sample_vector(sample)
        if len(data) > HIL_ARRAY_LEN:
            raise ValueError(f"{self.kind}: a sample of {len(data)} numbers does not fit "
                             f"DEBUG_FLOAT_ARRAY's {HIL_ARRAY_LEN}")
        return encoder.debug_float_array(sample.t_ns // 1000, HIL_ARRAY_NAME, data)

    def hil_decode(self, msg, sc, seq: int, t_ns: int):
        """The sample a HIL frame carries, None for a frame that carries none."""
        if msg.get_type() != "DEBUG_FLOAT_ARRAY":
            return None
        return vector_sample(self.sample, seq, t_ns, list(msg.data))


@dataclass(frozen=True)
class Model:
    """A vehicle's equations as python-control takes them: ``f(t, x, u, params) -> dx/dt``
    with named states and inputs, an operating point, and the measured outputs' rows of the
    state (``outputs``: state index per measurement). Used for linearisation and design."""

    f: Any
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    params: dict[str, float]
    x0: tuple[float, ...]  # operating point
    u0: tuple[float, ...]


class LawSpec:
    """A control law's declarations; subclasses add the runtime (``flightsw.core`` calls it)."""

    name: str = ""
    description: str = ""
    controller: type = None  # the [controller] dataclass; its first field is ``law: str``
    info_type: type[Message] = None  # what one step computed, on arc/fsw/control
    vehicles: tuple[str, ...] = ()  # the vehicles it can fly; empty: any

    def validate(self, sc, section, where: str) -> None:
        """Raise ``ScenarioError`` for a controller section (``where``: "[controller]" or
        "[controllers.NAME]") that cannot fly ``sc``."""


# --- samples as plain vectors (HIL, export) ----------------------------------------------------

def _number_fields(cls) -> list[tuple[str, int]]:
    """(field, length) of a sample type's numeric fields after seq and t_ns; length 0 for a
    scalar."""
    out = []
    for f in msgspec.structs.fields(cls):
        if f.name in ("seq", "t_ns"):
            continue
        typ = f.type
        args = getattr(typ, "__args__", None)
        if getattr(typ, "__metadata__", None):  # Annotated
            typ = typ.__origin__
            args = getattr(typ, "__args__", None)
        if typ is float:
            out.append((f.name, 0))
        elif args and all(a is float for a in args):
            out.append((f.name, len(args)))
    return out


def sample_vector(sample) -> list[float]:
    """The numbers of a sample in field order, vectors flattened (seq and t_ns left out)."""
    out: list[float] = []
    for name, n in _number_fields(type(sample)):
        v = getattr(sample, name)
        out += list(v) if n else [v]
    return out


def vector_sample(cls, seq: int, t_ns: int, data: list[float]):
    """The inverse of ``sample_vector``: a ``cls`` from its numbers."""
    values: dict[str, Any] = {}
    i = 0
    for name, n in _number_fields(cls):
        if n:
            values[name] = tuple(float(x) for x in data[i:i + n])
            i += n
        else:
            values[name] = float(data[i])
            i += 1
    return cls(seq=seq, t_ns=t_ns, **values)


def state_figures(spec: VehicleSpec, sc, truth: list) -> dict[str, Any]:
    """min, max, final of each model state over the truth records, and ``settling_time_s``:
    the last time any state with a tolerance in ``[settle]`` was outside it (0.0 if never)."""
    if not spec.states or not truth:
        return {}
    states = {}
    for name in spec.states:
        xs = [getattr(r, name) for r in truth]
        finite = [x for x in xs if math.isfinite(x)] or [math.nan]
        states[name] = {"min": min(finite), "max": max(finite), "final": xs[-1]}
    out: dict[str, Any] = {"states": states}
    settle = getattr(sc, "settle", None)
    if settle is not None:
        tol = {f: getattr(settle, f) for f in spec.states if getattr(settle, f, None)}
        target = getattr(sc, "reference", None)
        last = 0.0
        for r in truth:
            for name, band in tol.items():
                want = getattr(target, name, 0.0) if target is not None else 0.0
                x = getattr(r, name)
                if not (abs(x - want) <= band):
                    last = r.t_ns * 1e-9
                    break
        out["settling_time_s"] = last
        out["settle_tolerances"] = tol
    return out


def state_study_metrics(spec: VehicleSpec, sc, truth: list, control: list, law):
    """A state-space vehicle's study figures: for each state its min, max, final value and
    final error from the reference, its peak |error| and its ``reverse_overshoot_pct`` (the
    largest error of the opposite sign to the largest one, in percent of it: how far past
    the reference it swings back); the settling time (``[settle]``); of the commands, the
    peak and rms of each and the saturated fraction."""
    ref = getattr(sc, "reference", None)
    out: dict[str, float] = {}
    series: dict = {}
    times = [r.t_ns * 1e-9 for r in truth]
    for name in spec.states:
        want = getattr(ref, name, 0.0) if ref is not None else 0.0
        xs = [getattr(r, name) for r in truth]
        err = [x - want for x in xs]
        peak = max(err, key=abs)
        back = max((-e * math.copysign(1.0, peak) for e in err), default=0.0)
        out.update({f"{name}_min": min(xs), f"{name}_max": max(xs), f"{name}_final": xs[-1],
                    f"{name}_final_error": err[-1], f"{name}_peak_abs_error": abs(peak),
                    f"{name}_reverse_overshoot_pct":
                        100.0 * max(back, 0.0) / abs(peak) if peak else 0.0})
        series[name] = (times, xs)
    figs = state_figures(spec, sc, truth)
    if "settling_time_s" in figs:
        out["settling_time_s"] = figs["settling_time_s"]
    tc = [r.t_ns * 1e-9 for r in control]
    commands = [law.commands_of(r) for r in control]
    for i, act in enumerate(spec.actuators(sc)):
        u = [cmd[i] for cmd in commands]
        out[f"peak_abs_{act.name}"] = max(abs(v) for v in u)
        out[f"rms_{act.name}"] = math.sqrt(sum(v * v for v in u) / len(u))
        series[f"{act.name} [{act.unit}]"] = (tc, u)
    out["saturated_fraction"] = sum(r.saturated for r in control) / len(control)
    return out, series


def reference_at(points: tuple, value: float) -> tuple[float, ...]:
    """A reference programme's state at ``value`` (a mission clock, say): ``points`` are
    ``(value, state)`` in increasing order, each state component linear between two points;
    before the first and after the last, the end's. Two points at the same value make a step
    there (a rate that changes at a knot): from that value on, the second holds."""
    if value < points[0][0]:
        return points[0][1]
    i = 0
    while i + 1 < len(points) and points[i + 1][0] <= value:
        i += 1
    if i + 1 == len(points):
        return points[i][1]
    (v0, x0), (v1, x1) = points[i], points[i + 1]
    f = (value - v0) / (v1 - v0)
    return tuple(a + f * (b - a) for a, b in zip(x0, x1, strict=True))
