"""Seed 000's Falcon-style booster as a vehicle of the stack (SPEC section 7, the document's
chapters 4-5): its physics against the document's tables, the gain-scheduled LQR with its
integral state, the PID it is compared with, and the flights: the pitch bound through max-q
and the gust, the stage's gimbal limit, staging on its own channel. The same flight over every
path (three processes, a ground station, HIL) is in test_vehicles_everywhere.py and
test_state_vehicles.py."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from bridge.tools.compare import metrics
from bridge.tools.design_lqr import DesignError, design
from bridge.tools.launcher import RunOptions, run
from bridge.tools.plot import _labels
from bridge.tools.summary import FlightLog
from bridge.wire import contract as c
from bridge.wire import scenario as scn
from bridge.wire.scenario import ScenarioError
from flightsw.core import make_config
from flightsw.laws.lqr import LAW as LQR
from flightsw.laws.lqr import scheduled
from plant_server.vehicles import booster as bo
from plant_server.vehicles.booster import BoosterSample

from sitl_helpers import arc_sitl, fresh_python

STAGE1_BURN_S = 395_700.0 / (9 * 266.89)  # 164.74 s
STAGE2_BURN_S = 92_670.0 / 266.89


def _fly(tmp_path, controller=None, sets=(), name="run", **kw) -> tuple[dict, FlightLog]:
    _, out = run(RunOptions(scenario="booster", controller=controller, sets=list(sets),
                            in_process=True, plot=False, out=tmp_path / name, **kw))
    return json.loads((out / "summary.json").read_text()), FlightLog(out / "flight.mcap")


# --- the physics against the document ------------------------------------------------------------


def test_the_masses_are_the_documents_tables():
    """Tables 4-6 and 4-7: 445,052 kg + 120,322 kg + 18,400 kg = 583,774 kg at liftoff; the
    first stage's 395,700 kg of propellant gone at its burnout, then the stage itself."""
    sc = scn.load("booster")
    p = bo.VEHICLE.params(sc)
    assert bo.mass_properties(p, 0.0)["mass"] == pytest.approx(583_774.0, abs=1.0)
    just_before = bo.mass_properties(p, STAGE1_BURN_S - 1e-6)
    assert just_before["mass"] == pytest.approx(583_774.0 - 395_700.0, abs=1.0)
    after = bo.mass_properties(p, STAGE1_BURN_S + 1e-6)
    assert after["stage"] == 2 and after["mass"] == pytest.approx(120_322.0 + 18_400.0, abs=1)
    assert p["s1"]["burn_s"] == pytest.approx(STAGE1_BURN_S)
    assert p["s2"]["burn_s"] == pytest.approx(STAGE2_BURN_S)


def test_thrust_rises_from_sea_level_to_vacuum_with_ambient_pressure():
    """Eq. 5.4 with table 4-2: 845 kN per Merlin 1D at sea level, 981 kN in vacuum."""
    sc = scn.load("booster")
    p = bo.VEHICLE.params(sc)
    x = (0.0, 0.0, 0.0, 0.0, math.pi / 2, 0.0)
    sea = bo.forces(0.0, x, (0.0,), p)["thrust"]
    high = bo.forces(0.0, (0.0, 120_000.0, *x[2:]), (0.0,), p)["thrust"]
    assert sea == pytest.approx(9 * 845_000.0, rel=1e-9)
    assert high == pytest.approx(9 * 981_000.0, rel=1e-4)
    second = bo.forces(STAGE1_BURN_S + 3.0, (0.0, 120_000.0, *x[2:]), (0.0,), p)["thrust"]
    assert second == pytest.approx(981_000.0, rel=1e-4)
    coasting = bo.forces(STAGE1_BURN_S + 1.0, (0.0, 120_000.0, *x[2:]), (0.0,), p)["thrust"]
    assert coasting == 0.0


