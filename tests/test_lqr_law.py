"""Unit tests of the state-feedback law's runtime (``flightsw/laws/lqr.py``, ``LqrLaw``): the
rules its ``[controller]`` section is checked against, its parameters, the info record of a
step and the attitude a ground station is shown. The designs themselves (K, the Kalman gain,
the schedule) are tested in ``tests/test_state_vehicles.py`` and ``tests/test_booster.py``."""

from __future__ import annotations

import dataclasses
import math
import re

import pytest

from bridge.wire import scenario as scn
from bridge.wire.scenario import ScenarioError
from flightsw.core import make_config
from flightsw.laws.lqr import LAW, LqrState, StateFeedbackInfo
from plant_server.vehicles.cart_pendulum import CartSample


@pytest.fixture(scope="module")
def cart():
    return scn.load("cart-pendulum")


@pytest.fixture(scope="module")
def booster():
    return scn.load("booster")


def _section(sc, name="lqr", **fields):
    return dataclasses.replace(sc.controllers[name], **fields)


# --- validate --------------------------------------------------------------------------------

STATES = "x_m, v_m_s, theta_rad, omega_rad_s"


def test_the_shipped_sections_pass(cart, booster):
    for sc in (cart, booster):
        for name, section in sc.controllers.items():
            if section.law == "lqr":
                LAW.validate(sc, section, f"[controllers.{name}]")


@pytest.mark.parametrize(("fields", "message"), [
    ({"integral": ["y_m"]}, "[x] integral: 'y_m' is not a state of cart-pendulum"),
    ({"q": [1.0, 1.0, 1.0]}, f"[x] q: one weight per state ({STATES}): 4, got 3"),
    ({"integral": ["x_m"]},
     f"[x] q: one weight per state ({STATES}) and per integral (x_m): 5, got 4"),
    ({"q": [1.0, 1.0, -1.0, 1.0]}, "[x] q: Q must be positive semi-definite: a diagonal "
                                   "weight is negative ([1.0, 1.0, -1.0, 1.0])"),
    ({"r": [1.0, 1.0]}, "[x] r: one weight per input: 1, got 2"),
    ({"r": [0.0]}, "[x] r: R must be positive definite: every weight positive, got [0.0]"),
    ({"measure": ["x_m", "y_m"]}, f"[x] measure: 'y_m' is not a state of cart-pendulum "
                                  f"({STATES})"),
    ({"estimator": "ekf"},
     "[x] estimator: must be one of ('none', 'kalman'), got 'ekf'"),
    ({"measure": ["x_m", "theta_rad"]},
     "[x] measure: without an estimator every state must be measured; ['v_m_s', "
     "'omega_rad_s'] is not (estimator = \"kalman\" estimates it)"),
    ({"stale_periods": 0}, "[x] stale_periods: must be at least 1"),
    ({"max_valid": [1.0]}, "[x] max_valid: one limit per measurement (4)"),
    ({"output_rate_limit": -1.0}, "[x] output_rate_limit: must not be negative"),
    ({"blend_s": 0.0}, "[x] blend_s: must be positive"),
    ({"attitude_pitch": "pitch"}, "[x] attitude_pitch: must name a state of cart-pendulum, "
                                  "got 'pitch'"),
    ({"attitude_pitchspeed": "q"}, "[x] attitude_pitchspeed: must name a state of "
                                   "cart-pendulum, got 'q'"),
    ({"schedule": "t_ns"}, "[x] schedule: cart-pendulum has no design points to schedule "
                           "over"),
    ({"schedule": "x_m", "stage": "nope"},
     "[x] stage: must be a field of the vehicle's sample, got 'nope'"),
    ({"schedule": "nope"}, "[x] schedule: must be a field of the vehicle's sample, got 'nope'"),
    ({"reference_over": "t_ns"}, "[x] reference_over: cart-pendulum has no reference "
                                 "programme"),
])
def test_each_rule_names_its_field_and_why(cart, fields, message):
    with pytest.raises(ScenarioError,
                       match=f"^{re.escape('cart-pendulum.toml: ' + message)}$"):
        LAW.validate(cart, _section(cart, **fields), "[x]")


