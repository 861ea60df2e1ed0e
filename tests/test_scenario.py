"""Unit tests of scenario loading and validation (bridge/wire/scenario.py)."""

from __future__ import annotations

import dataclasses
import re
import shutil
import tomllib
import typing
from pathlib import Path

import pytest

from bridge.wire import scenario as scn
from bridge.wire.scenario import ScenarioError

VANGUARD = scn.BUILTIN_DIR / "vanguard.toml"
DATA_FILES = ("kerberos.eng", "vanguard_cd.csv")
NAME = "broken.toml"


def vanguard_text() -> str:
    return VANGUARD.read_text()


def write_copy(tmp_path: Path, text: str, name: str = NAME, data: bool = True) -> Path:
    """Write a scenario beside copies of the built-in data files it names."""
    if data:
        for f in DATA_FILES:
            shutil.copy(scn.BUILTIN_DIR / f, tmp_path / f)
    path = tmp_path / name
    path.write_text(text)
    return path


def replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, f"{old!r} is not in the scenario exactly once"
    return text.replace(old, new)


def set_line(text: str, key: str, value: str, section: str | None = None) -> str:
    """Replace the value of the one line ``key = ...`` (within ``[section]`` if given)."""
    lines = text.splitlines()
    current = None
    hits = []
    for i, line in enumerate(lines):
        if line.startswith("["):
            current = line.strip()[1:-1]
        elif line.split("=")[0].strip() == key and section in (None, current):
            hits.append(i)
    assert len(hits) == 1, f"{key} is not in the scenario exactly once"
    lines[hits[0]] = f"{key} = {value}"
    return "\n".join(lines) + "\n"


def drop_line(text: str, key: str) -> str:
    lines = text.splitlines()
    kept = [line for line in lines if line.split("=")[0].strip() != key]
    assert len(kept) == len(lines) - 1, f"{key} is not in the scenario exactly once"
    return "\n".join(kept) + "\n"


def load_error(tmp_path: Path, text: str, **kw) -> str:
    path = write_copy(tmp_path, text, **kw)
    with pytest.raises(ScenarioError) as info:
        scn.load(str(path))
    return str(info.value)


# --- the built-in scenario ---------------------------------------------------------------------


def test_builtin_vanguard_loads():
    sc = scn.load("vanguard")
    assert sc.name == "vanguard"
    assert sc.source == VANGUARD
    assert sc.timing.physics_rate_hz == 1000
    assert sc.timing.imu_rate_hz == 100
    assert sc.timing.control_rate_hz == 100
    assert sc.timing.until == "apogee"
    assert sc.vehicle.dry_mass_kg == 5.0
    assert sc.vehicle.wet_mass_kg == 6.04
    assert sc.motor.burn_time_s == 3.39
    assert sc.motor.thrust_curve == (scn.BUILTIN_DIR / "kerberos.eng").resolve()
    assert sc.aero.drag_table == (scn.BUILTIN_DIR / "vanguard_cd.csv").resolve()
    assert sc.roll.fin_moment_sign == -1
    assert sc.fins.count == 2
    assert sc.controller.preset == "pi-vanguard-scheduled"
    assert sc.controller.sign == -1


def test_builtin_loads_by_path_too():
    assert scn.load(str(VANGUARD)) == scn.load("vanguard")


def test_field_types_are_converted():
    sc = scn.load("vanguard")
    assert type(sc.timing.physics_rate_hz) is int
    assert type(sc.fins.count) is int
    assert type(sc.vehicle.heading_deg) is float  # written as 0.0
    assert type(sc.roll.initial_roll_rate_rad_s) is float
    assert type(sc.controller.reference_rad_s) is float
    assert isinstance(sc.motor.thrust_curve, Path)


def test_integer_written_for_a_float_field_becomes_float(tmp_path):
    text = set_line(vanguard_text(), "launch_rail_m", "5")
    sc = scn.load(str(write_copy(tmp_path, text)))
    assert sc.vehicle.launch_rail_m == 5.0
    assert type(sc.vehicle.launch_rail_m) is float


def test_timing_periods_in_ns():
    t = scn.load("vanguard").timing
    assert t.physics_step_ns == 1_000_000
    assert t.imu_period_ns == 10_000_000
    assert t.control_period_ns == 10_000_000


def test_max_deflection_in_radians():
    fins = scn.load("vanguard").fins
    assert fins.max_deflection_rad == pytest.approx(0.17453292519943295, rel=1e-15)


def test_builtin_names_include_vanguard():
    assert "vanguard" in scn.builtin_names()


def test_unmodified_copy_loads(tmp_path):
    sc = scn.load(str(write_copy(tmp_path, vanguard_text())))
    assert sc.source.name == NAME
    assert sc.motor.thrust_curve == (tmp_path / "kerberos.eng").resolve()
    assert dataclasses.replace(sc, source=VANGUARD, motor=scn.load("vanguard").motor,
                               aero=scn.load("vanguard").aero) == scn.load("vanguard")


def test_data_files_may_be_absolute_paths(tmp_path):
    text = vanguard_text()
    for f in DATA_FILES:
        text = replace_once(text, f'"{f}"', f'"{(scn.BUILTIN_DIR / f).resolve().as_posix()}"')
    sc = scn.load(str(write_copy(tmp_path, text, data=False)))
    assert sc.aero.drag_table == (scn.BUILTIN_DIR / "vanguard_cd.csv").resolve()


# --- malformed files ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "section"),
    [
        ("imu_rate_hz", "timing"),
        ("wet_mass_kg", "vehicle"),
        ("thrust_curve", "motor"),
        ("drag_table", "aero"),
        ("fin_area_m2", "roll"),
        ("count", "fins"),
        ("sign", "controller"),
    ],
)
def test_missing_field_names_file_section_and_field(tmp_path, key, section):
    msg = load_error(tmp_path, drop_line(vanguard_text(), key))
    assert NAME in msg
    assert f"[{section}]" in msg
    assert f"missing field '{key}'" in msg