def test_the_airframe_is_unstable_and_the_centre_of_mass_follows_the_propellant():
    """The centre of pressure ahead of the centre of mass (the inverted pendulum): a positive
    angle of attack pitches the nose further up. The propellant drains from the top of its
    tank and the upper stage stays: the centre of mass rises towards the centre of pressure,
    the gimbal's arm grows and the inertia falls."""
    sc = scn.load("booster")
    p = bo.VEHICLE.params(sc)
    m0, m1 = bo.mass_properties(p, 0.0), bo.mass_properties(p, 150.0)
    assert m0["l_cp"] > 0.0 and m1["l_cp"] > 0.0
    assert m1["cm"] > m0["cm"] and m1["l_cp"] < m0["l_cp"] and m1["l_t"] > m0["l_t"]
    assert m1["inertia"] < m0["inertia"]
    still = dict(p, wind_v=[0.0] * len(p["wind_v"]), gust=0.0)
    # climbing at 400 m/s at 10 km, the nose 2 deg above the path: the moment turns it up
    x = (0.0, 10_000.0, 0.0, 400.0, math.radians(92.0), 0.0)
    f = bo.forces(60.0, x, (0.0,), still)
    assert f["alpha"] == pytest.approx(math.radians(2.0))
    assert f["moment"] > 0.0
    assert bo.pitch_model(still, 60.0, 400.0, 10_000.0)["a"] > 0.0  # unstable pole
    # and the gimbal turned positive pitches it down
    assert bo.forces(60.0, x, (0.01,), still)["moment"] < f["moment"]


# --- the compiled physics (plant_server/vehicles/_booster_kernel.py) ---------------------------


def test_the_compiled_step_is_the_generic_plants_rk4_bit_for_bit():
    """The plant's compiled RK4 step and ``StatePlant``'s Python one (``plant.rk4`` over
    ``dynamics``), each from the same state with the same gimbal commands, through the
    gust, max-q and staging: the same bits, step after step."""
    from plant_server.plant import StatePlant

    sc = scn.load("booster")
    compiled, generic = bo.VEHICLE.plant(sc), bo.VEHICLE.plant(sc)
    for t0, state in ((59.0, (3_000.0, 9_000.0, 40.0, 450.0, math.radians(91.0), 0.01)),
                      (STAGE1_BURN_S - 0.3, (60_000.0, 70_000.0, 500.0, 2_500.0, 1.5, -0.02))):
        for plant in (compiled, generic):
            plant.t_ns, plant.x = round(t0 * 1e9), state
        for i in range(40):
            command = [0.02 * math.sin(i)]
            compiled.advance(command, 4)
            StatePlant.advance(generic, command, 4)
            assert compiled.x == generic.x and compiled.t_ns == generic.t_ns
            assert compiled.actuators.position == generic.actuators.position
    assert compiled.stage() == 2


def test_the_angle_of_attack_wraps_as_math_remainder():
    import random

    from plant_server.vehicles._booster_kernel import remainder_tau

    rng = random.Random(7)
    angles = [rng.uniform(-5 * math.pi, 5 * math.pi) for _ in range(20_000)]
    angles += [k * math.pi for k in range(-5, 6)] + [-0.0, math.nextafter(math.pi, 4.0)]
    assert [remainder_tau(a) for a in angles] == [math.remainder(a, math.tau) for a in angles]