@pytest.mark.parametrize(("fields", "message"), [
    ({"process_noise": [1e-3, 1e-2, 1e-3]},
     "[x] process_noise: one positive std per state (4)"),
    ({"process_noise": [1e-3, 1e-2, 0.0, 1e-2]},
     "[x] process_noise: one positive std per state (4)"),
    ({"measurement_noise": []}, "[x] measurement_noise: one positive std per measurement (1)"),
    ({"measurement_noise": [0.0]},
     "[x] measurement_noise: one positive std per measurement (1)"),
    ({"schedule": "x_m"},
     "[x] schedule: cart-pendulum has no design points to schedule over"),
])
def test_the_estimators_rules(cart, fields, message):
    with pytest.raises(ScenarioError,
                       match=f"^{re.escape('cart-pendulum.toml: ' + message)}$"):
        LAW.validate(cart, _section(cart, "lqg", **fields), "[x]")


def test_a_schedule_flies_the_measured_state(booster):
    section = booster.controllers["lqr"]
    assert section.schedule  # the booster's design is scheduled
    with pytest.raises(ScenarioError, match="^" + re.escape(
            "booster.toml: [x] estimator: a gain schedule flies the measured state "
            "(no estimator)") + "$"):
        LAW.validate(booster, dataclasses.replace(
            section, estimator="kalman", process_noise=[1.0, 1.0],
            measurement_noise=[1.0, 1.0]), "[x]")
    LAW.validate(booster, dataclasses.replace(section, stage=""), "[x]")


def test_the_edges_of_the_rules_are_accepted(cart):
    LAW.validate(cart, _section(cart, q=[0.0, 0.0, 0.0, 0.0], stale_periods=1,
                                output_rate_limit=0.0, max_valid=[1.0, 2.0, 3.0, 4.0],
                                blend_s=1e-6, integral=[], attitude_pitch="",
                                attitude_pitchspeed=""), "[x]")
    LAW.validate(cart, _section(cart, integral=["x_m"], q=[1.0] * 5), "[x]")


# --- parameters ------------------------------------------------------------------------------


@pytest.fixture()
def loop(cart):
    cfg = make_config(cart, "lqr")._replace(stale_periods=4, blend_s=0.25)
    state = LAW.initial_state(cfg)
    for k in range(3):
        state, _, _ = LAW.step(cfg, state, None, (0.01 * k, 0.0, 0.05, 0.0), 0.01)
    return cfg, state


def test_the_parameter_table(loop):
    cfg, state = loop
    table = LAW.params(cfg)
    rows = [(p.name, p.lo, p.hi, p.integer, p.read_only) for p in table]
    assert rows == [
        ("LQ_Q1", 0.0, 1e9, False, False), ("LQ_Q2", 0.0, 1e9, False, False),
        ("LQ_Q3", 0.0, 1e9, False, False), ("LQ_Q4", 0.0, 1e9, False, False),
        ("LQ_R1", 1e-9, 1e9, False, False),
        *((f"LQ_K1_{i}", -1e12, 1e12, False, True) for i in range(1, 5)),
        ("LQ_STALE_PER", 1.0, 1000.0, True, False),
        ("LQ_BLEND_S", 0.01, 100.0, False, False),
    ]
    values = [p.get(cfg, state) for p in table]
    assert values == [1.0, 1.0, 10.0, 1000.0, 0.005, *cfg.k[0], 4.0, 0.25]
    assert type(values[-2]) is float
    # a gain shown is the one in force: the state's, else the design's
    flown = state._replace(k_now=((1.0, 2.0, 3.0, 4.0),))
    assert [p.get(cfg, flown) for p in table[5:9]] == [1.0, 2.0, 3.0, 4.0]
    assert [p.get(cfg, state._replace(k_now=())) for p in table[5:9]] == list(cfg.k[0])


def test_the_stale_periods_and_blend_sets(loop):
    cfg, state = loop
    new_cfg, new_state = LAW.apply_param(cfg, state, "LQ_STALE_PER", 9.0)
    assert new_cfg == cfg._replace(stale_periods=9) and new_state is state
    assert type(new_cfg.stale_periods) is int
    new_cfg, new_state = LAW.apply_param(cfg, state, "LQ_BLEND_S", 2.0)
    assert new_cfg == cfg._replace(blend_s=2.0) and new_state is state
    with pytest.raises(KeyError, match="LQ_K1_1"):
        LAW.apply_param(cfg, state, "LQ_K1_1", 1.0)