@pytest.mark.parametrize(
    ("key", "section", "value", "expect"),
    [
        ("fin_area_m2", "roll", '"big"', "expected a number, got 'big'"),
        ("reference_rad_s", "controller", "true", "expected a number, got True"),
        ("max_time_s", "timing", "false", "expected a number"),
        ("wet_mass_kg", "vehicle", "[6.04]", "expected a number"),
        ("physics_rate_hz", "timing", "1000.0", "expected a whole number, got 1000.0"),
        ("count", "fins", "2.5", "expected a whole number"),
        ("sign", "controller", "true", "expected a whole number, got True"),
        ("imu_rate_hz", "timing", '"100"', "expected a whole number"),
        ("until", "timing", "1", "expected a string, got 1"),
        ("preset", "controller", "false", "expected a string"),
        ("thrust_curve", "motor", "42", "expected a file name"),
        ("misalignment", "roll", "nan", "must be finite"),
        ("burn_time_s", "motor", "inf", "must be finite"),
    ],
)
def test_wrong_type_names_file_section_and_field(tmp_path, key, section, value, expect):
    msg = load_error(tmp_path, set_line(vanguard_text(), key, value))
    assert msg.startswith(f"{NAME}: [{section}] {key}: ")
    assert expect in msg


def test_unknown_field_is_rejected(tmp_path):
    text = replace_once(vanguard_text(), "[fins]\n", "[fins]\ncolour = 'red'\n")
    msg = load_error(tmp_path, text)
    assert NAME in msg
    assert "[fins]" in msg
    assert "unknown field 'colour'" in msg


def test_unknown_top_level_field_is_rejected(tmp_path):
    text = replace_once(vanguard_text(), 'name = "vanguard"\n', 'name = "vanguard"\nauthor = "x"\n')
    msg = load_error(tmp_path, text)
    assert NAME in msg
    assert "unknown top-level field 'author'" in msg


def test_unknown_section_is_rejected(tmp_path):
    msg = load_error(tmp_path, vanguard_text() + "\n[wind]\nspeed_m_s = 3.0\n")
    assert NAME in msg
    assert "'wind'" in msg


@pytest.mark.parametrize("key", ["name", "description"])
def test_missing_top_level_string_is_rejected(tmp_path, key):
    msg = load_error(tmp_path, drop_line(vanguard_text(), key))
    assert NAME in msg
    assert f"'{key}'" in msg


def test_top_level_name_must_be_a_string(tmp_path):
    msg = load_error(tmp_path, set_line(vanguard_text(), "name", "3"))
    assert NAME in msg and "'name' must be a string" in msg


def remove_section(text: str, section: str) -> str:
    out, skipping = [], False
    for line in text.splitlines():
        if line.startswith("["):
            skipping = line.strip() == f"[{section}]"
        if not skipping:
            out.append(line)
    assert len(out) < len(text.splitlines())
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("section", ["timing", "vehicle", "motor", "aero", "fins",
                                     "controller"])
def test_missing_section_names_file_and_section(tmp_path, section):
    msg = load_error(tmp_path, remove_section(vanguard_text(), section))
    assert NAME in msg
    assert f"missing section [{section}]" in msg


def test_a_roll_model_is_required(tmp_path):
    msg = load_error(tmp_path, remove_section(vanguard_text(), "roll"))
    assert NAME in msg and "[roll] / [roll_tf]" in msg and "exactly one" in msg


def test_physics_and_transfer_function_roll_models_exclude_each_other(tmp_path):
    text = vanguard_text() + "\n[roll_tf]\nnum = [-2.4]\nden = [0.9, 2.65, 1.0]\n" \
        "input_unit_deg = 10.0\n"
    msg = load_error(tmp_path, text)
    assert "exactly one" in msg


def test_section_that_is_not_a_table_is_rejected(tmp_path):
    text = remove_section(vanguard_text(), "aero")
    text = replace_once(text, 'description = ', 'aero = "vanguard_cd.csv"\ndescription = ')
    msg = load_error(tmp_path, text)
    assert NAME in msg and "[aero] must be a table" in msg


@pytest.mark.parametrize(
    "mutate",
    [
        lambda t: t + "\nthis is not toml\n",
        lambda t: t.replace("[timing]", "[timing", 1),
        lambda t: t.replace("physics_rate_hz = 1000", "physics_rate_hz = ", 1),
        lambda t: t + "\n[fins]\ncount = 3\n",  # a table defined twice
    ],
    ids=["garbage line", "unclosed header", "no value", "duplicate table"],
)
def test_invalid_toml_names_the_file(tmp_path, mutate):
    msg = load_error(tmp_path, mutate(vanguard_text()))
    assert msg.startswith(f"{NAME}: not valid TOML")


@pytest.mark.parametrize(("key", "section"), [("thrust_curve", "motor"),
                                              ("drag_table", "aero")])
def test_missing_data_file_names_file_field_and_data_file(tmp_path, key, section):
    msg = load_error(tmp_path, set_line(vanguard_text(), key, '"nosuch.dat"'))
    assert msg.startswith(f"{NAME}: [{section}] {key}: ")
    assert "file not found: nosuch.dat" in msg


def test_data_files_are_relative_to_the_scenario_folder(tmp_path):
    msg = load_error(tmp_path, vanguard_text(), data=False)
    assert NAME in msg
    assert "[motor] thrust_curve" in msg
    assert "kerberos.eng" in msg


def test_data_file_that_is_a_folder_is_rejected(tmp_path):
    (tmp_path / "adir").mkdir()
    msg = load_error(tmp_path, set_line(vanguard_text(), "drag_table", '"adir"'))
    assert "[aero] drag_table" in msg and "file not found" in msg


