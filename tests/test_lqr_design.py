"""Unit tests of the state-feedback law's design pieces (``flightsw/laws/lqr.py``): the Kalman
gain, the integral states, what ``configure`` keeps of its design, the linear model, and each
of them held to python-control, which the flight software itself never imports. The law's
runtime is tested in ``tests/test_lqr_law.py``; whole designs in ``tests/test_state_vehicles.py``
and ``tests/test_booster.py``."""

from __future__ import annotations

from bridge.wire import scenario as scn
from flightsw.core import make_config
from flightsw.laws.lqr import LAW

# --- the design's building blocks ------------------------------------------------------------


def test_the_kalman_gain_is_the_filters_riccati_solution():
    import numpy as np
    import scipy.linalg as sl

    from flightsw.laws.lqr import kalman_gain

    ad, c = np.array([[1.0, 0.01], [0.0, 0.98]]), np.array([[1.0, 0.0]])
    process, measurement = (0.02, 0.3), (0.05,)  # sigmas, not variances
    w, v = np.diag(np.square(process)), np.diag(np.square(measurement))
    p = sl.solve_discrete_are(ad.T, c.T, w, v)  # the prior's covariance
    expected = p @ c.T @ np.linalg.inv(c @ p @ c.T + v)
    assert np.allclose(kalman_gain(ad, c, process, measurement), expected, rtol=1e-9, atol=0.0)


def test_each_integral_state_integrates_its_own_state():
    import numpy as np

    from flightsw.laws.lqr import augmented

    a, b = np.array([[0.0, 1.0, 0.0], [2.0, 0.0, 0.5], [0.0, 0.0, -1.0]]), np.ones((3, 1))
    aa, ba = augmented(a, b, (2, 0))
    expected = np.zeros((5, 5))
    expected[:3, :3] = a
    expected[3, 2] = expected[4, 0] = 1.0
    assert np.array_equal(aa, expected)
    assert np.array_equal(ba, np.vstack([b, np.zeros((2, 1))]))
    plain_a, plain_b = augmented(a, b)  # no integral: the plant's own
    assert np.array_equal(plain_a, a) and np.array_equal(plain_b, b)


def test_configure_keeps_the_discretised_plant_and_the_filter_gain_it_designed():
    import numpy as np

    from flightsw.laws.lqr import gains, kalman_gain

    cart, booster = scn.load("cart-pendulum"), scn.load("booster")
    section = cart.controllers["lqg"]
    cfg = LAW.configure(cart, section=section)
    _, _, ad, bd = gains(cfg.a, cfg.b, cfg.q, cfg.r, cfg.discrete, cfg.nominal_dt_s,
                         cfg.integral_index)
    assert cfg.ad == tuple(tuple(float(x) for x in row) for row in ad)
    assert cfg.bd == tuple(tuple(float(x) for x in row) for row in bd)
    c = np.zeros((len(cfg.measure_index), len(cfg.states)))
    for row, i in enumerate(cfg.measure_index):
        c[row, i] = 1.0  # the estimator measures the states themselves
    m = kalman_gain(ad, c, section.process_noise, section.measurement_noise)
    assert np.allclose(np.array(cfg.m), m, rtol=1e-12, atol=0.0)
    scheduled = make_config(booster, "lqr")
    assert scheduled.stage_field == booster.controllers["lqr"].stage != ""


def test_the_linear_model_is_taken_at_the_operating_point_with_the_models_parameters():
    from types import SimpleNamespace

    import numpy as np

    from flightsw.laws.lqr import linear_model

    # x0' = x1 + k u0^2, x1' = -k sin(x0) + u1 u0 (1 + t): its Jacobians depend on x0, u0
    # and k, and at t = 0, where control.linearize takes them, not on t
    def f(t, x, u, p):
        return (x[1] + p["k"] * u[0] ** 2, -p["k"] * np.sin(x[0]) + u[1] * u[0] * (1.0 + t))

    model = SimpleNamespace(f=f, states=("a", "b"), inputs=("u", "v"), params={"k": 3.0},
                            x0=(0.5, 0.0), u0=(2.0, 1.0))
    a, b = linear_model(model)
    assert a.dtype == b.dtype == np.float64
    assert np.allclose(a, [[0.0, 1.0], [-3.0 * np.cos(0.5), 0.0]], rtol=1e-5, atol=1e-7)
    assert np.allclose(b, [[12.0, 0.0], [1.0, 2.0]], rtol=1e-5, atol=1e-7)


