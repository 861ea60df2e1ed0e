"""Unit tests of the wire contract (bridge/wire/contract.py): encoding, attachments, schemas."""

from __future__ import annotations

import json
import math
import random
import struct
from typing import Any

import msgspec
import numpy as np
import pytest

from bridge.wire import contract as c
from bridge.wire.contract import ContractError, NodeReport, float32, stamp, unstamp
from bridge.wire.scenario import builtin_names, load
from flightsw.laws.roll import ControlInfo
from plant_server.vehicles.rocket import ImuSample, VehicleTruth

JSON_TOPICS = c.topics(load("vanguard")).json
# every message type of every built-in flight, whatever its vehicle and law
ALL_TYPES = sorted({cls for name in builtin_names() for cls in c.topics(load(name)).json.values()},
                   key=lambda k: (k.__module__, k.__name__))


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def assert_same_float(a: float, b: float) -> None:
    assert a == b
    assert bits(a) == bits(b)  # also tells -0.0 from 0.0


def random_finite_doubles(n: int, seed: int = 1234) -> list[float]:
    """Doubles drawn from random bit patterns: every exponent, subnormals included."""
    rng = random.Random(seed)
    out: list[float] = []
    while len(out) < n:
        x = struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0]
        if math.isfinite(x):
            out.append(x)
    return out


TRICKY = [
    0.0,
    -0.0,
    5e-324,  # smallest subnormal
    -5e-324,
    2.2250738585072014e-308,  # smallest normal
    1.7976931348623157e308,  # largest double
    -1.7976931348623157e308,
    0.1,
    0.1 + 0.2,
    1 / 3,
    math.pi,
    1e-300,
    123456789.123456789,
    2.0**53 + 2.0,
]


def imu(gyro=(0.1, -0.2, 0.3), accel=(1.0, 2.0, -9.80665), baro=12.5, seq=7, t_ns=10_000_000):
    return ImuSample(seq=seq, t_ns=t_ns, gyro=gyro, accel=accel, baro_alt_m=baro)


def truth(**overrides: Any) -> VehicleTruth:
    values: dict[str, Any] = {f: 0.5 for f in VehicleTruth.__struct_fields__}
    values.update(seq=3, t_ns=1_000_000_000)
    values.update(overrides)
    return VehicleTruth(**values)


def control_info(**overrides: Any) -> ControlInfo:
    values: dict[str, Any] = {f: -0.25 for f in ControlInfo.__struct_fields__}
    values.update(seq=1, sample_seq=2, t_ns=30_000_000, saturated=True, failsafe="")
    values.update(overrides)
    return ControlInfo(**values)


def node_report(**overrides: Any) -> NodeReport:
    values: dict[str, Any] = dict(
        node="flightsw", pid=4242, reason="apogee", sim_time_s=16.25, wall_time_s=3.5,
        steps=1625, counters={"dropped_bad_frames": 2, "cycles": 9},
        stats={"period_error_median_s": 1.5e-5},
    )
    values.update(overrides)
    return NodeReport(**values)


# --- JSON round trips --------------------------------------------------------------------------


@pytest.mark.parametrize("x", TRICKY)
def test_float_round_trips_bit_for_bit_in_every_float_slot(x):
    sample = imu(gyro=(x, x, x), accel=(x, -x, x), baro=x)
    back = ImuSample.decode(sample.encode())
    for a, b in zip(back.gyro + back.accel, sample.gyro + sample.accel,
                    strict=True):
        assert_same_float(a, b)
    assert_same_float(back.baro_alt_m, x)
    assert back == sample


def test_negative_zero_keeps_its_sign():
    back = ImuSample.decode(imu(baro=-0.0).encode())
    assert back.baro_alt_m == 0.0
    assert math.copysign(1.0, back.baro_alt_m) == -1.0


def test_random_doubles_round_trip_bit_for_bit():
    xs = random_finite_doubles(3000)
    for i in range(0, len(xs), 3):
        g = tuple(xs[i:i + 3])
        back = ImuSample.decode(imu(gyro=g, baro=g[0]).encode())
        for a, b in zip(back.gyro, g, strict=True):
            assert_same_float(a, b)
        assert_same_float(back.baro_alt_m, g[0])


