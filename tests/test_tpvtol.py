"""Seed 003's tPVTOL as a vehicle of the stack: its equations derived again and held against
the document's, the linear family's discretisation against scipy's and python-control's,
and what the three controller families do in our SITL, where the document's findings hold
and where they do not (SPEC section 8; docs/vehicles.md, "The tPVTOL")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.tools.compare import compare
from bridge.tools.launcher import RunOptions, run
from bridge.tools.summary import FlightLog
from bridge.wire import scenario as scn
from bridge.wire.scenario import ScenarioError
from flightsw.core import control_step, initial_state, make_config
from flightsw.laws import tpvtol_linear as lin
from flightsw.params import apply, refusal, table
from plant_server.vehicles import tpvtol as tp

# --- the equations of motion ------------------------------------------------------------------


@pytest.fixture(scope="module")
def lagrange():
    """The tPVTOL's equations by Lagrange's method on the document's energies (eqs. 4-6):
    ``K_B = m_B |v_B|^2 / 2 + I_CMB theta_B'^2 / 2``, ``K_C = m_C |v_C|^2 / 2 +
    I_C theta_C'^2 / 2``, ``U = g (m_B z_B + m_C z_C)``, in the document's final coordinates
    ``q = [x_C, z_C, theta_B, theta_C]`` (eq. 11) with the body where eq. 2 puts it; the
    thrust acts at the body's centre of mass along its z axis, tau_B - tau_CB on the body and
    tau_CB on the camera. Returns the numeric mass matrix and forcing (``M q'' = F``)."""
    import sympy as sp
    from sympy.physics.mechanics import LagrangesMethod, Point, ReferenceFrame, dynamicsymbols

    m_b, m_c, i_b, i_c, l12, l2, g = sp.symbols("m_B m_C I_CMB I_C l_12 l_2 g", positive=True)
    f, tau_b, tau_cb = sp.symbols("f tau_B tau_CB")
    q = dynamicsymbols("x_C z_C theta_B theta_C")
    x_c, z_c, th_b, th_c = q
    n = ReferenceFrame("N")  # x forward, z up; an angle about +y turns +x toward -z
    body = n.orientnew("B", "Axis", (th_b, n.y))
    camera = n.orientnew("C", "Axis", (th_c, n.y))
    origin = Point("O")
    origin.set_vel(n, 0)
    cam = origin.locatenew("P_C", x_c * n.x + z_c * n.z)
    joint = cam.locatenew("J", -l2 * camera.x)
    cm_b = joint.locatenew("P_B", l12 * body.z)
    v_b, v_c = cm_b.pos_from(origin).dt(n), cam.pos_from(origin).dt(n)
    t = dynamicsymbols._t
    k_b = m_b * v_b.dot(v_b) / 2 + i_b * sp.diff(th_b, t) ** 2 / 2  # eq. 4
    k_c = m_c * v_c.dot(v_c) / 2 + i_c * sp.diff(th_c, t) ** 2 / 2  # eq. 5
    u = g * (m_b * cm_b.pos_from(origin).dot(n.z) + m_c * z_c)  # eq. 6
    forces = [(cm_b, f * body.z), (body, (tau_b - tau_cb) * n.y), (camera, tau_cb * n.y)]
    lm = LagrangesMethod(k_b + k_c - u, q, forcelist=forces, frame=n)
    lm.form_lagranges_equations()
    qd = [sp.diff(v, t) for v in q]
    state = sp.symbols("xc zc thb thc vxc vzc wb wc")
    subs = dict(zip(qd, state[4:], strict=True)) | dict(zip(q, state[:4], strict=True))
    args = (*state, f, tau_b, tau_cb, m_b, m_c, i_b, i_c, l12, l2, g)
    mass = sp.lambdify(args, lm.mass_matrix.subs(subs), "numpy")
    forcing = sp.lambdify(args, lm.forcing.subs(subs), "numpy")
    return mass, forcing


def _random_states(n: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = (rng.uniform(-1, 1), rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3),
             rng.uniform(-5, 5), rng.uniform(-2, 2), rng.uniform(-5, 5), rng.uniform(-2, 2))
        u = (rng.uniform(0, 26), rng.uniform(0, 26), rng.uniform(-1.5, 1.5))
        yield x, u


def _derived(lagrange, x, u, p, b):
    """(x_C'', z_C'', theta_B'', theta_C'') of the derived equations."""
    mass, forcing = lagrange
    f, tau_b = u[0] + u[1], (u[1] - u[0]) * p["l"]
    q = (x[4], x[6], x[0], x[2], x[5], x[7], x[1], x[3])
    args = (*q, f, tau_b, u[2], b.body_mass_kg, b.camera_mass_kg, b.body_inertia_kg_m2,
            b.camera_inertia_kg_m2, b.l12_m, b.l2_m, b.gravity_m_s2)
    return np.linalg.solve(np.array(mass(*args), float), np.array(forcing(*args), float).ravel())


def test_the_plant_flies_the_equations_lagrange_gives(lagrange):
    b = scn.load("tpvtol").tpvtol
    p = tp.body_params(b)
    for x, u in _random_states(25):
        xdd, zdd, bdd, cdd = _derived(lagrange, x, u, p, b)
        assert tp.accelerations(x, u, p) == pytest.approx((bdd, cdd, xdd, zdd), rel=1e-9,
                                                          abs=1e-9)


def test_the_documents_equations_hold_but_for_three_terms_of_the_camera_joint(lagrange):
    """Eq. 13 (both) and eq. 14's first line are what Lagrange gives; eq. 14's second line
    differs by a2's sign of mu l2^2, the sign of its theta_B'^2 term and the thrust missing
    from its a4 term: with those three put right it holds too (docs/vehicles.md, "Its
    equations, and where the document's differ")."""
    b = scn.load("tpvtol").tpvtol
    p = tp.body_params(b)
    m, m_b, l12, l2, g = p["m"], p["m_b"], p["l12"], p["l2"], p["g"]
    mu = m_b * b.camera_mass_kg / m
    a1, a3, a4 = p["a1"], p["a3"], p["a4"]
    a2_printed = b.camera_inertia_kg_m2 - mu * l2 * l2
    for x, u in _random_states(25, seed=4):
        xdd, zdd, bdd, cdd = _derived(lagrange, x, u, p, b)
        th_b, w_b, th_c, w_c = x[:4]
        f, tau_b, tau_cb = u[0] + u[1], (u[1] - u[0]) * p["l"], u[2]
        sb, cb, sc, cc = math.sin(th_b), math.cos(th_b), math.sin(th_c), math.cos(th_c)
        s, c = math.sin(th_c - th_b), math.cos(th_c - th_b)
        eq13x = f * sb - (m * xdd + m_b * (l12 * (cb * bdd - sb * w_b ** 2)
                                           + l2 * (sc * cdd + cc * w_c ** 2)))
        eq13z = f * cb - (m * (zdd + g) - m_b * l12 * (sb * bdd + cb * w_b ** 2)
                          + m_b * l2 * (cc * cdd - sc * w_c ** 2))
        eq14b = tau_b - (tau_cb + a1 * bdd + a3 * (s * cdd + c * w_c ** 2))
        eq14c = tau_cb - (a2_printed * cdd + a3 * (s * bdd + c * w_b ** 2) - a4 * c)
        assert (eq13x, eq13z, eq14b) == pytest.approx((0, 0, 0), abs=1e-9)
        slips = (2 * mu * l2 * l2 * cdd, -2 * a3 * c * w_b ** 2, a4 * c * (1 - f))
        assert eq14c == pytest.approx(sum(slips), abs=1e-9)
        assert all(abs(v) > 1e-6 for v in slips)  # each of the three is a difference
        corrected = tau_cb - (p["a2"] * cdd + a3 * (s * bdd - c * w_b ** 2) - a4 * f * c)
        assert corrected == pytest.approx(0, abs=1e-9)


def test_the_unforced_vehicle_conserves_its_energy():
    """No thrust, no torques: K + U of eqs. 4-6 stay what they were while it tumbles."""
    from plant_server.plant import rk4

    p = tp.body_params(scn.load("tpvtol").tpvtol)
    b = scn.load("tpvtol").tpvtol

    def energy(x):
        th_b, w_b, th_c, w_c, _, vx, zc, vz = x
        vbx = vx + p["l12"] * math.cos(th_b) * w_b + p["l2"] * math.sin(th_c) * w_c
        vbz = vz - p["l12"] * math.sin(th_b) * w_b + p["l2"] * math.cos(th_c) * w_c
        zb = tp.body_position(x, p)[1]
        return (0.5 * p["m_b"] * (vbx ** 2 + vbz ** 2) + 0.5 * b.body_inertia_kg_m2 * w_b ** 2
                + 0.5 * p["m_c"] * (vx ** 2 + vz ** 2) + 0.5 * b.camera_inertia_kg_m2 * w_c ** 2
                + p["g"] * (p["m_b"] * zb + p["m_c"] * zc))

    x = (0.3, 2.0, -0.5, -1.0, 0.0, 1.0, 0.0, 2.0)
    e0 = energy(x)
    for k in range(2000):
        x = rk4(tp.dynamics, k * 1e-3, x, (0.0, 0.0, 0.0), p, 1e-3)
    assert energy(x) == pytest.approx(e0, rel=1e-7)
    assert abs(x[2] - x[0] - (-0.8)) > 0.1  # the joint did swing


def test_it_starts_in_hover_and_its_imu_reads_gravity_there():
    sc = scn.load("tpvtol")
    plant = sc.vehicle_spec.plant(sc)
    cmd = plant.actuators.command
    for _ in range(250):
        plant.advance(cmd, 4)
    assert max(abs(v) for v in plant.x) < 1e-9
    s = plant.sample()
    assert s.accel_z_m_s2 == pytest.approx(9.81, abs=0.1)
    assert s.accel_x_m_s2 == pytest.approx(0.0, abs=0.1)
    assert s.fix_age_s == pytest.approx(0.0)  # 1 s: a fix instant at 50 Hz


def test_the_fix_comes_at_its_own_rate_and_the_sample_says_how_old_it_is():
    sc = scn.load("tpvtol")
    plant = sc.vehicle_spec.plant(sc)
    ages, fixes = [], []
    for _ in range(10):
        s = plant.sample()
        ages.append(round(s.fix_age_s, 6))
        fixes.append(s.x_fix_m)
        plant.advance(plant.actuators.command, 4)
    assert ages == [0.0, 0.004, 0.008, 0.012, 0.016] * 2  # 250 Hz samples, 50 Hz fixes
    assert fixes[0] == fixes[4] != fixes[5]  # held between fixes, a new draw at the next


def test_set_changes_the_plant_and_not_the_controllers_model():
    sc = scn.load("tpvtol", ["tpvtol.camera_mass_kg=0.5"])
    spec = sc.vehicle_spec
    assert spec.params(sc)["m_c"] == 0.5 and spec.design_params(sc)["m_c"] == 0.4
    assert make_config(sc, "sliding-mode").model.m_c == 0.4


@pytest.mark.parametrize(("item", "named"), [
    ("position_fix.rate_hz=40", "[position_fix] rate_hz: must divide imu_rate_hz (250)"),
    ("controllers.backstepping.alpha=[1.0, 2.0]", "[controllers.backstepping] alpha: eight"),
    ("controllers.linear.x_num=[1.0, 2.0, 3.0, 4.0]", "[controllers.linear] x_num: a proper"),
    ("sensors.x_fix_m.delay_s=0.004", "[sensors.x_fix_m] delay_s: must be a whole number of "
                                      "fix periods"),
    ("model.camera_mass_kg=0.0", "[model] camera_mass_kg: must be positive"),
    ("rotors.thrust_limit_n=5.0", "[rotors] thrust_limit_n: cannot hover"),
])
def test_a_bad_value_is_refused_naming_the_field(item, named):
    with pytest.raises(ScenarioError) as info:
        scn.load("tpvtol", [item])
    assert named in str(info.value)


# --- the linear family's discretisation ---------------------------------------------------------


@pytest.mark.parametrize("loop", lin.LOOPS)
def test_tustin_is_scipys_and_python_controls(loop):
    """Eqs. 25-28 at the control period: our coefficients are cont2discrete's bilinear and
    c2d's tustin, and the difference equation the law steps gives lfilter's output
    (docs/vehicles.md, "The three controller families")."""
    import control
    from scipy.signal import cont2discrete, lfilter

    c = scn.load("tpvtol").controllers["linear"]
    num, den = getattr(c, f"{loop}_num"), getattr(c, f"{loop}_den")
    dt = 1 / 250
    ours = lin.bilinear(num, den, dt)
    b, a, _ = cont2discrete((num, den), dt, method="bilinear")
    assert ours.b == pytest.approx(np.ravel(b), rel=1e-12)
    assert ours.a == pytest.approx(np.ravel(a), rel=1e-12)
    tf = control.c2d(control.tf(num, den), dt, "tustin")
    assert ours.b == pytest.approx(np.ravel(tf.num[0][0]), rel=1e-9)
    assert ours.a == pytest.approx(np.ravel(tf.den[0][0]), rel=1e-9)
    e = np.random.default_rng(7).standard_normal(400)
    state, out = (0.0,) * (len(ours.a) - 1), []
    for v in e:
        y, state = lin.filter_step(ours, state, float(v))
        out.append(y)
    want = lfilter(np.ravel(b), np.ravel(a), e)
    assert np.max(np.abs(np.array(out) - want)) <= 1e-9 * np.max(np.abs(want))


# --- what the three families do -----------------------------------------------------------------


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return compare("tpvtol", tmp_path_factory.mktemp("tpvtol"))


def test_the_linear_cascade_holds_a_small_step_and_loses_the_attitude_on_the_large_one(study):
    """docs/vehicles.md, "What the document found, and what our SITL shows"."""
    small, large = study["linear, small step"], study["linear"]
    assert small["upset"] == 0 and small["position_final_error_m"] < 0.003
    assert abs(small["theta_c_final_error_rad"]) < 0.001 and small["settling_time_s"] < 7.0
    assert large["upset"] == 1 and large["flown_s"] < 5.0  # its attitude loop saturates


def test_tables_2_and_3_keep_the_camera_tilt_and_lose_the_position(study):
    """The rotational subsystem holds its reference (the document's finding) while the
    position loop, as fast as the attitude loop under it, never settles (ours)."""
    for name in ("backstepping", "sliding-mode"):
        r = study[name]
        assert r["upset"] == 0 and r["hold_tilt_error_rad"] < 0.003
        assert r["position_final_error_m"] > 0.3 and r["rms_position_error_m"] > 1.0


def test_with_the_position_loop_slowed_both_hold_the_step(study):
    for name in ("backstepping, slow x", "sliding-mode, slow x"):
        r = study[name]
        assert r["upset"] == 0 and r["position_final_error_m"] < 0.003
        assert abs(r["theta_c_final_error_rad"]) < 0.001 and r["settling_time_s"] < 7.0
    bs, sm = study["backstepping, slow x"], study["sliding-mode, slow x"]
    assert bs["x_c_overshoot_m"] > 0.3 > 0.01 > sm["x_c_overshoot_m"]
    assert bs["saturated_fraction"] > 10 * sm["saturated_fraction"]


def test_a_camera_25_percent_heavier_costs_the_sliding_mode_least(study):
    """The document finds its sliding mode highly sensitive to the model's parameters; in our
    SITL its switching term holds the height that the others' feedforward of m g misses."""
    err = {k: study[f"{k}, m_C +25 %"]["position_final_error_m"]
           for k in ("linear, small step", "backstepping, slow x", "sliding-mode, slow x")}
    assert err["sliding-mode, slow x"] < 0.005
    assert err["linear, small step"] > 0.008 and err["backstepping, slow x"] > 0.01
    for k in err:
        assert study[f"{k}, m_C +25 %"]["upset"] == 0


def test_the_sign_function_chatters_and_a_faster_loop_only_shrinks_what_it_leaves(study):
    """docs/vehicles.md, "Chattering"."""
    sign, fast = study["hover, sliding-mode, sign, 250 Hz"], \
        study["hover, sliding-mode, sign, 1 kHz"]
    smooth = study["hover, sliding-mode, mu(s), 250 Hz"]
    assert sign["chatter_tau_cb_n_m"] > 3 * smooth["chatter_tau_cb_n_m"]
    assert sign["saturated_fraction"] > 0.5 and smooth["saturated_fraction"] == 0
    assert fast["chatter_tau_cb_n_m"] > 0.8 * sign["chatter_tau_cb_n_m"]  # still switching
    assert fast["hold_tilt_rms_rad"] < 0.5 * sign["hold_tilt_rms_rad"]  # smaller ripple


# --- the laws in flight -----------------------------------------------------------------------


def _fly(tmp_path, controller=None, sets=(), faults=(), max_time=3.0):
    _, out = run(RunOptions(scenario="tpvtol", controller=controller, sets=list(sets),
                            faults=list(faults), in_process=True, plot=False, out=tmp_path,
                            max_time=max_time))
    return FlightLog(out / "flight.mcap")


def test_the_estimate_follows_the_vehicle(tmp_path):
    flight = _fly(tmp_path, "sliding-mode-slow-x")
    worst = [0.0] * 8
    for rec, truth in zip(flight.control, flight.truth, strict=False):
        assert rec.t_ns == truth.t_ns
        true = [getattr(truth, s) for s in tp.VEHICLE.states]
        worst = [max(w, abs(e - t)) for w, e, t in zip(worst, rec.estimate, true, strict=True)]
    th_b, w_b, th_c, w_c, x, vx, z, vz = worst
    assert th_b < 2e-3 and th_c < 2e-3 and x < 5e-3 and z < 5e-3
    assert w_b < 0.02 and w_c < 0.05 and vx < 0.05 and vz < 0.05


def test_a_fix_that_stops_coming_holds_hover_and_a_held_one_does_not(tmp_path):
    """docs/vehicles.md, "Estimation and the failsafe"."""
    flight = _fly(tmp_path, faults=["position_fix:off@1.0+1.0"])
    why = {r.failsafe for r in flight.control if r.failsafe}
    assert why == {"fix_age_s +1 s over range"}
    held = [r for r in flight.control if r.failsafe]
    first = held[0].t_ns * 1e-9
    assert first == pytest.approx(0.98 + 0.504)  # the first sample with the last fix > 0.5 s old
    assert all(r.outputs == held[0].outputs for r in held)  # the model's hover
    before = [r for r in flight.control if r.t_ns < held[0].t_ns]
    assert not any(r.failsafe for r in before)  # fixes every fifth sample are no failure


@pytest.mark.parametrize(("controller", "prefix"), [("linear", "LN_"),
                                                    ("backstepping", "BS_"),
                                                    ("sliding-mode", "SM_")])
def test_each_family_shows_its_gains_to_a_ground_station(controller, prefix):
    cfg = make_config(scn.load("tpvtol"), controller)
    names = [p.name for p in table(cfg)]
    assert all(n.startswith(prefix) and len(n) <= 16 for n in names)
    assert {f"{prefix}X_REF", f"{prefix}THC_REF", f"{prefix}FIX_AGE_S"} <= set(names)
    assert len(names) == len(set(names))


def _sample(seq: int, x: float = 0.0):
    return tp.TpvtolSample(seq=seq, t_ns=seq * 4_000_000, gyro_rad_s=0.0, accel_x_m_s2=0.0,
                           accel_z_m_s2=9.81, theta_cb_rad=0.0, x_fix_m=x - 0.1,
                           z_fix_m=0.13, fix_age_s=0.0)


@pytest.mark.parametrize(("controller", "name", "value"), [
    ("backstepping-slow-x", "BS_A5", 2.0), ("sliding-mode", "SM_K5", 1.0),
    ("linear", "LN_X_N0", 0.2), ("sliding-mode", "SM_EPS", 0.5)])
def test_a_gain_set_between_two_steps_changes_the_next_command(controller, name, value):
    sc = scn.load("tpvtol", ["reference.x_c_m=0.002", "reference.z_c_m=0.0",
                             "reference.theta_c_rad=0.0", "reference.start_s=0.0"])  # small
    cfg = make_config(sc, controller)
    state = initial_state(cfg)
    for k in range(3):
        state, _, _, _ = control_step(cfg, state, _sample(k))
    new_cfg, new_state = apply(cfg, state, name, value)
    p = next(p for p in table(new_cfg) if p.name == name)
    assert p.get(new_cfg, new_state) == value
    _, old_out, old, _ = control_step(cfg, state, _sample(3))
    _, new_out, new, _ = control_step(new_cfg, new_state, _sample(3))
    assert not old.saturated and new_out != old_out


def test_the_linear_compensator_refuses_a_denominator_of_nothing():
    cfg = make_config(scn.load("tpvtol"), "linear")
    p = next(p for p in table(cfg) if p.name == "LN_X_D2")
    assert refusal(p, cfg, 0.0)[0] == "LN_X_D2 0 leaves no denominator"
    assert refusal(p, cfg, 0.003) == ("", "")
