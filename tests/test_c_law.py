"""The flight computer's C law (``flightsw/c``) against the Python law it was written from.

Each property runs twice: on the library loaded with ctypes (``flightsw.c_law``), and on the
same C source built with AddressSanitizer and UndefinedBehaviorSanitizer, driven over pipes
(``flightsw/c/test/pid_driver.c``), where any report aborts the driver and fails the test.
The agreement rule (float32 rounding, the anti-windup decision inside its rounding band) is
``float32_bound``'s."""

from __future__ import annotations

import math
import subprocess

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as hs

from bridge.wire import scenario as scn
from bridge.wire.contract import float32
from flightsw import c_law
from flightsw.core import make_config
from flightsw.laws.pid import ANTI_WINDUP_MODES, PidGains, PidInfo, PidLimits, PidState
from plant_server.vehicles.rocket import ImuSample

from float32_bound import (
    SLACK,
    LoopMirror,
    check_pid_step,
    float32_config,
    pid_bound,
)

DRIVER = c_law.SANITIZED / "pid-driver"
PERIOD_NS = 10_000_000


def _needs_compiler() -> None:
    if c_law.compiler() is None:
        pytest.skip("no C compiler: set CC or install cc to build flightsw/c")


def _hex(x: float) -> str:
    return float.hex(float(x))