@pytest.mark.parametrize(
    ("changes", "field", "why"),
    [
        ({"imu_rate_hz": "300"}, "[timing] imu_rate_hz", "must divide 1e9 ns evenly, got 300"),
        ({"imu_rate_hz": "400"}, "[timing] imu_rate_hz", "must divide physics_rate_hz"),
        ({"physics_rate_hz": "0"}, "[timing] physics_rate_hz", "must divide 1e9"),
        ({"physics_rate_hz": "-1000"}, "[timing] physics_rate_hz", "must divide 1e9"),
        ({"physics_rate_hz": "3000"}, "[timing] physics_rate_hz", "must divide 1e9"),
        ({"control_rate_hz": "40"}, "[timing] control_rate_hz", "must divide imu_rate_hz"),
        ({"physics_rate_hz": "2000", "imu_rate_hz": "2000", "control_rate_hz": "100"},
         "[timing] imu_rate_hz", "at most 1000 Hz"),
        ({"until": '"orbit"'}, "[timing] until", "must be 'apogee' or 'landing', got 'orbit'"),
        ({"max_time_s": "0.0"}, "[timing] max_time_s", "must be positive"),
        ({"answer_timeout_s": "-1.0"}, "[timing] answer_timeout_s", "must be positive"),
        ({"dry_mass_kg": "7.0"}, "[vehicle] dry_mass_kg", "not above wet_mass_kg"),
        ({"dry_mass_kg": "0.0"}, "[vehicle] dry_mass_kg", "must be positive"),
        ({"outer_diameter_m": "0.0"}, "[vehicle] outer_diameter_m", "must be positive"),
        ({"reference_area_m2": "-1e-3"}, "[vehicle] reference_area_m2", "must be positive"),
        ({"launch_angle_deg": "91.0"}, "[vehicle] launch_angle_deg", "(0, 90]"),
        ({"launch_angle_deg": "0.0"}, "[vehicle] launch_angle_deg", "(0, 90]"),
        ({"burn_time_s": "0.0"}, "[motor] burn_time_s", "must be positive"),
        ({"fin_moment_sign": "0"}, "[roll] fin_moment_sign", "must be +1 or -1"),
        ({"sign": "2"}, "[controller] sign", "must be +1 or -1"),
    ],
)
def test_invalid_values_name_file_and_field(tmp_path, changes, field, why):
    text = vanguard_text()
    for key, value in changes.items():
        text = set_line(text, key, value)
    msg = load_error(tmp_path, text)
    assert msg.startswith(f"{NAME}: {field}: ")
    assert why in msg


@pytest.mark.parametrize("section", ["fins", "controller"])
@pytest.mark.parametrize("value", ["0.0", "-5.0"])
def test_max_deflection_must_be_positive(tmp_path, section, value):
    text = set_line(vanguard_text(), "max_deflection_deg", value, section=section)
    msg = load_error(tmp_path, text)
    assert msg.startswith(f"{NAME}: [{section}] max_deflection_deg: must be positive")


def test_consistent_other_rates_load(tmp_path):
    text = set_line(vanguard_text(), "imu_rate_hz", "500")
    text = set_line(text, "control_rate_hz", "250")
    text = set_line(text, "until", '"landing"')
    sc = scn.load(str(write_copy(tmp_path, text)))
    assert sc.timing.imu_period_ns == 2_000_000
    assert sc.timing.control_period_ns == 4_000_000
    assert sc.timing.until == "landing"


# --- names and paths ---------------------------------------------------------------------------


def test_unknown_builtin_name_lists_the_builtins():
    with pytest.raises(ScenarioError) as info:
        scn.load("no-such-rocket")
    msg = str(info.value)
    assert "no-such-rocket" in msg
    for name in scn.builtin_names():
        assert name in msg


def test_missing_toml_path_is_reported(tmp_path):
    missing = tmp_path / "gone.toml"
    with pytest.raises(ScenarioError, match="scenario file not found") as info:
        scn.load(str(missing))
    assert "gone.toml" in str(info.value)


def test_folder_is_not_a_scenario(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        scn.resolve(str(tmp_path))


def test_scenario_error_is_a_value_error():
    assert issubclass(ScenarioError, ValueError)


# --- overrides ---------------------------------------------------------------------------------


def test_with_overrides_replaces_timing_fields_and_leaves_the_original():
    sc = scn.load("vanguard")
    out = scn.with_overrides(sc, imu_rate_hz=500, until="landing", max_time_s=30.0)
    assert out.timing.imu_rate_hz == 500
    assert out.timing.until == "landing"
    assert out.timing.max_time_s == 30.0
    assert out.timing.physics_rate_hz == sc.timing.physics_rate_hz
    assert out.vehicle == sc.vehicle
    assert sc.timing.imu_rate_hz == 100
    assert sc.timing.until == "apogee"


def test_with_overrides_ignores_none():
    sc = scn.load("vanguard")
    assert scn.with_overrides(sc, imu_rate_hz=None, until=None, max_time_s=None) == sc


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"imu_rate_hz": 300}, "[timing] imu_rate_hz"),
        ({"imu_rate_hz": 400}, "[timing] imu_rate_hz"),
        ({"imu_rate_hz": 50}, "[timing] control_rate_hz"),
        ({"until": "orbit"}, "[timing] until"),
        ({"max_time_s": 0.0}, "[timing] max_time_s"),
        ({"max_time_s": -5.0}, "[timing] max_time_s"),
    ],
)
def test_with_overrides_revalidates(overrides, field):
    sc = scn.load("vanguard")
    with pytest.raises(ScenarioError) as info:
        scn.with_overrides(sc, **overrides)
    msg = str(info.value)
    assert msg.startswith(f"vanguard.toml: {field}: ")


def test_with_overrides_rejects_unknown_timing_field():
    with pytest.raises(TypeError):
        scn.with_overrides(scn.load("vanguard"), warp_factor=9)


@pytest.mark.parametrize(("value", "ok"), [("0.0", True), ("1.0", True), ("270.0", True),
                                           ("0.5", False), ("-1.0", False)])