def test_a_weight_set_designs_again_and_the_bias_takes_up_the_jump(cart, loop):
    cfg, state = loop
    new_cfg, new_state = LAW.apply_param(cfg, state, "LQ_R1", 0.05)
    assert new_cfg.r == (0.05,) and new_cfg.q == cfg.q
    assert new_cfg.k == LAW.configure(cart, section=_section(cart, r=[0.05])).k
    assert new_state.k_now == new_cfg.k
    err = [a - b for a, b in zip(state.x_est, state.ref, strict=True)]
    old_fb = sum(k * e for k, e in zip(state.k_now[0], err, strict=True))
    new_fb = sum(k * e for k, e in zip(new_cfg.k[0], err, strict=True))
    assert new_state.bias[0] == pytest.approx(state.bias[0] + new_fb - old_fb, rel=1e-12)
    assert abs(new_fb - old_fb) > 0.01
    q_cfg, _ = LAW.apply_param(cfg, state, "LQ_Q2", 7.0)
    assert q_cfg.q == (1.0, 7.0, 10.0, 1000.0) and q_cfg.r == cfg.r


def test_a_weight_set_on_a_discrete_design_designs_it_discretely(cart):
    sc = dataclasses.replace(cart, controllers={**cart.controllers,
                                                "lqr": _section(cart, discrete=True)})
    cfg = make_config(sc, "lqr")
    state = LAW.initial_state(cfg)
    new_cfg, _ = LAW.apply_param(cfg, state, "LQ_R1", 0.05)
    assert new_cfg.k == LAW.configure(sc, section=_section(sc, r=[0.05], discrete=True)).k
    assert new_cfg.k != LAW.configure(cart, section=_section(cart, r=[0.05])).k


def _scheduled_state(cfg, t_s, **fields):
    from flightsw.laws.lqr import scheduled

    stage = cfg.points[0][0]
    base = dict(x_est=tuple(x + 0.01 * (i + 1) for i, x in enumerate(cfg.x_ref)), z=(0.02,),
                stage=stage, k_now=scheduled(cfg.points, stage, t_s)[0], ref=cfg.x_ref,
                bias=(0.001,), last_t_ns=round(t_s * 1e9), started=True)
    base.update(fields)
    return LAW.initial_state(cfg)._replace(**base)


def _feedback(k, state, ref):
    err = (*(a - b for a, b in zip(state.x_est, ref, strict=True)), *state.z)
    return sum(a * b for a, b in zip(k[0], err, strict=True))


def test_a_weight_set_designs_every_point_of_a_schedule_again(booster):
    from flightsw.laws.lqr import gains, scheduled

    cfg = make_config(booster, "lqr")
    p0, p1 = cfg.points[0], cfg.points[1]
    assert p0[0] == p1[0] and cfg.integral_index == (0,)
    t = 0.5 * (p0[1] + p1[1])  # between two design points: the gain is interpolated
    state = _scheduled_state(cfg, t)
    new_cfg, new_state = LAW.apply_param(cfg, state, "LQ_Q1", 40.0)
    q = (40.0, *cfg.q[1:])
    assert new_cfg.q == q and new_cfg.r == cfg.r
    dt, ii = cfg.nominal_dt_s, cfg.integral_index
    assert new_cfg.k == tuple(tuple(float(x) for x in row)
                              for row in gains(cfg.a, cfg.b, q, cfg.r, cfg.discrete, dt, ii)[0])
    for old, new in zip(cfg.points, new_cfg.points, strict=True):
        assert new[:4] == old[:4] and new[5] == old[5]
        k = gains(old[2], old[3], q, cfg.r, cfg.discrete, dt, ii, zoh=False)[0]
        assert new[4] == tuple(tuple(float(x) for x in row) for row in k) != old[4]
    k_new = scheduled(new_cfg.points, p0[0], t)[0]
    assert new_state.k_now == k_new != state.k_now
    jump = _feedback(k_new, state, cfg.x_ref) - _feedback(state.k_now, state, cfg.x_ref)
    assert abs(jump) > 1e-4
    assert new_state.bias == (pytest.approx(0.001 + jump, rel=1e-12, abs=1e-15),)
    assert new_state._replace(bias=state.bias, k_now=state.k_now) == state


