"""Seed 000's pendulum family as vehicles of the stack: the designs the document prints, the
findings it reports, and the same flights over every path (in process, three processes,
replay). SPEC section 7; docs/vehicles.md."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bridge.tools.compare import compare
from bridge.tools.design_lqr import DesignError, design
from bridge.tools.launcher import RunOptions, run
from bridge.tools.summary import FlightLog
from bridge.wire import scenario as scn
from bridge.wire.scenario import ScenarioError
from flightsw.core import control_step, initial_state, make_config
from flightsw.params import ParamServer, apply, table
from plant_server.vehicles.cart_pendulum import CartSample

from sitl_helpers import arc_sitl, free_port_pair


def _fly(tmp_path, scenario: str, controller: str | None = None, sets=(), name="run",
         **kw) -> FlightLog:
    _, out = run(RunOptions(scenario=scenario, controller=controller, sets=list(sets),
                            in_process=kw.pop("in_process", True), plot=False,
                            out=tmp_path / name, **kw))
    return FlightLog(out / "flight.mcap")


# --- the designs the document prints ------------------------------------------------------------


def test_the_pendulums_lqr_is_the_documents():
    """Appendix A: K = lqr(A, B, diag(2000, 22), 0.22) = [105.66, 17.64], on our own
    linearisation of the nonlinear pendulum and on the printed matrices alike."""
    for paper in (False, True):
        d = design(scn.load("pendulum"), paper_model=paper)
        assert d["K"][0] == pytest.approx([105.66, 17.64], abs=0.005)
        assert np.array(d["A"]) == pytest.approx(np.array([[0.0, 1.0], [9.81, 0.0]]),
                                                 abs=1e-6)
        assert d["controllable"] and d["observable"]
        assert all(re < 0 for re, _ in d["closed_loop_poles"])


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("scenario", ["pendulum", "cart-pendulum", "booster"])
def test_the_flight_softwares_riccati_solution_is_python_controls(scenario, discrete):
    """``gains`` solves the Riccati equations with scipy (fast enough to design again in
    flight); its K and poles are python-control's lqr / dlqr on the same model."""
    import control

    from flightsw.laws.lqr import augmented, gains, linear_model

    sc = scn.load(scenario)
    c = sc.controller
    model = sc.vehicle_spec.model(sc)
    a, b = linear_model(model)
    integral = tuple(model.states.index(s) for s in c.integral)
    dt = sc.timing.control_period_ns * 1e-9
    k, poles, ad, bd = gains(a, b, c.q, c.r, discrete, dt, integral)
    aa, ba = augmented(a, b, integral)
    if discrete:
        sysd = control.c2d(control.ss(aa, ba, np.eye(len(aa)), 0), dt, "zoh")
        k_ref, _, poles_ref = control.dlqr(sysd.A, sysd.B, np.diag(c.q), np.diag(c.r))
    else:
        k_ref, _, poles_ref = control.lqr(aa, ba, np.diag(c.q), np.diag(c.r))
    assert k == pytest.approx(np.asarray(k_ref), rel=1e-7)
    assert sorted(poles, key=lambda p: (p.real, p.imag)) == pytest.approx(
        sorted(poles_ref, key=lambda p: (p.real, p.imag)), rel=1e-7)
    plant = control.c2d(control.ss(a, b, np.eye(len(a)), 0), dt, "zoh")
    assert ad == pytest.approx(plant.A, rel=1e-9) and bd == pytest.approx(plant.B, rel=1e-9)


def test_the_cart_linearisation_differs_from_the_printed_model_as_the_spec_says():
    """The printed last row has (m + M) g / (m L) and -1/(m L); the appendix's own nonlinear
    model gives M L there (SPEC section 7)."""
    sc = scn.load("cart-pendulum")
    m, M, L, g = 2.0, 5.0, 3.0, 9.81
    ours, paper = design(sc), design(sc, paper_model=True)
    assert ours["A"][3][2] == pytest.approx((m + M) * g / (M * L), rel=1e-6)
    assert ours["B"][3][0] == pytest.approx(-1 / (M * L), rel=1e-6)
    assert paper["A"][3][2] == pytest.approx((m + M) * g / (m * L), rel=1e-12)
    assert paper["B"][3][0] == pytest.approx(-1 / (m * L), rel=1e-12)
    assert ours["K"][0] != pytest.approx(paper["K"][0], rel=1e-3)