@pytest.mark.integration
def test_the_physics_run_as_python_flies_the_compiled_flight(tmp_path):
    """``NUMBA_DISABLE_JIT=1`` (the README's way to debug the physics) keeps the kernel plain
    Python even where it would be compiled: the same flight, command for command and truth for
    truth, as the compiled kernel's."""
    from plant_server.vehicles import _booster_kernel as bk

    bk.compile()
    assert bk.compiled() or os.environ.get("NUMBA_DISABLE_JIT") == "1"
    compiled = _fly(tmp_path, name="compiled", max_time=2.0)[1]
    code = ("import sys\nfrom bridge.tools import inprocess\nfrom bridge.wire import scenario\n"
            "from plant_server.vehicles import _booster_kernel as bk\n"
            "bk.COMPILE_AT_STEPS = 1  # any flight compiles: but numba is told not to\n"
            "sc = scenario.with_overrides(scenario.load('booster'), max_time_s=2.0)\n"
            "inprocess.fly(sc, sys.argv[1])\n"
            "print(bk.compiled(), type(bk.rk4_step).__name__)\n")
    out = tmp_path / "python.mcap"
    shown = fresh_python(code, str(out), env={"NUMBA_DISABLE_JIT": "1"})
    assert shown.split() == ["False", "function"]
    python = FlightLog(out)
    assert len(python.control) == len(compiled.control) == 100
    assert python.control == compiled.control and python.truth == compiled.truth


def test_the_ambient_air_is_the_isa_below_its_top_and_falls_on_smoothly_above():
    from bridge.wire.atmosphere import isa
    from plant_server.vehicles._booster_kernel import ISA_TOP_M

    for z in (-4_000.0, 0.0, 5_000.0, 11_000.0, 20_000.0, 47_000.0, 80_000.0, ISA_TOP_M):
        assert bo.ambient(z) == pytest.approx(isa(z)[1:], rel=1e-12)
    below, above = bo.ambient(ISA_TOP_M), bo.ambient(ISA_TOP_M + 1e-3)
    assert above == pytest.approx(below, rel=1e-6) and above[0] < below[0]
    assert bo.ambient(ISA_TOP_M + 20_000.0)[0] < 0.1 * below[0]


# --- the design -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def booster_design():
    return design(scn.load("booster"))


def test_every_design_point_is_stable_and_the_schedule_spans_the_flight(booster_design):
    d = booster_design
    points = d["schedule"]
    assert {p["stage"] for p in points} == {1, 2}
    assert points[0]["at"] == 0.0 and points[-1]["at"] > STAGE1_BURN_S + 2 + 0.99 * STAGE2_BURN_S
    for p in points:
        assert all(re < 0 for re, _ in p["closed_loop_poles"]), p
        assert p["limit"] == pytest.approx(math.radians(5.0 if p["stage"] == 1 else 15.0))
    # the control authority changes by more than the factor 5 the schedule is there for
    b = [abs(p["B"][1][0]) for p in points]
    assert max(b) / min(b) > 5.0
    assert d["states"] == ["pitch_rad", "pitch_rate_rad_s", "integral of pitch_rad"]


def test_the_comparison_pid_is_the_lqr_at_max_q(booster_design):
    """The document's PID has no gains: the scenario's are the LQI's at the design point
    nearest max-q (66 s), as a PID, fixed for the whole flight."""
    sc = scn.load("booster")
    at_max_q = min(booster_design["schedule"], key=lambda p: abs(p["at"] - 60.0))
    want = at_max_q["equivalent_pid"]
    pid = sc.controllers["pid"]
    assert pid.sign == -1  # the LQI's gains are negative: the gimbal pitches the nose down
    assert (-pid.kp, -pid.ki, -pid.kd) == pytest.approx((want["kp"], want["ki"], want["kd"]),
                                                        rel=1e-3)


def test_a_pid_pole_is_refused_for_a_design_with_an_integral_state():
    with pytest.raises(DesignError, match="integral state already places"):
        design(scn.load("booster"), pid_pole=1.0)


def test_the_schedule_interpolates_between_points_and_holds_beyond_them():
    cfg = make_config(scn.load("booster"))
    ones = [p for p in cfg.points if p[0] == 1.0]
    lo, hi = ones[3], ones[4]
    mid, _ = scheduled(cfg.points, 1.0, 0.5 * (lo[1] + hi[1]))
    assert mid[0] == pytest.approx(tuple(0.5 * (a + b) for a, b in zip(lo[4][0], hi[4][0],
                                                                       strict=True)))
    assert scheduled(cfg.points, 1.0, -5.0)[0] == ones[0][4]
    assert scheduled(cfg.points, 1.0, 1e4)[0] == ones[-1][4]
    twos = [p for p in cfg.points if p[0] == 2.0]
    k2, limits2 = scheduled(cfg.points, 2.0, twos[0][1])
    assert k2 == twos[0][4] and limits2 == (pytest.approx(math.radians(15.0)),)