def test_a_weight_set_before_any_step_takes_the_design_and_the_first_point(booster):
    from flightsw.laws.lqr import scheduled

    cfg = make_config(booster, "lqr")
    ref = tuple(x - 0.02 for x in cfg.x_ref)
    # no reference and no gain flown yet: the design's; no sample yet: the first point's value
    state = _scheduled_state(cfg, 0.0, ref=(), k_now=(), last_t_ns=-1)
    new_cfg, new_state = LAW.apply_param(cfg, state, "LQ_R1", 3.0)
    k_new = scheduled(new_cfg.points, cfg.points[0][0], cfg.points[0][1])[0]
    assert new_state.k_now == k_new
    jump = _feedback(k_new, state, cfg.x_ref) - _feedback(cfg.k, state, cfg.x_ref)
    assert new_state.bias == (pytest.approx(0.001 + jump, rel=1e-12, abs=1e-15),)
    # a reference in force is the one the error is taken from
    flown = _scheduled_state(cfg, 0.0, ref=ref, k_now=(), last_t_ns=-1)
    _, flown_new = LAW.apply_param(cfg, flown, "LQ_R1", 3.0)
    jump = _feedback(k_new, flown, ref) - _feedback(cfg.k, flown, ref)
    assert flown_new.bias == (pytest.approx(0.001 + jump, rel=1e-12, abs=1e-15),)


def test_a_discrete_schedule_designs_every_point_discretely_and_again_on_a_weight_set(booster):
    from flightsw.laws.lqr import _tuple2, gains

    sc = dataclasses.replace(booster, controllers={
        **booster.controllers, "lqr": _section(booster, discrete=True)})
    cfg = make_config(sc, "lqr")
    assert cfg.discrete and cfg.points
    dt, ii = cfg.nominal_dt_s, cfg.integral_index

    def designed(points, q):
        for p in points:
            k = gains(p[2], p[3], q, cfg.r, True, dt, ii, zoh=False)[0]
            continuous = gains(p[2], p[3], q, cfg.r, False, dt, ii, zoh=False)[0]
            assert p[4] == _tuple2(k) != _tuple2(continuous)

    designed(cfg.points, cfg.q)
    new_cfg, _ = LAW.apply_param(cfg, _scheduled_state(cfg, 1.0), "LQ_Q1", 40.0)
    designed(new_cfg.points, (40.0, *cfg.q[1:]))


def test_the_schedules_value_is_the_last_samples_time_or_before_any_the_first_points(pend):
    from flightsw.laws.lqr import LqrLaw

    cfg = _small(pend, points=(_point(1.0, 4.0, 1.0), _point(1.0, 8.0, 2.0)))
    assert LqrLaw._value(cfg, LqrState(last_t_ns=-1)) == 4.0
    assert LqrLaw._value(cfg, LqrState(last_t_ns=0)) == 0.0
    assert LqrLaw._value(cfg, LqrState(last_t_ns=2_500_000_000)) == 2.5


# --- the info record and the attitude --------------------------------------------------------


def test_info_of_a_step_that_ran(loop):
    cfg, state = loop
    state = state._replace(steps=5, failsafe="held")
    detail = ((1.0, 2.0, 3.0, 4.0), (1.5, 2.0, 3.0, 4.0), (50.0,), True, (0.0, 0.0, 0.0, 0.0))
    info = LAW.info(cfg, state, 30, 4, (1.0, 2.0, 3.0, 4.0), detail, (20.0,), "given")
    assert info == StateFeedbackInfo(seq=5, sample_seq=4, t_ns=30,
                                     measurement=(1.0, 2.0, 3.0, 4.0),
                                     estimate=(1.5, 2.0, 3.0, 4.0),
                                     reference=(0.0, 0.0, 0.0, 0.0), output_raw=(50.0,),
                                     outputs=(20.0,), saturated=True, failsafe="")
    assert LAW.commands_of(info) == (20.0,)


def test_info_while_the_law_does_not_run(loop):
    cfg, state = loop
    state = state._replace(steps=6, failsafe="held", ref=(0.5, 0.0, 0.0, 0.0))
    info = LAW.info(cfg, state, 40, 5, None, None, (0.0,))
    assert all(math.isnan(v) for v in info.measurement) and len(info.measurement) == 4
    assert info.estimate == state.x_est and info.reference == (0.5, 0.0, 0.0, 0.0)
    assert info.output_raw == (0.0,) and not info.saturated
    assert info.failsafe == "held" and info.seq == 6
    info = LAW.info(cfg, state._replace(ref=()), 40, 5, (1.0, 2.0, 3.0, 4.0), None, (0.0,),
                    "x_m not finite")
    assert info.measurement == (1.0, 2.0, 3.0, 4.0) and info.reference == cfg.x_ref
    assert info.failsafe == "x_m not finite"