def test_the_first_parameter_set_has_the_printed_eigenvalues_and_rank():
    """M = 3, m = 1, L = 1: eig(A) = 0, 0, +-6.2642 and rank(ctrb(A, B)) = 4, printed."""
    d = design(scn.load("cart-pendulum-light"), paper_model=True)
    eig = sorted(np.linalg.eigvals(np.array(d["A"])).real)
    assert eig == pytest.approx([-6.2642, 0.0, 0.0, 6.2642], abs=1e-4)
    assert d["controllability_rank"] == 4


def test_observability_from_the_angle_alone_is_rank_2_and_from_the_cart_position_4():
    """Eqs. 3.48-3.53: C = [0 0 1 0] is not observable, C = [1 0 0 0] is."""
    sc = scn.load("cart-pendulum")
    angle = design(sc, measure=["theta_rad"])
    cart = design(sc, measure=["x_m"])
    assert (angle["observable"], angle["observability_rank"]) == (False, 2)
    assert (cart["observable"], cart["observability_rank"]) == (True, 4)


def test_an_estimator_on_the_angle_alone_is_refused_with_its_rank(tmp_path):
    sc = scn.load("cart-pendulum", ["controllers.lqg.measure=['theta_rad']"])
    with pytest.raises(DesignError, match="rank 2 of 4"):
        design(sc, "lqg")
    with pytest.raises(ValueError, match="rank 2 of 4"):
        make_config(sc, "lqg")  # the flight software refuses it too
    proc = arc_sitl("design", "lqr", "--scenario", "cart-pendulum", "--controller", "lqg",
                    "--measure", "theta_rad")
    assert proc.returncode == 2 and "rank 2 of 4" in proc.stderr


def test_the_pendulum_pid_is_placed_on_the_lqrs_poles():
    """The document gives its PID no gains: the scenario's are the PID whose closed loop on
    the linear pendulum has the LQR's two poles and a real one at -2 rad/s."""
    sc = scn.load("pendulum")
    d = design(sc, pid_pole=2.0)
    pid = sc.controllers["pid"]
    assert (pid.kp, pid.ki, pid.kd) == pytest.approx(
        (d["pid_matching"]["kp"], d["pid_matching"]["ki"], d["pid_matching"]["kd"]),
        abs=5e-4)
    import control

    a, b = np.array(d["A"]), np.array(d["B"])
    plant = control.ss2tf(control.ss(a, b, [[1.0, 0.0]], [[0.0]]))
    closed = control.feedback(control.tf([pid.kd, pid.kp, pid.ki], [1.0, 0.0]) * plant, 1)
    want = [complex(re, im) for re, im in d["closed_loop_poles"]] + [-2.0]
    assert sorted(closed.poles(), key=lambda p: (p.real, p.imag)) == pytest.approx(
        sorted(want, key=lambda p: (p.real, p.imag)), abs=1e-3)


# --- what the document found ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def cart_study(tmp_path_factory):
    return compare("cart-pendulum", tmp_path_factory.mktemp("cart"))


def test_the_nonlinear_cart_reaches_its_target_within_30_s(cart_study):
    """From x0 = [0, 0, +-0.1, 0], |x - 1| < 0.02 m and |theta| < 0.01 rad by 30 s, with the
    full state and with the cart's position alone."""
    for r in cart_study.values():
        assert abs(r["x_m_final_error"]) < 0.02
        assert abs(r["theta_rad_final"]) < 0.01
        assert r["settling_time_s"] < 30.0


def test_from_minus_0_1_the_cart_first_runs_the_wrong_way_and_from_plus_0_1_it_overshoots(
        cart_study):
    plus, minus = cart_study["lqr +0.1 rad"], cart_study["lqr -0.1 rad"]
    assert minus["x_m_min"] < -0.5  # non-minimum phase: it backs away first
    assert plus["x_m_min"] >= -1e-3
    assert plus["x_m_max"] > 1.3  # overshoots its target "by far"
    assert minus["x_m_max"] < plus["x_m_max"]


def test_the_lqg_flies_from_the_cart_position_alone(cart_study):
    lqg = cart_study["lqg +0.1 rad"]
    assert lqg["saturated_fraction"] == 0.0
    assert abs(lqg["x_m_final_error"]) < 0.02 and abs(lqg["theta_rad_final"]) < 0.01