def test_floats_are_written_in_shortest_form():
    raw = imu(gyro=(0.1, 0.2, 0.3), baro=0.1 + 0.2).encode()
    assert b'"gyro":[0.1,0.2,0.3]' in raw
    assert b'"baro_alt_m":0.30000000000000004' in raw


def test_large_integers_round_trip():
    sample = imu(seq=2**63 - 1, t_ns=-(2**62))
    back = ImuSample.decode(sample.encode())
    assert back.seq == 2**63 - 1
    assert back.t_ns == -(2**62)


@pytest.mark.parametrize(
    "msg",
    [
        imu(),
        truth(altitude_m=1234.5678, roll_rate_rad_s=-0.0, mass_kg=5.000000000000001),
        control_info(saturated=False, output_rad=float32(0.1)),
        node_report(),
        NodeReport(node="arc-bridge", pid=1, reason="error: x", sim_time_s=0.0,
                   wall_time_s=0.0, steps=0),
    ],
    ids=lambda m: type(m).__name__,
)
def test_every_message_type_round_trips(msg):
    back = type(msg).decode(msg.encode())
    assert back == msg
    assert type(back) is type(msg)
    assert back.to_dict() == msg.to_dict()


def test_every_float_field_of_truth_round_trips_with_its_own_value():
    xs = random_finite_doubles(len(VehicleTruth.__struct_fields__), seed=99)
    floats = [f for f in VehicleTruth.__struct_fields__ if f not in ("seq", "t_ns")]
    msg = truth(**dict(zip(floats, xs, strict=False)))
    back = VehicleTruth.decode(msg.encode())
    for f in floats:
        assert_same_float(getattr(back, f), getattr(msg, f))


def test_encoding_is_compact_utf8_json_with_field_names():
    raw = imu().encode()
    assert isinstance(raw, bytes)
    assert b" " not in raw
    obj = json.loads(raw.decode("utf-8"))
    assert list(obj) == list(ImuSample.__struct_fields__)


# --- non-finite values -------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_float_travels_as_null_and_reads_back_as_nan(bad):
    sample = imu(gyro=(bad, 1.0, 2.0), accel=(3.0, bad, 4.0), baro=bad)
    raw = sample.encode()
    obj = json.loads(raw)
    assert obj["baro_alt_m"] is None
    assert obj["gyro"] == [None, 1.0, 2.0]
    assert obj["accel"] == [3.0, None, 4.0]
    back = ImuSample.decode(raw)
    assert math.isnan(back.baro_alt_m)
    assert math.isnan(back.gyro[0])
    assert back.gyro[1:] == (1.0, 2.0)
    assert math.isnan(back.accel[1])
    assert (back.accel[0], back.accel[2]) == (3.0, 4.0)


def test_nonfinite_scalar_fields_of_truth_and_control_read_back_as_nan():
    back = VehicleTruth.decode(truth(mach=math.inf, qbar_pa=math.nan).encode())
    assert math.isnan(back.mach) and math.isnan(back.qbar_pa)
    assert back.altitude_m == 0.5
    back = ControlInfo.decode(control_info(i=-math.inf).encode())
    assert math.isnan(back.i)
    assert back.saturated is True


def test_null_in_a_float_field_reads_as_nan_but_not_in_an_int_field():
    obj = json.loads(imu().encode())
    obj["baro_alt_m"] = None
    assert math.isnan(ImuSample.decode(json.dumps(obj).encode()).baro_alt_m)
    obj["seq"] = None
    with pytest.raises(ContractError, match="seq"):
        ImuSample.decode(json.dumps(obj).encode())


def test_nonfinite_value_in_report_stats_reads_back_as_nan():
    report = node_report(stats={"apogee_m": math.nan, "period_s": 0.01})
    back = NodeReport.decode(report.encode())
    assert math.isnan(back.stats["apogee_m"])
    assert back.stats["period_s"] == 0.01


# --- validation --------------------------------------------------------------------------------


def imu_obj() -> dict[str, Any]:
    return json.loads(imu().encode())


REQUIRED = ImuSample.__struct_fields__[:len(ImuSample.__struct_fields__)
                                        - len(ImuSample.__struct_defaults__)]