def test_a_slew_limit_is_none_or_at_least_1_deg_s(tmp_path, value, ok):
    path = write_copy(tmp_path, vanguard_text().replace(
        "[controller]\n", f"[controller]\noutput_rate_limit_deg_s = {value}\n"))
    if ok:
        assert scn.load(str(path)).controller.output_rate_limit_deg_s == float(value)
    else:
        with pytest.raises(ScenarioError, match=r"output_rate_limit_deg_s: must be 0 \(none\)"):
            scn.load(str(path))


# --- the parts of the loader one at a time -----------------------------------------------------

P = Path("x.toml")


@pytest.mark.parametrize(("typ", "raw", "message"), [
    (float, "1", "expected a number, got '1'"),
    (float, True, "expected a number, got True"),
    (float, float("inf"), "must be finite, got inf"),
    (float, float("nan"), "must be finite, got nan"),
    (int, 1.0, "expected a whole number, got 1.0"),
    (int, False, "expected a whole number, got False"),
    (bool, 1, "expected true or false, got 1"),
    (str, 1, "expected a string, got 1"),
    (Path, 1, "expected a file name, got 1"),
    (Path, "nosuch.csv", "file not found: nosuch.csv"),
    (dict[str, float], [1.0], "expected a table, got [1.0]"),
    (list[float], 1.0, "expected a list of numbers, got 1.0"),
    (list[float], [], "expected a list of numbers, got []"),
    (list[str], [], "expected a list of strings, got []"),
    (list[str], ["a", 1], "expected a list of strings, got ['a', 1]"),
    (list[int], "a", "expected a list of values, got 'a'"),
])
def test_convert_names_the_field_and_what_it_expected(typ, raw, message):
    with pytest.raises(ScenarioError, match=f"^{re.escape('x.toml: [s] f: ' + message)}$"):
        scn.convert(P, "[s] f", typ, raw)


def test_convert_returns_each_type():
    assert scn.convert(P, "w", float, 2) == 2.0 and type(scn.convert(P, "w", float, 2)) is float
    assert scn.convert(P, "w", int, 3) == 3
    assert scn.convert(P, "w", bool, False) is False
    assert scn.convert(P, "w", str, "s") == "s"
    assert scn.convert(P, "w", float | None, 1.5) == 1.5
    assert scn.convert(P, "w", list[float], [1, 2.5]) == [1.0, 2.5]
    assert scn.convert(P, "w", tuple[float, ...], [1, 2]) == (1.0, 2.0)
    assert scn.convert(P, "w", tuple[float, ...], []) == ()  # an empty tuple is allowed
    assert scn.convert(P, "w", list[list[float]], [[1], [2, 3]]) == [[1.0], [2.0, 3.0]]
    assert scn.convert(P, "w", dict[str, float], {"a": 1}) == {"a": 1.0}
    assert scn.convert(P, "w", typing.Any, {"z": [1]}) == {"z": [1]}
    path = scn.convert(VANGUARD, "w", Path, "kerberos.eng")
    assert path == (scn.BUILTIN_DIR / "kerberos.eng").resolve()
    with pytest.raises(ScenarioError, match=r"^x.toml: w\[1\]: expected a number, got 'b'$"):
        scn.convert(P, "w", list[float], [1.0, "b"])
    with pytest.raises(ScenarioError, match=r"^x.toml: w.b: expected a number, got 'c'$"):
        scn.convert(P, "w", dict[str, float], {"a": 1.0, "b": "c"})
    with pytest.raises(AssertionError, match="unhandled field type"):
        scn.convert(P, "w", complex, 1)
    assert scn.convert(P, "w", typing.List, [1, "a"]) == [1, "a"]  # noqa: UP006


def test_convert_takes_tables_in_a_list_and_names_each_by_its_place():
    fault = {"target": "gyro", "kind": "off", "start_s": 1}
    got = scn.convert(P, "f", tuple[scn.Fault, ...], [fault])
    assert got == (scn.Fault("gyro", "off", 1.0),)
    assert scn.convert(P, "faults.0", scn.Fault, fault) == scn.Fault("gyro", "off", 1.0)
    with pytest.raises(ScenarioError, match=r"^x.toml: \[f\[1\]\] missing field 'start_s'$"):
        scn.convert(P, "f", list[scn.Fault], [fault, {"target": "g", "kind": "off"}])


def test_is_optional():
    assert scn._is_optional(float | None) == (True, float)
    assert scn._is_optional(typing.Optional[int]) == (True, int)  # noqa: UP045
    assert scn._is_optional(float) == (False, float)
    assert scn._is_optional(int | str) == (False, int | str)
    assert scn._is_optional(int | str | None) == (False, int | str | None)


@dataclasses.dataclass(frozen=True)
class _Derived:
    first: float = 1.0
    twice: float = dataclasses.field(init=False, default=0.0)  # not read: computed
    last: str = "z"


def test_parse_table_skips_a_field_the_class_computes_and_reads_the_rest():
    assert scn.parse_table(P, "d", _Derived, {"first": 2, "last": "a"}) == \
        _Derived(first=2.0, last="a")


def test_parse_table_converts_refuses_and_defaults():
    f = scn.parse_table(P, "faults.0", scn.Fault, {"target": "gyro", "kind": "off",
                                                    "start_s": 1})
    assert f == scn.Fault("gyro", "off", 1.0) and f.label == "gyro:off"
    with pytest.raises(ScenarioError, match=r"^x.toml: \[faults.0\] must be a table$"):
        scn.parse_table(P, "faults.0", scn.Fault, [1])
    with pytest.raises(ScenarioError,
                       match=r"^x.toml: \[faults.0\] unknown field 'a'$"):
        scn.parse_table(P, "faults.0", scn.Fault, {"target": "g", "kind": "off",
                                                    "start_s": 1.0, "z": 1, "a": 2})
    with pytest.raises(ScenarioError,
                       match=r"^x.toml: \[faults.0\] missing field 'start_s'$"):
        scn.parse_table(P, "faults.0", scn.Fault, {"target": "g", "kind": "off"})
    with pytest.raises(ScenarioError,
                       match=r"^x.toml: \[faults.0\] start_s: expected a number, got 'x'$"):
        scn.parse_table(P, "faults.0", scn.Fault, {"target": "g", "kind": "off",
                                                    "start_s": "x"})