def test_the_pid_overshoots_the_disturbance_where_the_lqr_does_not(tmp_path):
    """Ch. 2: against the torque pulse the PID (integral and derivative) removes the
    deviation the LQR holds while the pulse lasts, and overshoots by a good margin after
    it; the LQR comes back without overshoot."""
    r = compare("pendulum", tmp_path)
    lqr, pid = r["lqr"], r["pid"]
    assert pid["theta_rad_peak_abs_error"] < lqr["theta_rad_peak_abs_error"]
    assert pid["theta_rad_reverse_overshoot_pct"] > 30.0
    assert lqr["theta_rad_reverse_overshoot_pct"] < 5.0
    assert lqr["saturated_fraction"] == pid["saturated_fraction"] == 0.0


# --- the same flight on every path ----------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.parametrize(("scenario", "controller"), [("pendulum", "pid"),
                                                      ("cart-pendulum", "lqg"),
                                                      ("booster", "lqr"), ("booster", "pid"),
                                                      ("tpvtol", "sliding-mode-slow-x")])
def test_three_processes_command_what_one_process_does_and_replay_agrees(
        tmp_path, scenario, controller):
    one = _fly(tmp_path, scenario, controller, name="one", max_time=4.0)
    three = _fly(tmp_path, scenario, controller, name="three", in_process=False,
                 max_time=4.0, port=free_port_pair())
    law = one.scenario.law_for(controller)
    assert [law.commands_of(r) for r in three.control] == \
        [law.commands_of(r) for r in one.control]
    steps = 4 * one.scenario.timing.control_rate_hz
    assert len(three.control) == steps
    proc = arc_sitl("replay", str(three.path), "--verify")
    assert proc.returncode == 0 and f"identical: {steps} control steps" in proc.stdout


def test_summary_has_each_state_and_the_settling_time(tmp_path):
    s = json.loads((_fly(tmp_path, "pendulum").path.parent / "summary.json").read_text())
    assert s["vehicle"] == "pendulum"
    assert set(s["states"]) == {"theta_rad", "omega_rad_s"}
    assert s["states"]["theta_rad"]["max"] > 0.03  # the pulse pushes it over
    assert 1.5 < s["settling_time_s"] < 3.0  # the pulse ends at 1.5 s


def test_set_overrides_any_value_of_any_vehicle(tmp_path):
    neg = _fly(tmp_path, "cart-pendulum", sets=["initial.theta_rad=-0.1"], max_time=2.0)
    assert neg.truth[0].theta_rad == -0.1
    assert neg.scenario.initial.theta_rad == -0.1  # the log carries the flown scenario
    van = scn.load("vanguard", ["roll.misalignment=2e-5", "controller.preset=pi-ksp"])
    assert (van.roll.misalignment, van.controller.preset) == (2e-5, "pi-ksp")


@pytest.mark.parametrize(("item", "named"), [
    ("initial.thetta_rad=1", "no field 'thetta_rad' in [initial]"),
    ("initial.theta_rad=[1, 2]", "[initial] theta_rad: expected a number"),
    ("cart.length_m=-3.0", "[cart] length_m: must be positive"),
    ("nosuch.x=1", "no field 'nosuch' in the scenario"),
])
def test_a_bad_set_names_what_is_wrong_before_anything_flies(item, named):
    with pytest.raises(ScenarioError) as info:
        scn.load("cart-pendulum", [item])
    assert named in str(info.value)


@pytest.mark.parametrize(("section", "line", "named"), [
    ("pendulum", "mass_kg = 1.0", "[pendulum] missing field 'mass_kg'"),
    ("pendulum", "length_m = -1.0", "[pendulum] length_m: must be positive"),
    ("controller", "q = [2000.0, -22.0]", "[controller] q: Q must be positive semi-definite"),
    ("controller", "r = [0.0]", "[controller] r: R must be positive definite"),
])
def test_a_bad_vehicle_section_is_refused_naming_the_field(tmp_path, section, line, named):
    text = scn.resolve("pendulum").read_text()
    key = line.split(" =")[0]
    lines, current, out = text.splitlines(), None, []
    for ln in lines:
        if ln.startswith("["):
            current = ln.strip().split("]")[0][1:]
        if current == section and ln.split("=")[0].strip() == key:
            if "missing" not in named:
                out.append(line)
            continue
        out.append(ln)
    path = tmp_path / "broken.toml"
    path.write_text("\n".join(out) + "\n")
    with pytest.raises(ScenarioError) as info:
        scn.load(str(path))
    assert named in str(info.value)


# --- the law's parameters, as a ground station sets them ---------------------------------------