@pytest.mark.parametrize("field", REQUIRED)
def test_missing_field_raises_contract_error_naming_it(field):
    obj = imu_obj()
    del obj[field]
    with pytest.raises(ContractError) as info:
        ImuSample.decode(json.dumps(obj).encode())
    assert field in str(info.value)
    assert "ImuSample" in str(info.value)


@pytest.mark.parametrize("field", ImuSample.__struct_fields__)
def test_string_in_any_field_raises_contract_error_naming_it(field):
    obj = imu_obj()
    obj[field] = "oops"
    with pytest.raises(ContractError) as info:
        ImuSample.decode(json.dumps(obj).encode())
    assert field in str(info.value)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("seq", 1.5),
        ("seq", True),
        ("t_ns", 2.0),
        ("baro_alt_m", True),
        ("baro_alt_m", [1.0]),
        ("gyro", [1.0, 2.0]),
        ("gyro", [1.0, 2.0, 3.0, 4.0]),
        ("accel", [1.0, "a", 3.0]),
        ("accel", 9.81),
    ],
)
def test_wrong_type_raises_contract_error_naming_the_field(field, value):
    obj = imu_obj()
    obj[field] = value
    with pytest.raises(ContractError) as info:
        ImuSample.decode(json.dumps(obj).encode())
    assert field in str(info.value)


def test_wrong_type_in_control_info_and_report_names_the_field():
    obj = json.loads(control_info().encode())
    obj["saturated"] = "yes"
    with pytest.raises(ContractError, match="saturated"):
        ControlInfo.decode(json.dumps(obj).encode())
    obj = json.loads(node_report().encode())
    obj["counters"] = {"dropped_x": 1.5}
    with pytest.raises(ContractError, match="counters"):
        NodeReport.decode(json.dumps(obj).encode())
    obj = json.loads(node_report().encode())
    del obj["reason"]
    with pytest.raises(ContractError, match="reason"):
        NodeReport.decode(json.dumps(obj).encode())


def test_integer_is_accepted_in_a_float_field():
    obj = imu_obj()
    obj["baro_alt_m"] = 3
    back = ImuSample.decode(json.dumps(obj).encode())
    assert back.baro_alt_m == 3.0
    assert type(back.baro_alt_m) is float


@pytest.mark.parametrize("payload", [b"", b"not json", b"[1, 2, 3]", b'{"seq": 1', b"null"])
def test_garbage_payload_raises_contract_error(payload):
    with pytest.raises(ContractError, match="ImuSample"):
        ImuSample.decode(payload)


def test_contract_error_is_a_value_error():
    assert issubclass(ContractError, ValueError)


def test_report_defaults_and_dropped_counts_only_dropped_keys():
    bare = NodeReport(node="n", pid=1, reason="apogee", sim_time_s=1.0, wall_time_s=1.0,
                      steps=1)
    assert bare.counters == {} and bare.stats == {}
    report = node_report(counters={"dropped_a": 2, "dropped_b": 3, "frames": 100})
    assert report.dropped() == 5
    assert NodeReport.decode(report.encode()).dropped() == 5


# --- attachments -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("t_ns", "seq"),
    [(0, 0), (1, 2), (16_250_000_000, 1625), (-1, 0), (2**63 - 1, 2**64 - 1), (-(2**63), 5)],
)
def test_stamp_unstamp_round_trip(t_ns, seq):
    raw = stamp(t_ns, seq)
    assert isinstance(raw, bytes)
    assert len(raw) == 16
    assert unstamp(raw) == (t_ns, seq)


def test_stamp_layout_is_little_endian_int64_then_uint64():
    assert stamp(1, 2) == b"\x01" + b"\x00" * 7 + b"\x02" + b"\x00" * 7
    assert stamp(-1, 0)[:8] == b"\xff" * 8


@pytest.mark.parametrize("raw", [None, b"", b"\x00" * 8, b"\x00" * 15, b"\x00" * 17,
                                 b"\x00" * 32])
def test_unstamp_rejects_wrong_sizes(raw):
    assert unstamp(raw) is None