def _data(name="vanguard"):
    return scn.read(name)[1]


def _parse_error(data, name="vanguard"):
    with pytest.raises(ScenarioError) as info:
        scn.parse(data, scn.BUILTIN_DIR / f"{name}.toml")
    return str(info.value)


def test_parse_refuses_a_bad_whole_file():
    d = _data()
    assert _parse_error({**d, "plant": 3}) == \
        "vanguard.toml: top-level field 'plant' must be a string"
    assert _parse_error({**d, "plant": "zeppelin"}).startswith("vanguard.toml: plant: ")
    assert _parse_error({**d, "faults": {"a": 1}}) == \
        "vanguard.toml: faults must be an array of tables ([[faults]])"
    assert _parse_error({**d, "study": {"a": 1}}) == \
        "vanguard.toml: study must be an array of tables ([[study]])"
    assert _parse_error({**d, "controllers": [1]}) == \
        "vanguard.toml: [controllers] must be a table of [controllers.NAME] tables"
    assert _parse_error({**d, "controller": 1}) == "vanguard.toml: [controller] must be a table"
    assert _parse_error({**d, "controllers": {"a": 1}}) == \
        "vanguard.toml: [controllers.a] must be a table"
    assert _parse_error({**d, "controller": {**d["controller"], "law": 1}}) == \
        "vanguard.toml: [controller] law: expected a string, got 1"
    assert _parse_error({**d, "controller": {**d["controller"], "law": "nope"}}).startswith(
        "vanguard.toml: [controller] law: ")
    assert _parse_error({**d, "zz": 1, "aa": 2}) == \
        "vanguard.toml: unknown top-level field 'aa'"
    assert _parse_error({**d, "source": "x"}) == \
        "vanguard.toml: unknown top-level field 'source'"
    p = _data("pendulum")
    assert _parse_error({**p, "controller": {"law": "roll"}}, "pendulum") == \
        "pendulum.toml: [controller] law: 'roll' flies rocket, not pendulum"


def test_a_table_of_an_array_or_inside_a_section_is_named_by_its_toml_path():
    d = _data()
    fault = {"target": "gyro", "kind": "off", "start_s": 1.0}
    assert _parse_error({**d, "faults": [fault, {"target": "gyro"}]}) == \
        "vanguard.toml: [faults.1] missing field 'kind'"
    assert _parse_error({**d, "study": [{"label": "a"}, {"label": "b", "zz": 1}]}) == \
        "vanguard.toml: [study.1] unknown field 'zz'"
    p = _data("pendulum")
    assert _parse_error({**p, "sensors": {"theta_rad": {"zz": 1.0}}}, "pendulum") == \
        "pendulum.toml: [sensors.theta_rad] unknown field 'zz'"
    assert _parse_error({**p, "sensors": {"omega_rad_s": {"noise_std": "x"}}}, "pendulum") == \
        "pendulum.toml: [sensors.omega_rad_s] noise_std: expected a number, got 'x'"


def test_a_law_that_flies_other_vehicles_names_them_all(monkeypatch):
    from types import SimpleNamespace

    real = scn.plugins.law
    monkeypatch.setattr(scn.plugins, "law", lambda name: SimpleNamespace(
        vehicles=("rocket", "booster")) if name == "two" else real(name))
    p = _data("pendulum")
    assert _parse_error({**p, "controller": {"law": "two"}}, "pendulum") == \
        "pendulum.toml: [controller] law: 'two' flies rocket, booster, not pendulum"


def test_parse_reads_the_common_sections():
    d = _data("pendulum")
    sc = scn.parse({**d, "faults": [{"target": "theta_rad", "kind": "off", "start_s": 1.0}],
                    "verdict": {"max_saturated_run_s": 3.0}},
                   scn.BUILTIN_DIR / "pendulum.toml")
    assert sc.faults == (scn.Fault("theta_rad", "off", 1.0),)
    assert sc.verdict == scn.Verdict(max_saturated_run_s=3.0)
    assert [s.label for s in sc.study] == ["lqr", "pid"]
    assert sc.plant == "pendulum" and sc.name == "pendulum"
    assert sc.description == d["description"] != ""
    assert sc.controller.law == "lqr" and set(sc.controllers) == {"lqr", "pid"}
    # a file that names no plant is the rocket; a [controller] without a law is the vehicle's
    v = _data()
    assert "plant" not in v and scn.parse(v, VANGUARD).plant == scn.DEFAULT_PLANT == "rocket"
    ctl = dict(p for p in v["controller"].items() if p[0] != "law")
    assert scn.parse({**v, "controller": ctl}, VANGUARD).controller.law == "roll"


@pytest.mark.parametrize(("changes", "message"), [
    ({"imu_rate_hz": 1000, "physics_rate_hz": 1000, "control_rate_hz": 1000, "until": "x"},
     "[timing] until: must be 'apogee' or 'landing', got 'x'"),
    ({"max_time_s": -1.0}, "[timing] max_time_s: must be positive"),
    ({"answer_timeout_s": 0.0}, "[timing] answer_timeout_s: must be positive"),
    ({"imu_rate_hz": 2000, "physics_rate_hz": 2000, "control_rate_hz": 1000},
     "[timing] imu_rate_hz: at most 1000 Hz"),
    ({"imu_rate_hz": 400}, "[timing] imu_rate_hz: must divide physics_rate_hz"),
    ({"control_rate_hz": 40}, "[timing] control_rate_hz: must divide imu_rate_hz"),
    ({"physics_rate_hz": 0}, "[timing] physics_rate_hz: must divide 1e9 ns evenly, got 0"),
])
def test_the_timing_rules(changes, message):
    sc = scn.load("vanguard")
    with pytest.raises(ScenarioError, match=f"^{re.escape('vanguard.toml: ' + message)}$"):
        scn.validate(dataclasses.replace(sc, timing=dataclasses.replace(sc.timing, **changes)))


