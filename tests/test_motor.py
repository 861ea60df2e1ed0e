"""Unit tests of the thrust curve (plant_server/motor.py) and drag table (plant_server/aero.py)
readers."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from bridge.wire import scenario as scn
from plant_server.aero import DragTable, DragTableError, read_drag_table
from plant_server.motor import EngFileError, ThrustCurve, impulse_class, read_eng

# A trapezoid with binary-exact times and thrusts: the impulse is exactly
# 0.25 * 100 + 0.75 * 200 + 0.5 * 150 + 0.5 * 50 = 275 N s.
TRAPEZOID = """\
; a test motor
; name diameter length delays propellant total manufacturer
Test 29 100 0-5-10 0.0625 0.125 Acme Rocket Works

0.0 0.0
0.25 200.0 ; end of the ramp
1.0 200.0
1.5 100.0
2.0 0.0
"""


def write(tmp_path: Path, text: str, name: str = "test.eng") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture
def trapezoid(tmp_path) -> ThrustCurve:
    return read_eng(write(tmp_path, TRAPEZOID))


# --- .eng files --------------------------------------------------------------------------------


def test_total_impulse_is_exact(trapezoid):
    assert trapezoid.total_impulse_ns() == 275.0


def test_triangle_impulse(tmp_path):
    curve = read_eng(write(tmp_path, "Tri 18 70 0 0.01 0.02 X\n0 0\n0.5 80\n1.0 0\n"))
    assert curve.total_impulse_ns() == 40.0
    assert curve.thrust(0.5) == 80.0
    assert curve.thrust(0.25) == 40.0
    assert curve.thrust(0.75) == 40.0


def test_header_fields(trapezoid):
    assert trapezoid.name == "Test"
    assert trapezoid.diameter_mm == 29.0
    assert trapezoid.length_mm == 100.0
    assert trapezoid.propellant_kg == 0.0625
    assert trapezoid.total_kg == 0.125
    assert trapezoid.manufacturer == "Acme Rocket Works"
    assert trapezoid.burn_time_s == 2.0
    assert trapezoid.times_s == (0.0, 0.25, 1.0, 1.5, 2.0)
    assert trapezoid.thrusts_n == (0.0, 200.0, 200.0, 100.0, 0.0)


@pytest.mark.parametrize(
    ("t", "f"),
    [
        (0.125, 100.0),
        (0.25, 200.0),
        (0.5, 200.0),
        (1.0, 200.0),
        (1.25, 150.0),
        (1.5, 100.0),
        (1.75, 50.0),
        (1.875, 25.0),
    ],
)
def test_thrust_is_linear_between_points(trapezoid, t, f):
    assert trapezoid.thrust(t) == pytest.approx(f, rel=1e-12)


@pytest.mark.parametrize("t", [-1.0, -1e-9, 0.0, 2.0, 2.0 + 1e-9, 10.0])
def test_thrust_is_zero_outside_the_burn(trapezoid, t):
    assert trapezoid.thrust(t) == 0.0


def test_thrust_integrates_to_the_total_impulse(trapezoid):
    n = 20_000
    dt = 2.0 / n
    midpoint = sum(trapezoid.thrust((k + 0.5) * dt) for k in range(n)) * dt
    assert midpoint == pytest.approx(trapezoid.total_impulse_ns(), rel=1e-6)


def test_curve_not_starting_at_zero_ramps_from_zero(tmp_path):
    curve = read_eng(write(tmp_path, "Late 29 100 0 0.1 0.2 X\n0.5 100\n1.0 100\n1.5 0\n"))
    assert curve.times_s == (0.0, 0.5, 1.0, 1.5)
    assert curve.thrusts_n == (0.0, 100.0, 100.0, 0.0)
    assert curve.thrust(0.25) == 50.0
    assert curve.total_impulse_ns() == 25.0 + 50.0 + 25.0


def test_comments_and_blank_lines_are_ignored(tmp_path):
    text = "\n; one\n   ; two\n" + TRAPEZOID.replace("\n", "   ; note\n\n")
    assert read_eng(write(tmp_path, text)).total_impulse_ns() == 275.0


def eng_error(tmp_path: Path, text: str) -> str:
    with pytest.raises(EngFileError) as info:
        read_eng(write(tmp_path, text, name="bad.eng"))
    assert isinstance(info.value, ValueError)
    return str(info.value)


def test_bad_header_names_file_and_line(tmp_path):
    msg = eng_error(tmp_path, "; comment\nTest 29 100\n0 0\n1 10\n")
    assert msg.startswith("bad.eng:2:")
    assert "header" in msg


def test_times_must_increase(tmp_path):
    msg = eng_error(tmp_path, "T 29 100 0 0.1 0.2 X\n0 0\n0.5 10\n0.4 10\n1.0 0\n")
    assert msg.startswith("bad.eng:4:")
    assert "increase" in msg


def test_repeated_time_is_rejected(tmp_path):
    msg = eng_error(tmp_path, "T 29 100 0 0.1 0.2 X\n0 0\n0.5 10\n0.5 20\n1.0 0\n")
    assert msg.startswith("bad.eng:4:")


def test_negative_thrust_is_rejected(tmp_path):
    msg = eng_error(tmp_path, "; c\nT 29 100 0 0.1 0.2 X\n0 0\n0.5 -10\n1.0 0\n")
    assert msg.startswith("bad.eng:4:")
    assert "negative thrust" in msg


@pytest.mark.parametrize("line", ["0.5 ten", "half 10", "0.5 1e", "0.5 10,0"])
def test_non_numbers_are_rejected(tmp_path, line):
    msg = eng_error(tmp_path, f"T 29 100 0 0.1 0.2 X\n0 0\n{line}\n1.0 0\n")
    assert msg.startswith("bad.eng:3:")
    assert "not numbers" in msg


@pytest.mark.parametrize("line", ["0.5", "0.5 10 20"])
def test_wrong_number_of_columns_is_rejected(tmp_path, line):
    msg = eng_error(tmp_path, f"T 29 100 0 0.1 0.2 X\n0 0\n{line}\n1.0 0\n")
    assert msg.startswith("bad.eng:3:")


@pytest.mark.parametrize("text", ["", "; only a comment\n", "T 29 100 0 0.1 0.2 X\n",
                                  "T 29 100 0 0.1 0.2 X\n; no points\n\n"])
def test_file_without_a_curve_is_rejected(tmp_path, text):
    msg = eng_error(tmp_path, text)
    assert msg.startswith("bad.eng")
    assert "no thrust curve" in msg


@pytest.mark.parametrize("text", ["T 29 100 0 0.1 0.2 X\n1.0 0\n",
                                  "T 29 100 0 0.1 0.2 X\n0 0\n0.5 0\n1.0 0.0\n"])
def test_a_curve_without_thrust_is_rejected(tmp_path, text):
    assert "bad.eng: the curve has no thrust" in eng_error(tmp_path, text)


@pytest.mark.parametrize("text", ["T 29 100 0 0.1 0.2 X\n0.5 10\n",
                                  "T 29 100 0 0.1 0.2 X\n0 0\n0.5 10\n1.0 5 ; cut off\n\n"])
def test_a_curve_must_end_at_zero_thrust(tmp_path, text):
    msg = eng_error(tmp_path, text)
    last = [i for i, ln in enumerate(text.splitlines(), 1) if ln.split(";")[0].strip()][-1]
    assert msg.startswith(f"bad.eng:{last}:")
    assert "last point must have zero thrust" in msg


def test_negative_time_is_rejected(tmp_path):
    msg = eng_error(tmp_path, "T 29 100 0 0.1 0.2 X\n-0.1 5\n0.5 10\n1.0 0\n")
    assert msg.startswith("bad.eng:2:")
    assert "negative time" in msg


@pytest.mark.parametrize("header", ["T 29 100 0 0.3 0.2 X", "T 29 -100 0 0.1 0.2 X",
                                    "T 29 100 0 0.1 inf X"])
def test_header_masses_and_sizes_are_checked(tmp_path, header):
    msg = eng_error(tmp_path, f"; c\n{header}\n0.5 10\n1.0 0\n")
    assert msg.startswith("bad.eng:2:")
    assert "propellant (field 5)" in msg


def test_the_implicit_first_point_and_the_written_one_are_the_same_curve(tmp_path):
    implicit = read_eng(write(tmp_path, TRAPEZOID.replace("0.0 0.0\n", ""), "implicit.eng"))
    assert not implicit.origin_written
    assert trapezoid_fields(implicit) == trapezoid_fields(read_eng(write(tmp_path, TRAPEZOID)))
    assert read_eng(write(tmp_path, TRAPEZOID)).origin_written


def trapezoid_fields(curve: ThrustCurve) -> ThrustCurve:
    return dataclasses.replace(curve, origin_written=False)


def test_a_first_point_at_zero_time_with_thrust_is_kept(tmp_path):
    curve = read_eng(write(tmp_path, "J 29 100 0 0.1 0.2 X\n0.0 50\n1.0 50\n2.0 0\n"))
    assert curve.times_s == (0.0, 1.0, 2.0)
    assert not curve.origin_written
    assert curve.thrust(0.0) == 0.0 and curve.thrust(1e-9) == 50.0
    assert curve.total_impulse_ns() == 50.0 + 25.0


def test_peak_and_average_thrust(trapezoid):
    assert trapezoid.peak_thrust_n == 200.0
    assert trapezoid.average_thrust_n() == 275.0 / 2.0


@pytest.mark.parametrize(("impulse", "letter"), [
    (0.3125, "1/8A"), (0.5, "1/4A"), (1.25, "1/2A"), (1.26, "A"), (2.5, "A"),
    (2.5000001, "B"), (5.0, "B"), (10.0, "C"), (20.0, "D"), (160.0, "G"), (161.0, "H"),
    (1280.0, "J"), (1324.0, "K"), (2560.0, "K"), (655_360.0, "S"), (2.5 * 2**25, "Z"),
])
def test_motor_class_letters(impulse, letter):
    assert impulse_class(impulse) == letter


@pytest.mark.parametrize("impulse", [0.0, -1.0, float("nan"), 2.5 * 2**25 * 1.01])
def test_motor_class_out_of_range(impulse):
    with pytest.raises(ValueError):
        impulse_class(impulse)


def test_non_numeric_header_fields_are_rejected(tmp_path):
    msg = eng_error(tmp_path, "T big 100 0 0.1 0.2 X\n0 0\n1 10\n")
    assert msg.startswith("bad.eng")
    assert "header" in msg


def test_non_numeric_header_fields_error_names_the_line(tmp_path):
    msg = eng_error(tmp_path, "; c\nT big 100 0 0.1 0.2 X\n0 0\n1 10\n")
    assert msg.startswith("bad.eng:2:")


@pytest.mark.parametrize("line", ["0.5 nan", "nan 10", "0.5 inf"])
def test_nonfinite_values_are_rejected(tmp_path, line):
    msg = eng_error(tmp_path, f"T 29 100 0 0.1 0.2 X\n0 0\n{line}\n1.0 0\n")
    assert msg.startswith("bad.eng:3:")


def test_builtin_kerberos_motor():
    curve = read_eng(scn.BUILTIN_DIR / "kerberos.eng")
    assert curve.name == "Kerberos"
    assert curve.manufacturer == "CTU-Space"
    assert curve.diameter_mm == 75.0
    assert curve.burn_time_s == 3.39
    assert 1200.0 < curve.total_impulse_ns() < 1450.0
    assert curve.thrust(0.0) == 0.0
    assert curve.thrust(3.39) == 0.0
    assert max(curve.thrusts_n) == curve.thrust(0.08) == 452.0
    assert all(b > a for a, b in zip(curve.times_s, curve.times_s[1:], strict=False))


def test_builtin_motor_matches_the_scenario():
    sc = scn.load("vanguard")
    curve = read_eng(sc.motor.thrust_curve)
    assert curve.burn_time_s == sc.motor.burn_time_s


SHIPPED = sorted(scn.BUILTIN_DIR.glob("*.eng"))


def data_lines(path: Path) -> list[str]:
    return [ln.split(";")[0].split() for ln in path.read_text().splitlines()
            if ln.split(";")[0].strip()]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_motors_follow_the_rasp_format(path):
    """Seven header fields, one space apart (RocketPy splits on single spaces), no written
    (0, 0) point, and a zero-thrust end: what thrustcurve.org asks of a RASP file."""
    header, *points = data_lines(path)
    assert len(header) == 7
    assert [ln for ln in path.read_text().splitlines() if ln.startswith(header[0])] == \
        [" ".join(header)]
    assert float(points[0][0]) > 0.0
    assert float(points[-1][1]) == 0.0
    assert not read_eng(path).origin_written


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_motors_are_the_same_curve_with_the_first_point_written(path, tmp_path):
    """The plant integrates the curve with its implicit (0, 0); writing it out changes nothing
    (this is what the files were before they followed the format)."""
    text = path.read_text()
    header = " ".join(data_lines(path)[0])
    written = write(tmp_path, text.replace(header + "\n", header + "\n0.000 0.0\n"))
    old = read_eng(written)
    assert old.origin_written
    assert dataclasses.replace(old, origin_written=False) == read_eng(path)


# --- RocketPy reads the shipped files as this reader does ----------------------------------


def rocketpy_motor(path: Path):
    from rocketpy import GenericMotor

    return GenericMotor.load_from_eng_file(str(path))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_rocketpy_reads_the_shipped_motors_as_we_do(path):
    """RocketPy's .eng reader against ours, to 1e-9 relative (both integrate the same linear
    pieces): total impulse, burn time, average and peak thrust, propellant and dry mass."""
    ours, theirs = read_eng(path), rocketpy_motor(path)
    tol = {"rel": 1e-9}
    assert float(theirs.total_impulse) == pytest.approx(ours.total_impulse_ns(), **tol)
    assert float(theirs.burn_duration) == pytest.approx(ours.burn_time_s, **tol)
    assert float(theirs.average_thrust) == pytest.approx(ours.average_thrust_n(), **tol)
    assert float(theirs.max_thrust) == pytest.approx(ours.peak_thrust_n, **tol)
    assert float(theirs.propellant_initial_mass) == pytest.approx(ours.propellant_kg, **tol)
    assert float(theirs.dry_mass) == pytest.approx(ours.total_kg - ours.propellant_kg, **tol)
    for t in (0.5 * ours.times_s[1], *ours.times_s, 0.5 * (ours.times_s[1] + ours.times_s[2])):
        assert float(theirs.thrust(t)) == pytest.approx(ours.thrust(t), rel=1e-9, abs=1e-9)


def test_rocketpy_misreads_a_written_first_point(tmp_path):
    """Why the files must not write (0, 0): RocketPy adds it again and its total impulse is
    NaN. This reader gives the same curve either way."""
    import warnings

    kerberos = scn.BUILTIN_DIR / "kerberos.eng"
    text = kerberos.read_text().replace("CTU-Space\n", "CTU-Space\n0.000 0.0\n")
    old = write(tmp_path, text, "kerberos-written-origin.eng")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # its division by a zero time step
        theirs = rocketpy_motor(old)
    assert math.isnan(theirs.total_impulse)
    assert math.isnan(theirs.max_thrust)
    assert read_eng(old).total_impulse_ns() == read_eng(kerberos).total_impulse_ns()


# --- drag tables -------------------------------------------------------------------------------

DRAG = """\
mach,cd
# a comment
0.0,0.5
0.5,0.4