def _cart_sample(seq: int, x: float = 0.0, theta: float = 0.05) -> CartSample:
    return CartSample(seq=seq, t_ns=seq * 10_000_000, x_m=x, v_m_s=0.0, theta_rad=theta,
                      omega_rad_s=0.0)


def test_a_weight_set_designs_k_again_without_a_kick():
    cfg = make_config(scn.load("cart-pendulum"))
    state = initial_state(cfg)
    for k in range(5):
        state, (u_before,), _, _ = control_step(cfg, state, _cart_sample(k))
    names = [p.name for p in table(cfg)]
    assert {"LQ_Q1", "LQ_Q4", "LQ_R1", "LQ_K1_3", "LQ_STALE_PER"} <= set(names)
    new_cfg, new_state = apply(cfg, state, "LQ_Q4", 100.0)
    assert new_cfg.k != cfg.k and new_cfg.q[3] == 100.0
    # the same sample on both sides of the change: the new K would move the command a lot,
    # the bias keeps it where it was and fades
    s = _cart_sample(5)
    _, (u_kept,), _, _ = control_step(new_cfg, new_state, s)
    _, (u_old,), _, _ = control_step(cfg, state, s)
    _, (u_naive,), _, _ = control_step(new_cfg, state, s)
    assert abs(u_kept - u_old) < 0.02 * abs(u_naive - u_old)
    assert abs(u_naive - u_old) > 1.0


def test_the_gains_are_read_only_and_every_name_fits_mavlink():
    from bridge.wire.mavlink import Encoder

    cfg = make_config(scn.load("cart-pendulum"))
    params = table(cfg)
    assert all(len(p.name) <= 16 for p in params)
    k = next(p for p in params if p.name == "LQ_K1_3")
    assert k.get(cfg, initial_state(cfg)) == cfg.k[0][2] and k.read_only
    from flightsw.params import refusal

    assert refusal(k, cfg, 1.0)[0] == "LQ_K1_3 is read-only"
    server = ParamServer(cfg, Encoder())
    assert len(server.params) == len(params)


def test_a_non_finite_sample_never_reaches_the_drive():
    cfg = make_config(scn.load("cart-pendulum"))
    state = initial_state(cfg)
    state, _, _, _ = control_step(cfg, state, _cart_sample(0))
    state, out, info, status = control_step(cfg, state, _cart_sample(1, theta=math.nan))
    assert out == (0.0,) and info.failsafe == "theta_rad not finite"
    assert status == "FAILSAFE theta_rad not finite: outputs neutral"


@pytest.mark.parametrize("theta0", [0.3, 2.0])
def test_the_unforced_cart_conserves_its_energy(theta0):
    """With no force and no damping the appendix's equations conserve
    E = (M + m) v^2 / 2 + m L v omega cos(theta) + m L^2 omega^2 / 2 + m g L cos(theta):
    a check of the nonlinear terms the linearisation cannot see."""
    from plant_server.plant import rk4
    from plant_server.vehicles.cart_pendulum import VEHICLE

    sc = scn.load("cart-pendulum")
    p = VEHICLE.design_params(sc)
    m, M, L, g = p["m"], p["M"], p["L"], p["g"]

    def energy(x):
        _, v, th, om = x
        return ((M + m) * v * v / 2 + m * L * v * om * math.cos(th)
                + m * L * L * om * om / 2 + m * g * L * math.cos(th))

    x = (0.0, 0.3, theta0, -0.5)
    e0 = energy(x)
    for k in range(4000):
        x = rk4(VEHICLE.f, k * 1e-3, x, (0.0,), p, 1e-3)
    assert energy(x) == pytest.approx(e0, rel=1e-6)
    assert abs(x[2] - theta0) > 0.1  # it did swing


def test_the_unforced_pendulum_conserves_its_energy():
    from plant_server.plant import rk4
    from plant_server.vehicles.pendulum import VEHICLE

    p = VEHICLE.design_params(scn.load("pendulum"))

    def energy(x):
        return 0.5 * p["m"] * p["L"] ** 2 * x[1] ** 2 + p["m"] * p["g"] * p["L"] * math.cos(x[0])

    x = (2.5, 0.0)
    for k in range(3000):
        x = rk4(VEHICLE.f, k * 1e-3, x, (0.0,), p, 1e-3)
    assert energy(x) == pytest.approx(energy((2.5, 0.0)), rel=1e-6)