def _sample(t_s: float, stage: int, pitch: float, rate: float, seq: int) -> BoosterSample:
    return BoosterSample(seq=seq, t_ns=round(t_s * 1e9), pitch_rad=pitch,
                         pitch_rate_rad_s=rate, met_s=t_s, stage=float(stage))


def test_staging_is_bumpless():
    """At the stage change the gains jump from the first stage's last design to the second's
    first; the bias takes the jump up, so the command does not move with it."""
    cfg = make_config(scn.load("booster"))
    ref = math.pi / 2
    state = LQR.initial_state(cfg)
    dt = 0.02
    t1 = max(p[1] for p in cfg.points if p[0] == 1.0)
    pitch, rate = ref + 0.01, 0.01  # off the reference, so a gain jump would show
    state, u_before, _ = LQR.step(cfg, state, _sample(t1, 1, pitch, rate, 0),
                                  (pitch, rate), dt)
    k_before = state.k_now
    state, u_after, _ = LQR.step(cfg, state, _sample(t1 + dt, 2, pitch, rate, 1),
                                 (pitch, rate), dt)
    assert state.k_now != k_before
    jump_without_bias = sum(abs(a - b) * e for a, b, e in zip(
        state.k_now[0], k_before[0], (0.01, 0.01, 0.0), strict=True))
    assert jump_without_bias > 5e-3  # what an unprotected change would kick [rad]
    # what is left is the integral's growth over one step: the new gains on the integral
    # states times what the errors added to them (the bias was zero before the change)
    n = len(cfg.x_op)
    growth = -sum(k * (state.x_est[i] - state.ref[i]) * dt
                  for k, i in zip(state.k_now[0][n:], cfg.integral_index, strict=True))
    assert growth != 0.0
    assert u_after[0] - u_before[0] == pytest.approx(growth, rel=1e-9, abs=1e-15)
    # and the bias fades: the command converges to the second stage's own law
    for i in range(2, 400):
        state, u, _ = LQR.step(cfg, state, _sample(t1 + i * dt, 2, ref, 0.0, i), (ref, 0.0),
                               dt)
    assert abs(state.bias[0]) < 1e-6


def test_a_malformed_schedule_names_the_field():
    with pytest.raises(ScenarioError, match=r"\[controller\] schedule: must be a field"):
        scn.load("booster", ["controller.schedule='mach'"])
    with pytest.raises(ScenarioError, match=r"\[controller\] q: .*integral \(pitch_rad\): 3"):
        scn.load("booster", ["controller.q=[10.0, 1.0]"])
    with pytest.raises(ScenarioError, match=r"\[controller\] integral: 'yaw_rad' is not"):
        scn.load("booster", ["controller.integral=['yaw_rad']"])


# --- the flights ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """The whole flight, both stages, with the scheduled LQR and with the fixed PID."""
    tmp = tmp_path_factory.mktemp("booster")
    return {name: _fly(tmp, controller, name=name) for name, controller in
            (("lqr", None), ("pid", "pid"))}


def test_pitch_is_held_through_max_q_and_the_gust(flights):
    """The bound the README states: within 0.05 deg of vertical on either stage, max-q
    (30 kPa at 66 s) and the 10 m/s gust at 60 s included; the gimbal well inside 5 deg."""
    s, flight = flights["lqr"]
    assert s["end_reason"] == "burnout"
    assert 25_000.0 < s["max_qbar_pa"] < 35_000.0 and 55.0 < s["max_qbar_time_s"] < 75.0
    for k in ("1", "2"):
        assert s["stages"][k]["max_abs_attitude_error_deg"] < 0.05
    assert s["stages"]["1"]["max_abs_gimbal_deg"] < 1.0
    # the error's peak is the gust's, in the first stage's window of max-q
    burning = [r for r in flight.truth if r.thrust_n > 0 and r.stage == 1]
    worst = max(burning, key=lambda r: abs(r.pitch_rad - math.pi / 2))
    assert 55.0 < worst.t_ns * 1e-9 < 75.0