class DriverLaw:
    """``flightsw.c_law.CLaw``'s calls answered by the sanitized driver, one line each."""

    def __init__(self):
        self.proc = subprocess.Popen([str(DRIVER)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=c_law.sanitizer_env())

    def ask(self, *fields) -> list[str]:
        line = " ".join(str(f) for f in fields)
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline().split()
        if not answer or answer[0] == "error":
            self.proc.kill()
            raise AssertionError(f"the sanitized driver failed on {line!r}: {answer}\n"
                                 f"{self.proc.stderr.read()}")
        return answer

    def close(self) -> tuple[int, str]:
        _, err = self.proc.communicate(timeout=30)
        return self.proc.returncode, err

    @staticmethod
    def _pid(f: list[str]) -> tuple[PidState, PidInfo]:
        x = [float.fromhex(v) for v in f]
        return (PidState(*x[0:4], bool(x[4])),
                PidInfo(*x[5:11], bool(x[11]), bool(x[12])))

    def pid_step(self, gains, limits, state, reference, measurement, dt):
        f = self.ask("pid", *map(_hex, (gains.kp, gains.ki, gains.kd, gains.tf,
                                        limits.output_limit,
                                        c_law.ANTI_WINDUP[limits.anti_windup],
                                        state.integrator, state.derivative, state.prev_error,
                                        state.output, int(state.started), reference,
                                        measurement, dt)))
        return self._pid(f)

    def loop(self, cfg) -> DriverLoop:
        return DriverLoop(self, cfg)


class DriverLoop:
    def __init__(self, driver: DriverLaw, cfg):
        self.driver, self.cfg = driver, cfg
        g = cfg.gains
        driver.ask("cfg", *map(_hex, (g.kp, g.ki, g.kd, g.tf, cfg.limits.output_limit,
                                      c_law.ANTI_WINDUP[cfg.limits.anti_windup],
                                      cfg.reference_rad_s, cfg.sign, cfg.output_scale_rad,
                                      cfg.output_rate_rad_s, cfg.max_valid_rate_rad_s,
                                      cfg.stale_periods)), cfg.control_period_ns)
        self.pid = PidState()

    def step(self, roll_rate_rad_s, t_ns):
        has = roll_rate_rad_s is not None
        f = self.driver.ask("step", int(has), t_ns,
                            _hex(roll_rate_rad_s if has else math.nan))
        fin, failsafe, status = float.fromhex(f[0]), int(f[1]), int(f[2])
        self.pid, info = DriverLaw._pid(f[4:])
        fs = c_law.FAILSAFES[failsafe]
        text = c_law.status_text(c_law.STATUSES[status], fs, self.cfg.stale_periods,
                                 float32(roll_rate_rad_s) if has else math.nan)
        return fin, c_law.LoopInfo(info, math.nan, float.fromhex(f[3]), fin, fs, text)


@pytest.fixture(scope="module", params=["ctypes", "sanitized"])
def law(request):
    _needs_compiler()
    if request.param == "ctypes":
        c_law.build()
        yield c_law.CLaw()
        return
    c_law.build("asan")
    driver = DriverLaw()
    yield driver
    rc, err = driver.close()
    assert rc == 0 and "runtime error" not in err and "Sanitizer" not in err, err


def _pid_state(loop) -> PidState:
    return loop.state.pid if isinstance(loop, c_law.CLoop) else loop.pid


# --- inputs ------------------------------------------------------------------------------------

def f32(lo: float, hi: float):
    """Float32 values from about ``lo`` to about ``hi`` (the ends rounded to float32)."""
    return hs.floats(float32(lo), float32(hi), width=32, allow_subnormal=False)


gains_st = hs.builds(
    PidGains,
    kp=hs.one_of(f32(0.0, 20.0), f32(-1e3, 1e3)),
    ki=hs.one_of(hs.just(0.0), f32(0.0, 20.0), f32(-1e3, 1e3)),
    kd=hs.one_of(hs.just(0.0), f32(0.0, 2.0), f32(-1e3, 1e3)),
    tf=hs.one_of(hs.just(0.0), f32(0.0, 1.0), f32(0.0, 1e2)), form=hs.just("parallel"))
limits_st = hs.builds(PidLimits, output_limit=hs.one_of(f32(2.0 ** -10, 10.0), f32(0.1, 1e3)),
                      anti_windup=hs.sampled_from(ANTI_WINDUP_MODES))


@hs.composite
def states(draw, limit: float):
    """Saturated states (integrator and output at or beyond the limit) as well as inside."""
    lim = float32(limit)
    near = hs.sampled_from([lim, -lim, float32(lim * 0.5), float32(-lim * 0.999), 0.0])
    return PidState(
        integrator=draw(hs.one_of(near, f32(-2 * lim, 2 * lim), f32(-1e6, 1e6))),
        derivative=draw(hs.one_of(hs.just(0.0), f32(-10.0, 10.0), f32(-1e6, 1e6))),
        prev_error=draw(hs.one_of(hs.just(0.0), f32(-10.0, 10.0), f32(-1e6, 1e6))),
        output=draw(hs.one_of(near, f32(-lim, lim))),
        started=draw(hs.booleans()))


@hs.composite
def pid_cases(draw):
    gains, limits = draw(gains_st), draw(limits_st)
    state = draw(states(limits.output_limit))
    reference = draw(hs.one_of(hs.just(0.0), f32(-10.0, 10.0), f32(-1e6, 1e6)))
    measurement = draw(hs.one_of(f32(-1.0, 1.0), f32(-40.0, 40.0), f32(-1e6, 1e6)))
    dt = draw(hs.one_of(hs.just(float32(0.01)), f32(0.002, 0.05), f32(2.0 ** -20, 10.0)))
    return gains, limits, state, reference, measurement, dt


# An ambiguous case, found by search: u_try is within float32 rounding of the limit, so the
# two laws take different conditional anti-windup branches (the Python law holds the
# integrator at 0.125, the C law integrates it to 0.1254864); both are right.
AMBIGUOUS = (PidGains(kp=1.0, ki=1.0), PidLimits(0.25, "conditional"),
             PidState(integrator=0.125), 0.0, float.fromhex("-0x1.fe02p-4"), 2.0 ** -8)


# --- the law -----------------------------------------------------------------------------------

@settings(max_examples=400, deadline=None)
@given(case=pid_cases())
@example(case=AMBIGUOUS)
def test_the_c_step_agrees_with_pid_step_within_float32_rounding(law, case):
    check_pid_step(law, *case)


def test_an_ambiguous_anti_windup_decision_may_go_either_way(law):
    """The rule's band is exercised: here the C law takes the other branch, and the rule
    accepts it because that branch, computed by the Python law, matches within its bound."""
    gains, limits, state, r, m, dt = AMBIGUOUS
    assert pid_bound(gains, limits, state, r, m, dt).ambiguous
    assert check_pid_step(law, *AMBIGUOUS) == "other"


non_finite = hs.sampled_from([math.nan, math.inf, -math.inf])


@settings(max_examples=100, deadline=None)
@given(gains=gains_st, limits=limits_st, data=hs.data(),
       bad=hs.sampled_from(["reference", "measurement", "dt", "dt <= 0"]))
def test_non_finite_inputs_and_bad_dt_leave_the_state_alone_in_both(law, gains, limits, data,
                                                                    bad):
    state = data.draw(states(limits.output_limit))
    args = {"reference": 0.0, "measurement": data.draw(f32(-10.0, 10.0)), "dt": 0.01}
    if bad == "dt <= 0":
        args["dt"] = data.draw(hs.sampled_from([0.0, -0.0, -0.01, -1e6]))
    else:
        args[bad] = data.draw(non_finite)
    c_state, c_info = law.pid_step(gains, limits, state, args["reference"],
                                   args["measurement"], args["dt"])
    assert not c_info.valid and c_info.output == 0.0
    assert c_state == state
    assert check_pid_step(law, gains, limits, state, args["reference"], args["measurement"],
                          args["dt"]) == "same"


def test_a_term_beyond_float_range_is_an_invalid_step_not_an_infinite_state(law):
    """Where float32 overflows and float64 does not, the laws part: the C law refuses the
    step rather than carry infinity in its filter (the loop's gyro range check keeps such
    readings from it in flight)."""
    state = PidState(integrator=0.125, derivative=0.25, prev_error=0.375, started=True)
    for gains, m in ((PidGains(kp=1e30), 1e10), (PidGains(kp=1.0, kd=1e30, tf=0.0), 1e10)):
        c_state, c_info = law.pid_step(gains, PidLimits(1.0), state, 0.0, m, 1e-3)
        assert not c_info.valid and c_info.output == 0.0 and c_state == state


def test_saturation_and_anti_windup_act_in_the_c_law(law):
    """Behaviour, not agreement: 2 s of an error the fins cannot correct."""
    gains = PidGains(kp=1.0, ki=5.0)
    out = {}
    for mode in ANTI_WINDUP_MODES:
        s = PidState()
        for _ in range(200):
            s, info = law.pid_step(gains, PidLimits(0.5, mode), s, 1.0, 0.0, 0.01)
        assert info.output == float32(0.5) and info.saturated
        out[mode] = s.integrator
    assert out["none"] == pytest.approx(10.0, rel=1e-5)  # wound up: 5 * 1 * 2 s
    assert out["clamp"] == float32(0.5)
    assert out["conditional"] < 0.5  # held once the output saturated


# --- the control period ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ksp_config():
    """The KSP rocket's loop (its gyro reports rad/s on +x: the sample is the measurement)."""
    return make_config(scn.load("ksp"))


@hs.composite
def loop_cases(draw, base):
    gains = draw(hs.builds(PidGains, kp=f32(0.0, 20.0), ki=f32(0.0, 20.0),
                           kd=hs.one_of(hs.just(0.0), f32(0.0, 2.0)),
                           tf=hs.one_of(hs.just(0.0), f32(0.0, 1.0)),
                           form=hs.just("parallel")))
    cfg = float32_config(base._replace(
        gains=gains,
        limits=base.limits._replace(anti_windup=draw(hs.sampled_from(ANTI_WINDUP_MODES))),
        reference_rad_s=draw(hs.one_of(hs.just(0.0), f32(-1.0, 1.0))),
        output_rate=math.radians(draw(hs.one_of(hs.just(0.0), f32(1.0, 500.0)))),
        stale_periods=draw(hs.integers(1, 4))))
    period = cfg.control_period_ns
    gap = hs.one_of(hs.just(period), hs.sampled_from([period // 3, 3 * period, 2 * period]),
                    hs.integers(period // 4, 4 * period))
    value = hs.one_of(f32(-0.5, 0.5), f32(-3.0, 3.0), f32(-40.0, 40.0),
                      hs.sampled_from([math.nan, math.inf, -math.inf]))
    events = draw(hs.lists(hs.tuples(hs.booleans(), gap, value), min_size=1, max_size=60))
    return cfg, events


def _fly(law, cfg, events) -> LoopMirror:
    """Both loops through a sequence of (sample?, gap, roll rate) events; a missing sample
    is a period without one, at the time the host program's timer would run it."""
    loop, mirror = law.loop(cfg), LoopMirror(cfg)
    t, last = 0, None
    for seq, (has, gap, value) in enumerate(events):
        if has or last is None:
            t = gap if last is None else last + gap
            sample = ImuSample(seq=seq, t_ns=t, gyro=(value, 0.0, 0.0), accel=(0.0, 0.0, 0.0),
                               baro_alt_m=0.0)
            fin, info = loop.step(value, t)
        else:
            t, sample = last + cfg.control_period_ns, None
            fin, info = loop.step(None, t)
        last = t
        mirror.step(sample, t, fin, _pid_state(loop), info.failsafe, info.status)
    return mirror


@settings(max_examples=150, deadline=None)
@given(data=hs.data())
def test_the_c_loop_agrees_with_control_step_over_sequences(law, ksp_config, data):
    """Failsafes (stale, non-finite, over range) and their clearing, dt clamped from jittered
    sample times, sign, output scale and slew limit, the errors carried along."""
    cfg, events = data.draw(loop_cases(ksp_config))
    _fly(law, cfg, events)


def test_the_c_loop_holds_then_neutralises_then_resumes_without_a_kick(law, ksp_config):
    cfg = float32_config(ksp_config._replace(stale_periods=3))
    loop = law.loop(cfg)
    fins = [loop.step(0.2, k * PERIOD_NS)[0] for k in range(5)]
    held = [loop.step(None, (5 + k) * PERIOD_NS) for k in range(3)]
    assert [f for f, _ in held[:2]] == [fins[-1]] * 2 and held[2][0] == 0.0
    assert held[2][1].status == "FAILSAFE no gyro for 3 periods: fins neutral"
    integrator = _pid_state(loop).integrator
    fin, info = loop.step(0.2, 8 * PERIOD_NS)
    assert info.status == "FAILSAFE cleared: control resumed"
    assert info.pid.d == 0.0 and info.dt_s == float32(0.01)  # no kick, dt from nominal
    assert _pid_state(loop).integrator == pytest.approx(integrator + cfg.gains.ki * -0.2 * 0.01,
                                                        rel=1e-6)


def test_the_sequence_bound_is_not_loose(law, ksp_config):
    """The bound is a bound, not a guess hundreds of times too large: over a long run of
    ordinary samples the worst fin difference comes within a twentieth of it."""
    import random

    rnd = random.Random(7)
    worst = 0.0
    for mode in ANTI_WINDUP_MODES:
        cfg = float32_config(ksp_config._replace(
            gains=PidGains(kp=0.499, ki=0.6707, kd=0.338, tf=0.778),
            limits=ksp_config.limits._replace(anti_windup=mode)))
        events = [(True, PERIOD_NS + rnd.randint(-2_000_000, 2_000_000),
                   float32(rnd.uniform(-0.3, 0.3))) for _ in range(300)]
        worst = max(worst, _fly(law, cfg, events).worst)
    assert 1 / 20 < worst <= SLACK


# --- the binding -------------------------------------------------------------------------------

def test_a_missing_library_says_how_to_build_it(tmp_path):
    with pytest.raises(c_law.CLawError, match=r"make -C .*flightsw/c"):
        c_law.CLaw(tmp_path / "libarcpid.so")


def test_the_binding_refuses_what_the_c_law_does_not_have(ksp_config):
    _needs_compiler()
    c_law.build()
    law = c_law.CLaw()
    with pytest.raises(ValueError, match="parallel form only"):
        law.pid_step(PidGains(1.0, 0.0, 1.0, 0.5, form="thesis"), PidLimits(1.0), PidState(),
                     0.0, 0.0, 0.01)
    with pytest.raises(ValueError, match="no gain schedule"):
        law.loop(make_config(scn.load("vanguard"), "pi-vanguard-scheduled"))
