"""Unit tests of scenario loading and validation (bridge/wire/scenario.py)."""

from __future__ import annotations

import dataclasses
import shutil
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