def test_the_timing_edges_are_accepted():
    sc = scn.load("vanguard")
    t = dataclasses.replace(sc.timing, physics_rate_hz=1000, imu_rate_hz=1000,
                            control_rate_hz=1000, until="landing")
    scn.validate(dataclasses.replace(sc, timing=t))
    scn.validate(dataclasses.replace(sc, timing=dataclasses.replace(t, until="")))
    assert scn.until(dataclasses.replace(sc, timing=dataclasses.replace(t, until=""))) == \
        "apogee"
    assert scn.until(dataclasses.replace(sc, timing=t)) == "landing"
    # every rate 1 Hz, a flight and a lockstep wait under a second
    slow = dataclasses.replace(sc.timing, physics_rate_hz=1, imu_rate_hz=1, control_rate_hz=1,
                               max_time_s=0.5, answer_timeout_s=0.5)
    scn.validate(dataclasses.replace(sc, timing=slow))


@pytest.mark.parametrize(("fault", "message"), [
    (scn.Fault("wing", "off", 1.0), "[[faults]] #2 target: must be one of "),
    (scn.Fault("gyro", "jam", 1.0), "[[faults]] #2 kind: gyro faults are "),
    (scn.Fault("gyro", "off", -1.0), "[[faults]] #2: start_s and duration_s must not be "
                                     "negative"),
    (scn.Fault("gyro", "off", 1.0, -1.0), "[[faults]] #2: start_s and duration_s must not be "
                                          "negative"),
    (scn.Fault("servo", "slow", 1.0, value=1.0), "[[faults]] #2 value: servo:slow needs a "
                                                 "speed factor between 0 and 1, e.g. "
                                                 "servo:slow@8=0.2"),
    (scn.Fault("servo", "slow", 1.0, value=0.0), "[[faults]] #2 value: servo:slow needs a "
                                                 "speed factor"),
    (scn.Fault("gyro", "noise", 1.0, value=0.0), "[[faults]] #2 value: gyro:noise needs a "
                                                 "sigma, e.g. gyro:noise@4+1=0.5"),
    (scn.Fault("gyro", "delay", 1.0, value=0.0), "[[faults]] #2 value: gyro:delay needs a "
                                                 "delay that is a whole number of IMU periods "
                                                 "(0.01 s), e.g. gyro:delay@5=0.05"),
    (scn.Fault("gyro", "delay", 1.0, value=0.015), "[[faults]] #2 value: gyro:delay needs a "
                                                   "delay"),
])
def test_the_fault_rules(fault, message):
    sc = scn.load("ksp")
    assert sc.timing.imu_rate_hz == 100
    ok = scn.Fault("gyro", "off", 0.0)
    with pytest.raises(ScenarioError, match=f"^{re.escape('ksp.toml: ' + message)}"):
        scn.with_overrides(sc, faults=(ok, fault))


def test_fault_edges_are_accepted():
    sc = scn.load("ksp")
    scn.with_overrides(sc, faults=(scn.Fault("servo", "slow", 0.0, 0.0, 0.999),
                                   scn.Fault("gyro", "noise", 0.0, 0.0, 1e-9),
                                   scn.Fault("gyro", "delay", 0.0, 0.0, 0.03),
                                   scn.Fault("gyro", "stuck", 0.0, 0.0, -5.0)))
    assert scn.whole(3.0 + 1e-10) and not scn.whole(3.0 + 1e-8) and scn.whole(-2.0)
    assert scn.whole(1e-10) and not scn.whole(1e-9)  # within 1e-9, not at it


@pytest.mark.parametrize(("changes", "message"), [
    ({"max_saturated_fraction": 1.01}, "[verdict] max_saturated_fraction: must be a fraction, "
                                       "0 to 1"),
    ({"max_saturated_fraction": -0.01}, "[verdict] max_saturated_fraction: must be a "
                                        "fraction, 0 to 1"),
    ({"max_saturated_run_s": 0.0}, "[verdict] max_saturated_run_s: must be positive"),
    ({"limit_cycle_swings": 1}, "[verdict] limit_cycle_swings: at least 2"),
    ({"limit_cycle_gap_s": 0.0}, "[verdict] limit_cycle_gap_s: must be positive"),
    ({"max_abs": {"theta": 1.0}}, "[verdict] max_abs.theta: not a field of pendulum's truth "
                                  "(theta_rad, omega_rad_s, torque_cmd_n_m, torque_n_m, "
                                  "disturbance_n_m)"),
    ({"max_abs": {"theta_rad": 0.0}}, "[verdict] max_abs.theta_rad: must be positive"),
])
def test_the_verdict_rules(changes, message):
    sc = scn.load("pendulum")
    with pytest.raises(ScenarioError, match=f"^{re.escape('pendulum.toml: ' + message)}"):
        scn.validate(dataclasses.replace(sc, verdict=scn.Verdict(**changes)))


def test_verdict_edges_are_accepted():
    sc = scn.load("pendulum")
    for v in (scn.Verdict(max_saturated_fraction=0.0), scn.Verdict(max_saturated_fraction=1.0),
              scn.Verdict(limit_cycle_swings=2, max_abs={"theta_rad": 1e-9}),
              scn.Verdict(max_saturated_run_s=0.5, limit_cycle_gap_s=0.5)):
        scn.validate(dataclasses.replace(sc, verdict=v))


def test_a_controllers_section_is_validated_by_its_law():
    with pytest.raises(ScenarioError, match=re.escape(
            "pendulum.toml: [controllers.pid] kp: must not be negative")):
        scn.load("pendulum", ["controllers.pid.kp=-1.0"])


