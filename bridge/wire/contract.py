"""The wire contract: every Zenoh key, the messages every flight has, their units, and the
encoding of all messages.

Nothing else in the project spells a key or a field by hand. A vehicle's sample and truth
record and a law's info record are the vehicle's and the law's own ``Message`` types (declared
with them, ``bridge.wire.vehicle``); ``Topics`` puts a flight's together. The recorder takes
each MCAP channel's JSON Schema from the message type, so what a viewer shows is exactly what
was on the wire.

Conventions
-----------
- Time is simulated time in integer nanoseconds (``t_ns``), owned by the plant.
- Every stream carries a ``seq`` that counts up by one per message, so a receiver can tell a
  lost, duplicated or reordered message from a good one.
- Body axes are FRD (x forward along the vehicle's axis, y right, z down; ``units``).
  Samples are in the sensors' own axes and units, as a flight computer reads them (scenario
  ``[sensors.*]``); turning them into what a law needs is the flight software's job.
- Contract messages are msgspec Structs and travel as compact UTF-8 JSON. Floats are written
  in their shortest exact form and so survive the trip bit for bit. A non-finite float travels
  as ``null`` (JSON has no NaN) and is read back as NaN: a consumer that needs finite values
  must check.
- MAVLink travels as raw MAVLink 2 frames (one or more back to back) on ``KEY_FSW_MAVLINK``
  (the flight software's, or in hardware in the loop the flight computer's as the bridge
  read them off the serial line), ``KEY_GCS_MAVLINK`` (ground-station commands the bridge
  accepted), ``KEY_BRIDGE_MAVLINK`` and ``KEY_HIL_MAVLINK`` (what the bridge itself sends).
- Every message carries a 16-byte attachment, ``stamp(t_ns, seq)`` (little-endian int64,
  uint64), so the recorder can time-stamp and sequence-check a message without decoding it.
"""

from __future__ import annotations

import math
import struct
from typing import Annotated, Any, get_args, get_origin

import msgspec

# --- Keys ------------------------------------------------------------------------------------

KEY_ROOT = "arc"
KEY_ALL = "arc/**"
KEY_SENSORS = "arc/plant/sensors/*"  # what the flight software subscribes to
KEY_SENSOR_PREFIX = "arc/plant/sensors"  # + /<the vehicle's sample_name>: its samples
KEY_IMU = "arc/plant/sensors/imu"  # the rocket's ImuSample, plant -> flight software
KEY_TICK = "arc/plant/sensors/tick"  # ClockTick, lockstep, in place of a lost sample
KEY_TRUTH = "arc/plant/truth"  # the vehicle's truth record, plant -> recorder (never read by
#                                the flight software)
KEY_PLANT_EVENT = "arc/plant/event"  # PlantEvent: staging, burnout, ... as the vehicle has them
KEY_FAULT = "arc/plant/fault"  # FaultEvent, when an injected fault starts or ends
KEY_PLANT_REPORT = "arc/plant/report"  # NodeReport, sent once when the plant ends the flight
KEY_FSW_MAVLINK = "arc/fsw/mavlink"  # raw MAVLink 2 frames, flight software -> plant, bridge
KEY_FSW_CONTROL = "arc/fsw/control"  # the law's info record: what it computed each step
KEY_FSW_REPORT = "arc/fsw/report"  # NodeReport, sent once when the flight software stops
KEY_BRIDGE_REPORT = "arc/bridge/report"  # NodeReport of the recorder, written to the log only
KEY_GCS_MAVLINK = "arc/gcs/mavlink"  # raw MAVLink 2: accepted ground-station commands -> flightsw
KEY_FSW_PARAM = "arc/fsw/param"  # ParamChange, every parameter set the flight software handled
KEY_BRIDGE_MAVLINK = "arc/bridge/mavlink"  # raw MAVLink 2 the bridge itself sends a ground
#                                            station: SYS_STATUS, its HEARTBEAT, link STATUSTEXT
KEY_HIL_MAVLINK = "arc/hil/mavlink"  # raw MAVLink 2 the bridge writes to the HIL serial line
KEY_LINK_EVENT = "arc/bridge/event"  # LinkEvent: a MAVLink peer's heartbeat lost or back
KEY_ALIVE_PREFIX = "arc/alive"  # liveliness tokens: arc/alive/<node name>

NODE_PLANT = "plant-server"
NODE_FSW = "flightsw"
NODE_BRIDGE = "arc-bridge"


def alive_key(node: str) -> str:
    return f"{KEY_ALIVE_PREFIX}/{node}"


# --- Encoding helpers ------------------------------------------------------------------------

_STAMP = struct.Struct("<qQ")


def stamp(t_ns: int, seq: int) -> bytes:
    """The attachment of every message: simulated time [ns] and stream sequence number."""
    return _STAMP.pack(t_ns, seq)