def test_summary_has_each_stage(flights):
    s, _ = flights["lqr"]
    st = s["stages"]
    assert set(st) == {"1", "2"}
    assert st["1"]["burnout_s"] == pytest.approx(STAGE1_BURN_S, abs=0.03)
    assert st["2"]["burnout_s"] == pytest.approx(STAGE1_BURN_S + 2.0 + STAGE2_BURN_S, abs=0.03)
    for k in st:
        assert set(st[k]) == {"max_abs_gimbal_deg", "max_abs_attitude_error_deg", "burnout_s"}


def test_staging_is_an_event_on_its_own_channel_and_marked_in_the_plot(flights):
    _, flight = flights["lqr"]
    events = [(e.kind, e.detail, round(e.t_ns * 1e-9, 2)) for e in
              flight.of(c.KEY_PLANT_EVENT)]
    t1 = STAGE1_BURN_S  # to the physics step (5 ms)
    assert [k for k, _, _ in events][:3] == ["burnout", "staging", "ignition"]
    assert events[1][2] == pytest.approx(t1, abs=0.01)
    assert events[2][2] == pytest.approx(t1 + 2.0, abs=0.01)
    marks = [(e.t_ns * 1e-9, e.kind, "-.", "g") for e in flight.of(c.KEY_PLANT_EVENT)]
    labels = [text for _, text, _ in _labels(marks)]
    assert labels[:2] == ["burnout, staging", "ignition"]


def test_the_fixed_pid_holds_the_first_stage_but_works_the_gimbal_harder(flights):
    """Compared on the same flight: the PID differentiates the pitch it measures, where the
    LQR has the rate gyro, so its gimbal works several times as hard for no better
    attitude; both hold the bound."""
    lqr, _ = metrics(flights["lqr"][1].path)
    pid, _ = metrics(flights["pid"][1].path)
    assert pid["stage1_max_abs_attitude_error_deg"] < 0.05
    assert lqr["stage1_max_abs_attitude_error_deg"] <= \
        pid["stage1_max_abs_attitude_error_deg"] * 1.05
    assert pid["rms_gimbal"] > 2.0 * lqr["rms_gimbal"]
    assert pid["saturated_fraction"] == lqr["saturated_fraction"] == 0.0


def test_the_gimbal_never_goes_past_the_stages_limit(tmp_path):
    """A PID that asks for 17 deg to tilt the vehicle to 57 deg: the gimbal stops at 5 deg
    on the first stage and at 15 deg on the second (the stages shortened to keep it quick)."""
    sets = ["stage1.propellant_kg=20000.0", "stage2.propellant_kg=2000.0",
            "controllers.pid.reference=1.0", "controllers.pid.limit=0.3",
            "controllers.pid.kp=20.0", "controllers.pid.ki=0.0"]
    s, flight = _fly(tmp_path, "pid", sets)
    assert s["end_reason"] == "burnout"
    for k, lim in (("1", 5.0), ("2", 15.0)):
        assert s["stages"][k]["max_abs_gimbal_deg"] == pytest.approx(lim, abs=1e-6)
    law = flight.scenario.law_for("pid")
    assert max(abs(law.commands_of(r)[0]) for r in flight.control) == pytest.approx(0.3)