def test_the_attitude_shown_is_the_estimates_pitch(loop, cart):
    cfg, state = loop
    prev = (0.0, 0.1, 0.0, 0.0, 0.2, 0.0)

    def shown(est, attitude=cfg.attitude):
        info = LAW.info(cfg, state, 0, 0, None, ((), est, (), False, ()), ())
        return LAW.attitude(cfg._replace(attitude=attitude), info, prev, 0.01)

    assert cfg.attitude == (2, 3)
    assert shown((9.0, 9.0, 0.3, -0.4)) == (0.0, 0.3, 0.0, 0.0, -0.4, 0.0)
    assert shown((9.0, 9.0, math.nan, math.inf)) == (0.0, 0.1, 0.0, 0.0, 0.2, 0.0)
    assert shown((0.7, 9.0, 0.3, -0.4), (0, -1)) == (0.0, 0.7, 0.0, 0.0, 0.2, 0.0)
    assert shown((0.7, 0.8, 0.3, -0.4), (-1, 1)) == (0.0, 0.1, 0.0, 0.0, 0.8, 0.0)
    assert shown((0.7, 0.8, 0.3, -0.4), (-1, -1)) is None
    assert shown((0.7, 0.8, 0.3, -0.4), (-1, 0)) == (0.0, 0.1, 0.0, 0.0, 0.7, 0.0)  # state 0


def test_configure_refuses_what_it_does_not_take(cart):
    with pytest.raises(ValueError, match="^" + re.escape(
            "the lqr law has no presets (got --controller fast); the scenario's "
            "controllers: lqr, lqg") + "$"):
        LAW.configure(cart, preset="fast")
    with pytest.raises(ValueError, match="^" + re.escape("the lqr law takes no a, fin_deg")):
        LAW.configure(cart, fin_deg=1.0, a=2)
    with pytest.raises(ValueError, match=re.escape("the scenario's controllers: none") + "$"):
        LAW.configure(dataclasses.replace(cart, controllers={}), preset="fast")


def test_a_vehicle_the_input_cannot_steer_is_refused_with_the_rank():
    from types import SimpleNamespace

    # x0' = u, x1' = -x1: the input never reaches x1
    model = SimpleNamespace(f=lambda t, x, u, p: (u[0], -x[1]), states=("a", "b"),
                            inputs=("u",), params={}, x0=(0.0, 0.0), u0=(0.0,))
    spec = SimpleNamespace(kind="twin", model=lambda sc: model)
    section = LAW.controller(law="lqr", q=[1.0, 1.0], r=[1.0])
    sc = SimpleNamespace(vehicle_spec=spec, controller=section, controllers={},
                         timing=SimpleNamespace(control_period_ns=10_000_000))
    with pytest.raises(ValueError, match="^" + re.escape(
            "twin is not controllable at its operating point: the controllability matrix "
            "has rank 1 of 2") + "$"):
        LAW.configure(sc, section=section)


def test_an_estimator_on_two_states_that_do_not_observe_names_both(cart):
    c = _section(cart, "lqg", measure=["theta_rad", "omega_rad_s"])
    with pytest.raises(ValueError, match="^" + re.escape(
            "measuring theta_rad, omega_rad_s does not observe cart-pendulum: the "
            "observability matrix of (A, C) has rank ")):
        LAW.configure(cart, section=c)


def test_two_integrals_are_named_in_the_weights_rule(cart):
    with pytest.raises(ScenarioError, match=re.escape(
            f"[x] q: one weight per state ({STATES}) and per integral (x_m, theta_rad): 6, "
            "got 4")):
        LAW.validate(cart, _section(cart, integral=["x_m", "theta_rad"]), "[x]")


def test_measure_and_sensor_names_follow_the_section(cart):
    cfg = make_config(cart, "lqg")
    sample = CartSample(seq=0, t_ns=0, x_m=0.25, v_m_s=1.0, theta_rad=0.1, omega_rad_s=0.0)
    assert LAW.measure(cfg, sample) == (0.25,)
    assert LAW.sensor_names(cfg) == (("x_m", "m"),)
    assert LAW.output_noun(cfg) == "outputs"
    assert LqrState().stage != LqrState().stage  # NaN until a schedule has flown a stage