def unstamp(raw: bytes | None) -> tuple[int, int] | None:
    if raw is None or len(raw) != _STAMP.size:
        return None
    return _STAMP.unpack(raw)


_F32 = struct.Struct("<f")


def float32(x: float) -> float:
    """Round to the float32 that a MAVLink float field carries (the fin command's wire type)."""
    return _F32.unpack(_F32.pack(x))[0]


class ContractError(ValueError):
    """A message that does not match the contract (wrong fields, wrong types, not JSON)."""


_ENCODER = msgspec.json.Encoder()  # NaN and infinities are written as null


def doc(text: str) -> Any:
    return msgspec.Meta(description=text)


Vec3 = tuple[float, float, float]


class Message(msgspec.Struct, frozen=True):
    """Base of every JSON message: encode, decode, and the JSON Schema of its MCAP channel."""

    def encode(self) -> bytes:
        return _ENCODER.encode(self)

    @classmethod
    def decode(cls, payload: bytes):
        """Decode and validate. null (a non-finite value on the wire) reads back as NaN."""
        try:
            obj = _wire_decoder(cls).decode(payload)
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            raise ContractError(f"{cls.__name__}: {exc}") from None
        return _from_wire(cls, obj)

    def to_dict(self) -> dict[str, Any]:
        return msgspec.structs.asdict(self)

    @classmethod
    def json_schema(cls) -> dict[str, Any]:
        schema = msgspec.json.schema(cls)
        root = dict(schema["$defs"][cls.__name__])
        root["title"] = f"arc.{cls.__name__}"
        return _nullable_numbers(root)


def _nullable_numbers(node: Any) -> Any:
    """In the schema, every number may also be null (a non-finite value)."""
    if isinstance(node, dict):
        out = {k: _nullable_numbers(v) for k, v in node.items()}
        if out.get("type") == "number":
            out["type"] = ["number", "null"]
        return out
    if isinstance(node, list):
        return [_nullable_numbers(v) for v in node]
    return node


_WIRE: dict[type, msgspec.json.Decoder] = {}


def _nullable(typ: Any) -> Any:
    """The wire form of a field type: every float in it may also be null."""
    if get_origin(typ) is Annotated:
        typ = get_args(typ)[0]
    if typ is float:
        return float | None
    origin, args = get_origin(typ), get_args(typ)
    if origin is tuple:
        return tuple[tuple(_nullable(a) for a in args)]
    if origin is dict:
        return dict[args[0], _nullable(args[1])]
    return typ


def _wire_decoder(cls: type) -> msgspec.json.Decoder:
    """A decoder for cls's wire form, where every float may be null."""
    dec = _WIRE.get(cls)
    if dec is None:
        wire_fields = []
        for f in msgspec.structs.fields(cls):
            entry = (f.name, _nullable(f.type))
            if f.default is not msgspec.NODEFAULT:
                entry += (f.default,)
            elif f.default_factory is not msgspec.NODEFAULT:
                entry += (msgspec.field(default_factory=f.default_factory),)
            wire_fields.append(entry)
        dec = _WIRE[cls] = msgspec.json.Decoder(
            msgspec.defstruct(f"{cls.__name__}Wire", wire_fields, frozen=True))
    return dec


def _has_null(v: Any) -> bool:
    if v is None:
        return True
    if type(v) is tuple:
        return None in v
    if type(v) is dict:
        return None in v.values()
    return False


def _nan_for_null(v: Any) -> Any:
    if v is None:
        return math.nan
    if type(v) is tuple:
        return tuple(math.nan if x is None else x for x in v)
    if type(v) is dict:
        return {k: math.nan if x is None else x for k, x in v.items()}
    return v


def _from_wire(cls: type, obj: Any):
    values = msgspec.structs.astuple(obj)
    for v in values:
        if _has_null(v):
            values = tuple(_nan_for_null(x) for x in values)
            break
    return cls(*values)


class ClockTick(Message, frozen=True):
    """Lockstep time for the flight software when a control-period IMU sample was lost (an
    imu:drop fault): the flight computer's timer still fires although no data came, so its
    failsafe can act. Sent in place of the lost sample, answered like one."""

    seq: Annotated[int, doc("seq the lost sample had")]
    t_ns: Annotated[int, doc("simulated time of the control period [ns]")]


class FaultEvent(Message, frozen=True):
    """An injected fault starting or ending (plant fault injection)."""

    seq: int
    t_ns: Annotated[int, doc("simulated time the fault took effect [ns]")]
    target: Annotated[str, doc("gyro, imu or servo")]
    kind: Annotated[str, doc("off, stuck, noise, nan, delay, drop, jam, slow")]
    phase: Annotated[str, doc("start or end")]
    start_s: float
    duration_s: Annotated[float, doc("0: to the end of the flight")]
    value: float