def test_parse_fault_reads_every_part():
    assert scn.parse_fault(" gyro : noise @4+1=0.5") == scn.Fault("gyro", "noise", 4.0, 1.0,
                                                                  0.5)
    assert scn.parse_fault("servo:jam@2") == scn.Fault("servo", "jam", 2.0, 0.0, 0.0)
    for bad in ("gyro:off@x", "gyro:off@1+y", "gyro:off@1=z"):
        with pytest.raises(ScenarioError, match="^" + re.escape(
                f"--fault {bad!r}: expected TARGET:KIND@START[+DURATION][=VALUE], e.g. "
                "gyro:stuck@5.0") + "$"):
            scn.parse_fault(bad)
    with pytest.raises(ScenarioError, match="^" + re.escape(
            "--fault ':off@1': unknown fault (kinds: off, stuck, noise, nan, delay, drop, "
            "jam, slow)") + "$"):
        scn.parse_fault(":off@1")
    with pytest.raises(ScenarioError, match="^" + re.escape(
            "--fault 'gyro:x:off@1': unknown fault (kinds: ")):
        scn.parse_fault("gyro:x:off@1")  # the kind is all after the first colon


def test_parse_value_is_toml_or_a_bare_word():
    assert scn.parse_value("3") == 3 and scn.parse_value("-0.1") == -0.1
    assert scn.parse_value("true") is True and scn.parse_value("[1, 2]") == [1, 2]
    assert scn.parse_value('"x"') == "x" and scn.parse_value("pi-ksp") == "pi-ksp"


@pytest.mark.parametrize(("item", "message"), [
    ("initial.theta_rad", "--set 'initial.theta_rad': expected PATH=VALUE, e.g. "
                          "initial.theta_rad=-0.1"),
    ("=1", "--set '=1': expected PATH=VALUE, e.g. initial.theta_rad=-0.1"),
    ("initial..theta_rad=1", "--set 'initial..theta_rad=1': expected PATH=VALUE, e.g. "
                             "initial.theta_rad=-0.1"),
    ("pendulum.mass_kg.x=1", "--set 'pendulum.mass_kg.x=1': 'pendulum.mass_kg' is a value, "
                             "not a table"),
    ("controllers.nope.kp=1", "--set 'controllers.nope.kp=1': no [controllers.nope] in the "
                              "scenario"),
    ("controllers.pid.kq=1", "--set 'controllers.pid.kq=1': no field 'kq' in "
                             "[controllers.pid] (known: "),
    ("controller.zz=1", "--set 'controller.zz=1': no field 'zz' in [controller] (known: "),
    ("source=1", "--set 'source=1': no field 'source' in the scenario (known: "),
    ("pendulum.zz=1", "--set 'pendulum.zz=1': no field 'zz' in [pendulum] (known: "),
    ("plant=zeppelin", "--set 'plant=zeppelin': "),
])
def test_a_bad_set_item_is_named(item, message):
    with pytest.raises(ScenarioError) as info:
        scn.load("pendulum", [item])
    assert str(info.value).startswith(message)


def test_sets_apply_in_order_plant_and_law_first():
    # kp is no field of the lqr law's [controller]: the law is set before it is checked
    data = {**_data("pendulum"), "controller": {"law": "lqr", "measure": "theta_rad"}}
    data = scn.apply_sets(data, ["controller.kp=1.0", "controller.law=pid", "controller.kp=2.0",
                                 "name=n2"], scn.BUILTIN_DIR / "pendulum.toml")
    assert data["controller"] == {"law": "pid", "measure": "theta_rad", "kp": 2.0}
    assert data["name"] == "n2"
    original = _data("pendulum")
    assert original["controller"]["law"] == "lqr"  # the data given is left as it was
    with pytest.raises(ScenarioError, match=re.escape(
            "--set 'timing.max_time_s=-1.0', 'name=x': pendulum.toml: [timing] max_time_s: "
            "must be positive")):
        scn.load("pendulum", ["timing.max_time_s=-1.0", "name=x"])
    put: dict = {"a": 1}
    scn._put(put, ["a", "b", "c"], 2)
    assert put == {"a": {"b": {"c": 2}}}


def test_the_last_plant_and_law_set_decide_the_schema_of_every_other_item():
    path, data = scn.read("cart-pendulum")
    out = scn.apply_sets(data, ["plant=pendulum", "cart.length_m=3.5", "plant=cart-pendulum"],
                         path)
    assert out["plant"] == "cart-pendulum" and out["cart"]["length_m"] == 3.5
    path, data = scn.read("pendulum")
    out = scn.apply_sets(data, ["controller.law=pid", "controller.r=[0.5]",
                                "controller.law=lqr"], path)
    assert out["controller"]["law"] == "lqr" and out["controller"]["r"] == [0.5]


def test_to_toml_writes_scalars_tables_and_arrays_of_tables():
    text = scn.to_toml({"name": "n", "ok": True, "no": False, "n": 3, "x": 0.5,
                        "v": [1.0, "a", [True]], "t": {"a": 1, "u": {"b": "q\"r"}},
                        "faults": [{"target": "g"}, {"target": "h"}], "e": []})
    assert text == ('name = "n"\nok = true\nno = false\nn = 3\nx = 0.5\n'
                    'v = [1.0, "a", [true]]\ne = []\n\n[t]\na = 1\n\n[t.u]\nb = "q\\"r"\n\n'
                    '[[faults]]\ntarget = "g"\n\n[[faults]]\ntarget = "h"\n')
    assert tomllib.loads(text)["t"]["u"]["b"] == 'q"r'
    assert scn.to_toml({"t": {"a": 1}}) == "[t]\na = 1\n"  # no blank line before a first table
    assert scn.to_toml({"Xa": 1}) == "Xa = 1\n"
    assert scn.to_toml({"s": [{"a": 1, "t": {"b": 2}}]}) == \
        "[[s]]\na = 1\n\n[s.t]\nb = 2\n"
    with pytest.raises(TypeError, match="^cannot write NoneType to TOML$"):
        scn.to_toml({"a": None})
    assert not scn._is_table_array([]) and not scn._is_table_array([{}, 1])