# --- the gain schedule -----------------------------------------------------------------------


def _point(stage, value, k, limit=1.0):
    return (stage, value, (), (), ((k, 2.0 * k),), (limit,))


POINTS = (_point(1.0, 10.0, 1.0, 0.1), _point(1.0, 20.0, 3.0, 0.2), _point(1.0, 40.0, 7.0, 0.3),
          _point(2.0, 50.0, 100.0, 0.5), _point(4.0, 0.0, 1.0, 0.1), _point(4.0, 10.0, 5.0, 0.2))


@pytest.mark.parametrize(("stage", "value", "k", "limits"), [
    (1.0, 5.0, ((1.0, 2.0),), (0.1,)),  # before the first point: the first
    (1.0, 10.0, ((1.0, 2.0),), (0.1,)),
    (1.0, 15.0, ((2.0, 4.0),), (0.1,)),  # linear between, the lower point's limits
    (1.0, 20.0, ((3.0, 6.0),), (0.1,)),
    (1.0, 25.0, ((4.0, 8.0),), (0.2,)),
    (1.0, 40.0, ((7.0, 14.0),), (0.2,)),
    (1.0, 45.0, ((7.0, 14.0),), (0.3,)),  # beyond the last: the last
    (2.0, 10.0, ((100.0, 200.0),), (0.5,)),  # a stage of one point: that point
    (2.0, 99.0, ((100.0, 200.0),), (0.5,)),
    (2.6, 10.0, ((100.0, 200.0),), (0.5,)),  # no points of its own: the nearest stage's
    (4.0, 5.0, ((3.0, 6.0),), (0.1,)),  # a stage of two points: linear between them too
    (1.4, 15.0, ((2.0, 4.0),), (0.1,)),
    (0.0, 25.0, ((4.0, 8.0),), (0.2,)),
])
def test_the_schedule_at_a_value(stage, value, k, limits):
    from flightsw.laws.lqr import scheduled

    got_k, got_limits = scheduled(POINTS, stage, value)
    assert got_limits == limits
    assert got_k == (tuple(pytest.approx(v, rel=1e-12) for v in k[0]),)


# --- the step, on a configuration small enough to work out by hand --------------------------


def _small(pendulum_cfg, **fields):
    base = dict(states=("a", "b"), measure=("a", "b"), measure_index=(0, 1), m=None,
                ad=((1.0, 0.1), (0.0, 1.0)), bd=((0.0,), (0.1,)), x_op=(0.1, 0.0),
                u_op=(0.2,), x_ref=(0.0, 0.0), k=((2.0, 1.0),), limits=(10.0,),
                integral_index=(), blend_s=0.5, points=(), ref_points=())
    base.update(fields)
    return pendulum_cfg._replace(**base)


@pytest.fixture(scope="module")
def pend():
    return make_config(scn.load("pendulum"))


def _step(cfg, state, y, dt=0.01, sample=None):
    return LAW.step(cfg, state, sample, y, dt)


def test_the_measured_state_fed_back(pend):
    cfg = _small(pend)
    state = LAW.initial_state(cfg)
    assert state == LqrState(x_est=(0.1, 0.0), bias=(0.0,), outputs=(0.0,), z=(),
                             k_now=((2.0, 1.0),))
    new, out, detail = _step(cfg, state._replace(bias=(0.4,)), (0.5, -1.0))
    assert out == (pytest.approx(0.2 - (2.0 * 0.5 - 1.0) + 0.4),)
    assert detail == ((0.5, -1.0), (0.5, -1.0), out, False, (0.0, 0.0))
    assert new.x_est == (0.5, -1.0) and new.started and new.ref == (0.0, 0.0)
    assert new.bias == (pytest.approx(0.4 * math.exp(-0.01 / 0.5), rel=1e-15),)
    assert new.k_now == cfg.k and math.isnan(new.stage)
    # a state not measured is the operating point's
    part = _small(pend, measure=("b",), measure_index=(1,))
    new, out, _ = _step(part, LAW.initial_state(part), (-1.0,))
    assert new.x_est == (0.1, -1.0) and out == (pytest.approx(0.2 - (0.2 - 1.0)),)