class NodeReport(Message, frozen=True):
    """A process's own account of its run, sent once at the end."""

    node: str
    pid: int
    reason: Annotated[str, doc("why the node stopped: apogee, landing, max_time, "
                                "plant_report, reports_complete, error: ...")]
    sim_time_s: float
    wall_time_s: Annotated[float, doc("wall-clock time of the flight loop, startup "
                                       "excluded [s]")]
    steps: int
    counters: Annotated[dict[str, int], doc("event counts; keys starting with 'dropped_' "
                                             "count lost or bad messages")] = {}
    stats: Annotated[dict[str, float], doc("measured figures, e.g. loop period error "
                                            "[s]")] = {}

    def dropped(self) -> int:
        return sum(v for k, v in self.counters.items() if k.startswith("dropped_"))


class ParamChange(Message, frozen=True):
    """A parameter set (MAVLink PARAM_SET) the flight software handled, applied or not.

    A change takes effect at a control-step boundary: ``step`` is the number of control steps
    run before it, so the step with ``ControlInfo.seq == step`` is the first with the new value,
    and ``t_ns`` is the time of the step before that one.
    Replay applies the accepted changes at exactly those steps."""

    seq: Annotated[int, doc("change counter, +1 per PARAM_SET handled")]
    t_ns: Annotated[int, doc("simulated time of the last control step before the change "
                              "[ns]")]
    step: Annotated[int, doc("control steps run before the change took effect")]
    name: Annotated[str, doc("MAVLink parameter name, e.g. RR_KP")]
    old: Annotated[float, doc("value in force before")]
    new: Annotated[float, doc("value in force after, as applied (the old one when "
                               "rejected)")]
    requested: Annotated[float, doc("value the PARAM_SET asked for")]
    accepted: bool
    source: Annotated[str, doc("who asked: 'mavlink SYSID/COMPID'")]
    reason: Annotated[str, doc("why it was rejected; empty when accepted")] = ""


class LinkEvent(Message, frozen=True):
    """A MAVLink peer link changing state, e.g. the HIL flight computer's heartbeat lost (fins
    held neutral) or back."""

    seq: int
    t_ns: Annotated[int, doc("simulated time when the bridge noticed [ns]")]
    link: Annotated[str, doc("hil or gcs")]
    kind: Annotated[str, doc("heartbeat_lost or heartbeat_back")]
    detail: str = ""


class PlantEvent(Message, frozen=True):
    """Something the vehicle itself did, at its simulated time: a stage separating, an engine
    lighting, burnout. Logged on its own channel and marked in ``flight.png``."""

    seq: int
    t_ns: Annotated[int, doc("simulated time of the event [ns]")]
    kind: Annotated[str, doc("e.g. staging, ignition, burnout")]
    detail: str = ""


# The JSON keys every flight has, whatever flies; a flight's own (sample, truth, control info)
# come from its vehicle and law: ``topics(vehicle, law)``.
COMMON_TOPICS: dict[str, type[Message]] = {
    KEY_TICK: ClockTick,
    KEY_FAULT: FaultEvent,
    KEY_PLANT_EVENT: PlantEvent,
    KEY_PLANT_REPORT: NodeReport,
    KEY_FSW_REPORT: NodeReport,
    KEY_BRIDGE_REPORT: NodeReport,
    KEY_FSW_PARAM: ParamChange,
    KEY_LINK_EVENT: LinkEvent,
}
RAW_MAVLINK_TOPICS = (KEY_FSW_MAVLINK, KEY_GCS_MAVLINK, KEY_BRIDGE_MAVLINK, KEY_HIL_MAVLINK)
MAVLINK_DECODED_PREFIX = "mavlink"  # decoded frames are logged on mavlink/<MESSAGE_NAME>


class Topics:
    """The keys and message types of one flight: the common ones and its vehicle's sample and
    truth and its law's info record (``vehicle``, ``law``: their declarations)."""

    def __init__(self, vehicle, law):
        self.vehicle, self.law = vehicle, law
        self.sample_key = f"{KEY_SENSOR_PREFIX}/{vehicle.sample_name}"
        self.sample = vehicle.sample
        self.truth = vehicle.truth
        self.info = law.info_type
        self.json: dict[str, type[Message]] = {self.sample_key: vehicle.sample,
                                               KEY_TRUTH: vehicle.truth,
                                               KEY_FSW_CONTROL: law.info_type, **COMMON_TOPICS}


def topics(sc, controller: str | None = None) -> Topics:
    """The topics of a scenario's flight with ``controller`` (``Scenario.law_for``)."""
    return Topics(sc.vehicle_spec, sc.law_for(controller))