def test_staging_ends_the_flight_when_asked(tmp_path):
    s, flight = _fly(tmp_path, sets=["stage1.propellant_kg=20000.0"], until="staging")
    assert s["end_reason"] == "staging"
    assert set(s["stages"]) == {"1"}  # the instant of separation is not a stage flown
    assert s["stages"]["1"]["burnout_s"] == pytest.approx(20_000.0 / (9 * 266.89), abs=0.03)


def test_compare_flies_the_study_from_the_command_line(tmp_path):
    """``arc-sitl compare --scenario booster --json`` on shortened stages: both controllers,
    the stage figures among the study's."""
    sc_sets = ["--set", "stage1.propellant_kg=20000.0", "--set", "stage2.propellant_kg=2000.0"]
    proc = arc_sitl("compare", "--scenario", "booster", "--json", "--out", str(tmp_path),
                    *sc_sets)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert set(r) == {"lqr", "pid"}
    for figs in r.values():
        assert figs["stage1_max_abs_gimbal_deg"] < 5.0 and "stage2_burnout_s" in figs
    assert np.isfinite([v for figs in r.values() for v in figs.values()]).all()


# --- a pitch programme ------------------------------------------------------------------------


def test_a_programme_is_linear_between_its_points_and_its_rate_steps_at_them():
    from bridge.wire.vehicle import reference_at

    sc = scn.load("booster", ["reference.programme_met_s=[0.0, 10.0, 60.0]",
                              "reference.programme_pitch_deg=[90.0, 90.0, 65.0]"])
    pts = bo.VEHICLE.reference_points(sc)
    slope = math.radians(-25.0) / 50.0
    assert reference_at(pts, -1.0) == (math.pi / 2, 0.0)
    assert reference_at(pts, 5.0) == (math.pi / 2, 0.0)
    assert reference_at(pts, 10.0) == pytest.approx((math.pi / 2, slope))  # the step
    assert reference_at(pts, 35.0) == pytest.approx((math.radians(77.5), slope))
    assert reference_at(pts, 100.0) == pytest.approx((math.radians(65.0), 0.0))
    assert bo.VEHICLE.reference_points(scn.load("booster")) == ()


@pytest.mark.parametrize(("item", "named"), [
    ("reference.programme_met_s=[0.0, 10.0]", r"\[reference\] programme_met_s: one pitch"),
    ("reference.programme_met_s=[0.0]", r"\[reference\] programme_met_s: one pitch"),
    ("controller.reference_over='t_s'", r"\[controller\] reference_over: must be a field"),
])
def test_a_malformed_programme_names_the_field(item, named):
    with pytest.raises(ScenarioError, match=named):
        scn.load("booster", [item])


@pytest.mark.parametrize("controller", ["lqr", "pid"])
def test_both_controllers_fly_a_pitch_programme(tmp_path, controller):
    """A steep pitch-over in the first 30 s, 90 to 60 deg at 2 deg/s: the pitch follows
    within 0.1 deg on the ramp and 1 deg where the rate steps, and the reference each step
    recorded is the programme's at the sample's mission time."""
    from bridge.wire.vehicle import reference_at

    sets = ["reference.programme_met_s=[0.0, 5.0, 20.0]",
            "reference.programme_pitch_deg=[90.0, 90.0, 60.0]"]
    s, flight = _fly(tmp_path, controller, sets, max_time=30.0)
    pts = bo.VEHICLE.reference_points(flight.scenario)
    err = [(r.t_ns * 1e-9, abs(r.pitch_rad - reference_at(pts, r.t_ns * 1e-9)[0]))
           for r in flight.truth]
    assert s["stages"]["1"]["max_abs_attitude_error_deg"] < 1.0
    assert math.degrees(max(e for t, e in err if 9.0 < t < 20.0)) < 0.1
    assert math.degrees(max(e for t, e in err if t > 25.0)) < 0.1
    for r in flight.control[::25]:
        want = reference_at(pts, r.t_ns * 1e-9)[0]
        got = r.reference[0] if isinstance(r.reference, tuple) else r.reference
        assert got == pytest.approx(want, abs=1e-9)