def test_without_a_filter_a_state_not_measured_is_the_operating_points_with_one_its_estimate(
        pend):
    part = _small(pend, measure=("b",), measure_index=(1,))
    moved = LAW.initial_state(part)._replace(x_est=(0.7, 0.3))
    new, _, _ = _step(part, moved, (-1.0,))
    assert new.x_est == (0.1, -1.0)
    # a filter not started yet starts from the estimate it holds, the measurement put in
    kalman = part._replace(m=((0.5,), (0.25,)))
    new, _, _ = _step(kalman, moved, (-1.0,))
    assert new.x_est == (0.7, -1.0)


def test_the_command_is_limited_and_says_so(pend):
    cfg = _small(pend, limits=(0.5,))
    _, out, detail = _step(cfg, LAW.initial_state(cfg), (1.0, 1.0))
    assert out == (-0.5,) and detail[2] == (pytest.approx(0.2 - 3.0),) and detail[3] is True
    _, out, _ = _step(cfg, LAW.initial_state(cfg), (-1.0, -1.0))
    assert out == (0.5,)


def test_the_kalman_filter_predicts_and_corrects(pend):
    m = ((0.5,), (0.25,))
    cfg = _small(pend, measure=("a",), measure_index=(0,), m=m)
    state = LAW.initial_state(cfg)
    first, out1, _ = _step(cfg, state, (0.3,))
    assert first.x_est == (0.3, 0.0)  # the first sample starts the filter: no prediction
    first = first._replace(outputs=out1)
    second, _, detail = _step(cfg, first, (0.4,))
    dx, du = (0.3 - 0.1, 0.0), out1[0] - 0.2
    prior = (0.1 + dx[0] + 0.1 * dx[1], 0.0 + dx[1] + 0.1 * du)
    innov = 0.4 - prior[0]
    assert second.x_est == pytest.approx((prior[0] + 0.5 * innov, prior[1] + 0.25 * innov),
                                         rel=1e-12)
    assert detail[1] == second.x_est and detail[0] == (0.4,)


def test_an_integral_state_integrates_unless_it_would_push_the_limit(pend):
    cfg = _small(pend, integral_index=(0,), k=((2.0, 1.0, 0.5),), limits=(10.0,))
    state = LAW.initial_state(cfg)
    assert state.z == (0.0,)
    new, out, _ = _step(cfg, state, (0.5, 0.0), dt=0.1)
    assert new.z == (pytest.approx(0.05),)
    assert out == (pytest.approx(0.2 - (1.0 + 0.5 * 0.05)),)
    tight = cfg._replace(limits=(0.5,))
    held, out, _ = _step(tight, state._replace(z=(1.0,)), (0.5, 0.0), dt=0.1)
    assert held.z == (1.0,) and out == (-0.5,)  # growing into the limit: held
    back, out, _ = _step(tight, state._replace(z=(-3.0,)), (0.5, 0.0), dt=0.1)
    assert back.z == (pytest.approx(-2.95),)  # moving the command back: integrates
    assert out == (0.5,)


def test_an_integral_step_that_leaves_the_commands_size_as_it_was_is_taken(pend):
    """Held only when it would make the command larger: here it turns 1/64 into -1/64 (every
    number exact in binary), both beyond the limit, and the step is taken."""
    cfg = _small(pend, integral_index=(0,), k=((2.0, 1.0, 0.5),), u_op=(0.25,), limits=(0.01,))
    state = LAW.initial_state(cfg)._replace(z=(-1.53125,))
    new, out, detail = _step(cfg, state, (0.5, 0.0), dt=0.125)
    assert detail[2] == (-0.015625,)  # held, it would have been +0.015625
    assert new.z == (-1.46875,) and out == (-0.01,)
    # a command exactly at its limit is not beyond it: the integrator moves
    at = cfg._replace(limits=(0.25,))
    new, out, _ = _step(at, state._replace(z=(-1.0625,)), (0.5, 0.0), dt=0.125)
    assert new.z == (-1.0,) and out == (-0.25,)  # held, it would have been -0.21875