# --- the design's pieces are python-control's, without importing it in flight ----------------


def _models():
    """Every vehicle model an LQR design linearises: each scenario's operating point, and
    the booster's design points."""
    for name in ("pendulum", "cart-pendulum", "booster", "tpvtol"):
        sc = scn.load(name)
        yield name, sc.vehicle_spec.model(sc)
        if name == "booster":
            for stage, value, model, _ in sc.vehicle_spec.design_points(sc):
                yield f"booster stage {stage} at {value}", model


def test_the_linear_model_is_python_controls_linearize_to_the_bit():
    import control
    import numpy as np

    from flightsw.laws.lqr import linear_model

    seen = 0
    for name, model in _models():
        def f(t, x, u, params, model=model):
            return np.array(model.f(t, tuple(x), tuple(u), params))

        sys = control.nlsys(f, None, states=len(model.states), inputs=len(model.inputs),
                            outputs=len(model.states), params=model.params)
        lin = control.linearize(sys, list(model.x0), list(model.u0), params=model.params)
        a, b = linear_model(model)
        assert np.array_equal(a, lin.A) and np.array_equal(b, lin.B), name
        seen += 1
    assert seen > 4  # the booster's design points are among them


def test_the_ranks_and_the_filters_riccati_solution_are_python_controls():
    import control
    import numpy as np

    from flightsw.laws.lqr import gains, kalman_gain, linear_model, ranks

    rng = np.random.default_rng(7)
    for name, model in _models():
        a, b = linear_model(model)
        n = len(a)
        for rows in ([0], list(range(n)), [n - 1]):
            c = np.eye(n)[rows]
            expected = (np.linalg.matrix_rank(control.ctrb(a, b)),
                        np.linalg.matrix_rank(control.obsv(a, c)))
            assert ranks(a, b, c) == expected, (name, rows)
        _, _, ad, _ = gains(a, b, (1.0,) * n, (1.0,) * b.shape[1], True, 0.01)
        c = np.eye(n)[: max(1, n // 2)]
        process = tuple(rng.uniform(0.01, 0.1, n))
        measurement = tuple(rng.uniform(0.01, 0.1, len(c)))
        if np.linalg.matrix_rank(control.obsv(ad, c)) < n:
            continue
        _, p, _ = control.dlqe(ad, np.eye(n), c, np.diag(np.square(process)),
                               np.diag(np.square(measurement)))
        v = np.diag(np.square(measurement))
        assert np.allclose(kalman_gain(ad, c, process, measurement),
                           p @ c.T @ np.linalg.inv(c @ p @ c.T + v), rtol=1e-12, atol=0.0), name
    # an uncontrollable pair: B in the kernel of everything A does
    assert ranks(np.diag([1.0, 2.0]), np.array([[1.0], [0.0]]), np.array([[0.0, 1.0]])) == (1, 1)


def test_the_flight_software_never_imports_python_control():
    """python-control's import alone (matplotlib, scipy.signal) is seconds of every start of
    an LQR flight software; a fresh process configures each LQR vehicle without it."""
    from sitl_helpers import fresh_python

    code = ("import sys\nfrom bridge.wire import scenario as scn\n"
            "from flightsw.core import make_config\n"
            "for name in ('pendulum', 'cart-pendulum', 'booster'):\n"
            "    sc = scn.load(name)\n"
            "    for c in sc.controllers: make_config(sc, c)\n"
            "heavy = ('control', 'matplotlib', 'scipy.signal')\n"
            "print(','.join(sorted(m for m in heavy if m in sys.modules)) or 'none')\n")
    assert fresh_python(code).strip() == "none"