1.0,0.6
2.0,0.5
"""


@pytest.fixture
def drag(tmp_path) -> DragTable:
    return read_drag_table(write(tmp_path, DRAG, name="cd.csv"))


def test_drag_table_reads_rows(drag):
    assert drag.mach == (0.0, 0.5, 1.0, 2.0)
    assert drag.cd == (0.5, 0.4, 0.6, 0.5)


@pytest.mark.parametrize(
    ("mach", "cd"),
    [(0.0, 0.5), (0.25, 0.45), (0.5, 0.4), (0.75, 0.5), (1.0, 0.6), (1.5, 0.55), (2.0, 0.5)],
)
def test_drag_table_interpolates(drag, mach, cd):
    assert drag(mach) == pytest.approx(cd, rel=1e-12)


@pytest.mark.parametrize(("mach", "cd"), [(-1.0, 0.5), (-1e-9, 0.5), (2.5, 0.5), (100.0, 0.5)])
def test_drag_table_holds_the_end_values(drag, mach, cd):
    assert drag(mach) == cd


def test_drag_table_without_header(tmp_path):
    table = read_drag_table(write(tmp_path, "0.1,0.3\n0.9,0.5\n", name="cd.csv"))
    assert table(0.5) == pytest.approx(0.4, rel=1e-12)
    assert table(0.0) == 0.3 and table(1.0) == 0.5


def drag_error(tmp_path: Path, text: str) -> str:
    with pytest.raises(DragTableError) as info:
        read_drag_table(write(tmp_path, text, name="bad.csv"))
    assert isinstance(info.value, ValueError)
    return str(info.value)


@pytest.mark.parametrize("row", ["0.5,abc", "half,0.4", "0.5", "0.5,"])
def test_drag_table_rejects_bad_rows_with_line_number(tmp_path, row):
    msg = drag_error(tmp_path, f"mach,cd\n0.0,0.5\n{row}\n1.0,0.6\n")
    assert msg.startswith("bad.csv:3:")
    assert "mach,cd" in msg


def test_drag_table_header_only_on_the_first_line(tmp_path):
    msg = drag_error(tmp_path, "0.0,0.5\nmach,cd\n1.0,0.6\n")
    assert msg.startswith("bad.csv:2:")


def test_drag_table_mach_must_increase(tmp_path):
    msg = drag_error(tmp_path, "mach,cd\n0.0,0.5\n0.5,0.4\n0.5,0.6\n")
    assert msg.startswith("bad.csv:4:")
    assert "increase" in msg


def test_drag_table_rejects_negative_cd(tmp_path):
    msg = drag_error(tmp_path, "mach,cd\n0.0,0.5\n0.5,-0.4\n")
    assert msg.startswith("bad.csv:3:")
    assert "negative" in msg


@pytest.mark.parametrize("text", ["", "mach,cd\n", "mach,cd\n0.0,0.5\n", "# c\n0.3,0.2\n"])
def test_drag_table_needs_two_rows(tmp_path, text):
    msg = drag_error(tmp_path, text)
    assert msg.startswith("bad.csv")
    assert "two rows" in msg


@pytest.mark.parametrize("row", ["0.5,nan", "nan,0.4", "0.5,inf"])
def test_drag_table_rejects_nonfinite_values(tmp_path, row):
    msg = drag_error(tmp_path, f"mach,cd\n0.0,0.5\n{row}\n1.0,0.6\n")
    assert msg.startswith("bad.csv:3:")


def test_builtin_drag_table():
    table = read_drag_table(scn.BUILTIN_DIR / "vanguard_cd.csv")
    assert table.mach[0] == 0.0
    assert table.cd[0] == 0.2847
    assert table.mach[-1] == 1.2
    assert table(0.05) == pytest.approx((0.2847 + 0.2733) / 2, rel=1e-12)
    assert table(3.0) == table.cd[-1] == 0.4100
    assert all(cd > 0 for cd in table.cd)


# --- arc-sitl motor ------------------------------------------------------------------------


def test_motor_command_prints_what_the_plant_reads(tmp_path):
    import json

    from sitl_helpers import arc_sitl

    kerberos = scn.BUILTIN_DIR / "kerberos.eng"
    png = tmp_path / "curve.png"
    r = arc_sitl("motor", str(kerberos), "--json", "--png", str(png))
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    f = json.loads(r.stdout)
    curve = read_eng(kerberos)
    assert f["total_impulse_ns"] == curve.total_impulse_ns() == pytest.approx(1324.041)
    assert f["burn_time_s"] == 3.39
    assert f["average_thrust_n"] == curve.average_thrust_n()
    assert (f["peak_thrust_n"], f["peak_time_s"]) == (452.0, 0.08)
    assert (f["propellant_kg"], f["total_kg"]) == (1.04, 1.90)
    assert f["motor_class"] == "K"  # 1,280 < 1,324 N s <= 2,560
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = arc_sitl("motor", str(scn.BUILTIN_DIR / "ksp_solid.eng")).stdout
    assert "class            S" in text and "527000 N s" in text


def test_motor_command_notes_a_written_first_point_and_refuses_a_broken_file(tmp_path):
    from sitl_helpers import arc_sitl

    r = arc_sitl("motor", str(write(tmp_path, TRAPEZOID, "old.eng")))
    assert r.returncode == 0 and "class            H" in r.stdout  # 275 N s
    assert "old.eng writes the implicit (0, 0) point" in r.stderr
    r = arc_sitl("motor", str(write(tmp_path, "T 29 100 0 0.1 0.2 X\n0.5 10\n0.4 3\n1 0\n",
                                    "bad.eng")))
    assert r.returncode == 2
    assert r.stderr.strip() == "arc-sitl: bad.eng:3: times must increase, 0.4 after 0.5"