def test_a_reference_programme_over_a_sample_field(pend):
    from types import SimpleNamespace

    cfg = _small(pend, ref_points=((0.0, (0.0, 0.0)), (10.0, (1.0, 0.5))), reference_over="t")
    new, out, detail = _step(cfg, LAW.initial_state(cfg), (0.5, 0.0),
                             sample=SimpleNamespace(t=4.0))
    assert new.ref == (pytest.approx(0.4), pytest.approx(0.2)) and detail[4] == new.ref
    assert out == (pytest.approx(0.2 - (2.0 * 0.1 - 0.2)),)


def test_a_new_stage_of_the_schedule_is_bumpless(pend):
    from types import SimpleNamespace

    points = (_point(1.0, 0.0, 1.0, 10.0), _point(1.0, 10.0, 1.0, 10.0),
              _point(2.0, 0.0, 3.0, 10.0))
    cfg = _small(pend, points=points, schedule_field="v", stage_field="s")
    state = LAW.initial_state(cfg)
    one, out1, _ = _step(cfg, state, (0.5, 0.0), sample=SimpleNamespace(v=5.0, s=1.0))
    assert one.stage == 1.0 and one.k_now == ((1.0, 2.0),)
    two, out2, _ = _step(cfg, one, (0.5, 0.0), sample=SimpleNamespace(v=5.0, s=2.0))
    assert two.k_now == ((3.0, 6.0),)
    assert out2 == (pytest.approx(out1[0], rel=1e-12),)  # the bias took up the jump
    assert two.bias == (pytest.approx((3.0 - 1.0) * 0.5 * math.exp(-0.02), rel=1e-12),)
    # no stage field: stage 0, the nearest stage's points
    nostage = cfg._replace(stage_field="")
    s0, _, _ = _step(nostage, state, (0.5, 0.0), sample=SimpleNamespace(v=5.0))
    assert s0.stage == 0.0 and s0.k_now == ((1.0, 2.0),)
    # the same stage again: no bias
    again, _, _ = _step(cfg, one, (0.5, 0.0), sample=SimpleNamespace(v=5.0, s=1.0))
    assert again.bias == (0.0,)


def test_configure_builds_the_loop_from_the_section(cart):
    c = _section(cart, "lqg", max_valid=[2.0], output_rate_limit=50.0, stale_periods=7,
                 blend_s=0.3, discrete=True)
    cfg = LAW.configure(cart, section=c)
    assert cfg.law is LAW and cfg.states == ("x_m", "v_m_s", "theta_rad", "omega_rad_s")
    assert (cfg.measure, cfg.measure_index, cfg.units) == (("x_m",), (0,), ("m",))
    assert cfg.q == (1.0, 1.0, 10.0, 1000.0) and cfg.r == (0.005,)
    assert (cfg.max_valid, cfg.output_rate, cfg.stale_periods, cfg.blend_s) == (
        (2.0,), 50.0, 7, 0.3)
    assert cfg.discrete and cfg.m is not None and len(cfg.m) == 4 and len(cfg.m[0]) == 1
    assert (cfg.control_period_ns, cfg.nominal_dt_s) == (10_000_000, pytest.approx(0.01))
    assert cfg.limits == (200.0,) and cfg.attitude == (2, 3)
    assert cfg.x_ref == tuple(getattr(cart.reference, s) for s in cfg.states)
    assert (cfg.points, cfg.schedule_field, cfg.ref_points, cfg.reference_over) == (
        (), "", (), "")
    plain = LAW.configure(cart, section=_section(cart, attitude_pitch="",
                                                 attitude_pitchspeed=""))
    assert plain.m is None and plain.attitude == (-1, -1)
    assert plain.max_valid == (0.0,) * 4 and plain.measure == plain.states
    assert not plain.discrete and plain.k != cfg.k


def test_configure_follows_the_booster_programme():
    sc = scn.load("booster", ["reference.programme_met_s=[0.0, 10.0]",
                              "reference.programme_pitch_deg=[90.0, 80.0]"])
    cfg = make_config(sc)
    assert cfg.reference_over == "met_s" and cfg.schedule_field and cfg.points
    rate = math.radians(-10.0) / 10.0
    assert cfg.ref_points == ((0.0, (pytest.approx(math.pi / 2), 0.0)),
                              (0.0, (pytest.approx(math.pi / 2), pytest.approx(rate))),
                              (10.0, (pytest.approx(math.radians(80.0)), pytest.approx(rate))),
                              (10.0, (pytest.approx(math.radians(80.0)), 0.0)))