@pytest.mark.parametrize(("t_ns", "seq"), [(2**63, 0), (0, -1), (0, 2**64)])
def test_stamp_rejects_out_of_range_values(t_ns, seq):
    with pytest.raises(struct.error):
        stamp(t_ns, seq)


# --- float32 -----------------------------------------------------------------------------------


def test_float32_rounds_like_numpy_float32():
    rng = np.random.default_rng(7)
    values = list(rng.normal(scale=0.2, size=2000))
    values += list(rng.uniform(-3e38, 3e38, size=500))
    values += list(10.0 ** rng.uniform(-44, 38, size=1000))
    values += TRICKY[:5] + [0.1, 1 / 3, math.pi, 1e-45, 1.4e-45, 3.4028234663852886e38,
                            1.0 + 2.0**-24, 1.0 + 3 * 2.0**-24, math.radians(10.0)]
    for x in values:
        x = float(x)
        got = float32(x)
        want = float(np.float32(x))
        assert bits(got) == bits(want), x


def test_float32_is_idempotent_and_changes_non_representable_values():
    assert float32(0.1) != 0.1
    assert float32(float32(0.1)) == float32(0.1)
    assert float32(0.5) == 0.5
    assert math.isnan(float32(math.nan))
    assert float32(math.inf) == math.inf
    assert float32(-math.inf) == -math.inf
    assert math.copysign(1.0, float32(-0.0)) == -1.0


# --- schemas -----------------------------------------------------------------------------------


def walk(node: Any):
    if isinstance(node, dict):
        yield node
        for v in node.values():
            yield from walk(v)
    elif isinstance(node, list):
        for v in node:
            yield from walk(v)


def types_of(node: dict[str, Any]) -> list[str]:
    t = node.get("type")
    if t is None:
        return []
    return [t] if isinstance(t, str) else list(t)


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda k: k.__name__)
def test_schema_properties_are_exactly_the_struct_fields(cls):
    schema = cls.json_schema()
    assert schema["type"] == "object"
    assert schema["title"] == f"arc.{cls.__name__}"
    assert list(schema["properties"]) == list(cls.__struct_fields__)
    assert set(schema["required"]) <= set(cls.__struct_fields__)
    json.dumps(schema)  # the recorder writes it as JSON


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda k: k.__name__)
def test_schema_number_types_allow_null(cls):
    schema = cls.json_schema()
    numbers = [n for n in walk(schema) if "number" in types_of(n)]
    for node in numbers:
        assert "null" in types_of(node), node
    for node in walk(schema):
        if "integer" in types_of(node) or "boolean" in types_of(node):
            assert "null" not in types_of(node), node


def test_schema_float_fields_are_the_nullable_ones():
    schema = ImuSample.json_schema()["properties"]
    assert types_of(schema["baro_alt_m"]) == ["number", "null"]
    assert types_of(schema["seq"]) == ["integer"]
    for item in schema["gyro"]["prefixItems"]:
        assert types_of(item) == ["number", "null"]
    assert schema["gyro"]["minItems"] == schema["gyro"]["maxItems"] == 3


def test_schema_does_not_alter_msgspec_schema_cache():
    first = ControlInfo.json_schema()
    first["properties"]["p"]["type"] = "mangled"
    assert ControlInfo.json_schema()["properties"]["p"]["type"] == ["number", "null"]
    assert msgspec.json.schema(ControlInfo)["$defs"]["ControlInfo"]["properties"]["p"][
        "type"] == "number"


def test_json_topics_map_keys_to_message_classes():
    assert JSON_TOPICS[c.KEY_IMU] is ImuSample
    assert JSON_TOPICS[c.KEY_TRUTH] is VehicleTruth
    assert JSON_TOPICS[c.KEY_FSW_CONTROL] is ControlInfo
    for key, cls in JSON_TOPICS.items():
        assert key.startswith(c.KEY_ROOT + "/")
        assert issubclass(cls, c.Message)
    assert c.KEY_FSW_MAVLINK not in JSON_TOPICS
    assert c.KEY_FSW_MAVLINK in c.RAW_MAVLINK_TOPICS
    assert c.alive_key(c.NODE_PLANT) == "arc/alive/plant-server"