def test_write_stands_on_its_own(tmp_path):
    path, data = scn.read("vanguard")
    dest = scn.write(scn.apply_sets(data, ["roll.misalignment=3e-5"], path), path,
                     tmp_path / "sub" / "flown.toml")
    assert dest == tmp_path / "sub" / "flown.toml"
    assert sorted(p.name for p in dest.parent.iterdir()) == ["flown.toml", *sorted(DATA_FILES)]
    sc = scn.load(str(dest))
    assert sc.roll.misalignment == 3e-5
    assert sorted(p.name for p in sc.data_files()) == sorted(DATA_FILES)
    written = tomllib.loads(dest.read_text())
    assert written["motor"]["thrust_curve"] == "kerberos.eng"
    # writing it again over itself copies nothing onto itself
    scn.write(written, dest, dest)
    assert scn.load(str(dest)) == dataclasses.replace(sc, source=dest)


def test_resolve_and_builtin_names(tmp_path):
    assert "pendulum" in scn.builtin_names() and scn.builtin_names() == sorted(
        scn.builtin_names())
    assert scn.resolve("vanguard") == scn.BUILTIN_DIR / "vanguard.toml"
    with pytest.raises(ScenarioError, match="^scenario file not found: "):
        scn.resolve(str(tmp_path / "none.toml"))
    with pytest.raises(ScenarioError, match="^" + re.escape(
            f"unknown scenario 'nope' (built in: {', '.join(scn.builtin_names())}; or give a "
            "path to a .toml file)") + "$"):
        scn.resolve("nope")
    (tmp_path / "bad.toml").write_text("a = ")
    with pytest.raises(ScenarioError, match="^bad.toml: not valid TOML: "):
        scn.read(str(tmp_path / "bad.toml"))


def test_timing_periods_and_the_law_of_a_controller():
    sc = scn.load("pendulum")
    t = sc.timing
    assert (t.physics_step_ns, t.imu_period_ns, t.control_period_ns) == (
        1_000_000, 10_000_000, 10_000_000)
    assert sc.law_spec.name == "lqr" and sc.law_for("pid").name == "pid"
    assert sc.law_for(None).name == "lqr" and sc.law_for("lqr").name == "lqr"
    assert sc.law_for("no-such").name == "lqr"  # a preset of the default law


def test_a_set_path_is_checked_against_the_schema_with_the_fields_it_could_be():
    path, data = scn.read("vanguard")
    known = ("aero, atmosphere, description, faults, fins, fixed_condition, motor, name, plant, "
             "roll, roll_tf, sensors, servo, study, timing, vehicle, verdict")
    assert scn._schema_of(data, ["bogus"], path) == \
        f"no field 'bogus' in the scenario (known: {known})"
    for ok in (["name"], ["description"], ["controller"], ["controller", "kp"],
               ["timing", "max_time_s"]):
        assert scn._schema_of(data, ok, path) == "", ok
    assert scn._schema_of(data, ["name", "x"], path) == "'name' is a value, not a table"
    # no [controller] table: the vehicle's default law's fields
    assert scn._schema_of({}, ["controller", "kp"], path) == ""
    assert scn._schema_of({}, ["controllers", "fast", "kp"], path) == \
        "no [controllers.fast] in the scenario"
    assert scn._schema_of({"controllers": {"fast": {}}}, ["controllers", "fast", "kp"],
                          path) == ""
    assert scn._schema_of({"plant": "nope"}, ["timing"], path) == \
        "unknown vehicle 'nope' (known: booster, cart-pendulum, pendulum, rocket, tpvtol)"


def test_write_makes_its_directories_and_points_the_data_files_at_the_copies(tmp_path):
    path, data = scn.read("vanguard")
    data = scn.apply_sets(data, [], path)
    data["motor"]["thrust_curve"] = str((path.parent / "kerberos.eng").resolve())
    dest = scn.write(data, path, tmp_path / "a" / "b" / "flown.toml")
    written = tomllib.loads(dest.read_text())
    assert written["motor"]["thrust_curve"] == "kerberos.eng"
    assert (dest.parent / "kerberos.eng").is_file()
    text = dest.read_text()
    assert text.startswith("name = ") and text.endswith("\n") and not text.endswith("\n\n")


def test_set_takes_the_plant_and_the_law_first_whatever_their_place():
    # a field of the new plant or law is checked against its schema, not the file's
    path, data = scn.read("pendulum")
    with pytest.raises(ScenarioError, match=re.escape("pendulum.toml: missing section [cart]")):
        scn.apply_sets(data, ["initial.x_m=0.5", "plant=cart-pendulum"], path)
    with pytest.raises(ScenarioError, match=re.escape("no field 'x_m' in [initial] (known: "
                                                      "omega_rad_s, theta_rad)")):
        scn.apply_sets(data, ["initial.x_m=0.5"], path)
    path, data = scn.read("cart-pendulum")
    with pytest.raises(ScenarioError, match=re.escape("[controller] unknown field "
                                                      "'attitude_pitch'")):
        scn.apply_sets(data, ["controller.kp=2.0", "controller.law=pid"], path)


def test_the_data_files_are_found_in_nested_tables_and_in_lists_of_them():
    from dataclasses import dataclass

    sc = scn.load("vanguard")
    with_faults = dataclasses.replace(sc, faults=(scn.parse_fault("gyro:off@1"),))
    assert with_faults.data_files() == sc.data_files() != []

    @dataclass
    class Item:
        file: Path

    @dataclass
    class Table:
        first: Path
        items: tuple
        numbers: list

    walked = scn._walk_values(Table(Path("a.eng"), (Item(Path("b.csv")), 3.0), [1, 2]))
    assert walked == [Path("a.eng"), Path("b.csv"), 3.0, 1, 2]


def test_a_set_value_may_hold_an_equals_sign_and_a_fault_one_at():
    path, data = scn.read("vanguard")
    assert scn.apply_sets(data, ["description=a=b"], path)["description"] == "a=b"
    with pytest.raises(ScenarioError, match=re.escape(
            "--fault 'gyro:off@1@2': expected TARGET:KIND@START[+DURATION][=VALUE]")):
        scn.parse_fault("gyro:off@1@2")
    with pytest.raises(TypeError, match="^cannot write object to TOML$"):
        scn._toml_value(object())
