"""The control period (flightsw/core.py) with a law of its own: the loop is vehicle-blind, so
its contract with a law (what it passes, what it keeps, what it says) is tested here on a small
law that records what it is given, not through the roll law's habits. The roll law's
behaviour in the loop is in test_controller.py."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple

import pytest

from bridge.wire.scenario import ScenarioError
from flightsw import core
from plant_server.vehicles.rocket import ImuSample

PERIOD_NS = 10_000_000


class Cfg(NamedTuple):
    law: object
    control_period_ns: int = PERIOD_NS
    nominal_dt_s: float = 0.01
    stale_periods: int = 3
    max_valid: tuple[float, ...] = (2.0, 0.0)  # the first reading bounded, the second not
    output_rate: float = 0.0
    names: tuple = (("gyro", "rad/s"), ("baro", "m"))
    noun: str = "fins"
    safe: tuple[float, ...] = (0.25, -0.25)  # not zero: the loop must use the law's own
    gain: float = 1.0
    slews: bool = True
    outputs: int = 2  # how many the law returns


class State(NamedTuple):
    last_t_ns: int = -1
    steps: int = 0
    invalid_samples: int = 0
    stale_periods: int = 0
    failsafe: str = ""
    outputs: tuple[float, ...] = (0.0, 0.0)
    dts: tuple[float, ...] = ()  # dt of each step the law ran
    resumed: int = 0


class Info(NamedTuple):
    seq: int
    t_ns: int
    sample_seq: int
    y: tuple | None
    ran: bool
    outputs: tuple
    failsafe: str
    state_failsafe: str


class Recorder(core.Law):
    """Output ``gain * y[0]`` on every actuator; every hook depends on ``cfg``, so the loop
    must pass the configuration it was given."""

    name = "recorder"

    def initial_state(self, cfg):
        return State()

    def measure(self, cfg, sample):
        return (sample.gyro[0], sample.baro_alt_m)

    def sensor_names(self, cfg):
        return cfg.names

    def output_noun(self, cfg):
        return cfg.noun

    def safe_outputs(self, cfg, state):
        return cfg.safe

    def step(self, cfg, state, sample, y, dt):
        return state._replace(dts=state.dts + (dt,)), (cfg.gain * y[0],) * cfg.outputs, "ran"

    def resume(self, cfg, state):
        return state._replace(resumed=state.resumed + cfg.outputs)

    def slews(self, cfg):
        return cfg.slews

    def info(self, cfg, state, t_ns, sample_seq, y, detail, outputs, failsafe=""):
        if not isinstance(cfg, Cfg):  # a real law's info reads its configuration
            raise TypeError(f"info was given {cfg!r}, not the loop's configuration")
        return Info(state.steps, t_ns, sample_seq, y, detail == "ran", outputs, failsafe,
                    state.failsafe)


LAW = Recorder()


def sample(k: int, p: float = 0.5, alt: float = 100.0) -> ImuSample:
    return ImuSample(seq=100 + k, t_ns=k * PERIOD_NS, gyro=(p, 0.0, 0.0), accel=(0.0, 0.0, 0.0),
                     baro_alt_m=alt)


def step(cfg, state, k, s="good"):
    """One period at k: a good sample (default), ``None`` (none came) or the sample given."""
    if s == "good":
        s = sample(k)
    return core.control_step(cfg, state, s, t_ns=k * PERIOD_NS)


# --- a period without a sample ------------------------------------------------------------------


def test_missing_samples_hold_the_commands_then_trip_after_stale_periods():
    cfg = Cfg(LAW)
    state, out, info, status = step(cfg, State(), 0)
    assert out == (0.5, 0.5) and status == ""
    for k in (1, 2):  # stale_periods = 3: two periods without a sample hold the commands
        state, out, info, status = step(cfg, state, k, None)
        assert out == (0.5, 0.5) and status == "" and state.failsafe == ""
        assert state.stale_periods == k and state.steps == k + 1
        assert info == Info(k, k * PERIOD_NS, -1, None, False, (0.5, 0.5), "", "")
        assert state.dts == (0.01,)  # the law was left alone
    state, out, info, status = step(cfg, state, 3, None)
    assert status == "FAILSAFE no gyro for 3 periods: fins neutral"
    assert out == cfg.safe and state.outputs == cfg.safe
    assert state.failsafe == "no gyro for 3 periods"
    assert state.stale_periods == 3 and state.steps == 4
    assert state.invalid_samples == 0  # nothing bad came: nothing came
    assert info == Info(3, 3 * PERIOD_NS, -1, None, False, cfg.safe, "no gyro for 3 periods",
                        "")
    state, out, info, status = step(cfg, state, 4, None)
    assert status == "" and out == cfg.safe  # said once, held
    assert state.stale_periods == 4 and state.steps == 5
    # a sample again: control resumes, the count of periods without one starts again
    state, out, info, status = step(cfg, state, 5)
    assert status == "FAILSAFE cleared: control resumed"
    assert state.stale_periods == 0 and state.failsafe == "" and state.steps == 6
    assert state.dts == (0.01, 0.01)  # dt restarts from the nominal period after the gap
    assert state.resumed == cfg.outputs
    assert info.state_failsafe == "" and info.failsafe == "" and info.ran
    state, _, _, _ = step(cfg, state, 6, None)
    assert state.stale_periods == 1 and state.failsafe == ""


def test_the_stale_text_names_the_laws_first_sensor():
    cfg = Cfg(LAW, stale_periods=1, names=(("encoder", "rad"), ("baro", "m")), noun="rotors")
    state, _, _, _ = step(cfg, State(), 0)
    _, _, _, status = step(cfg, state, 1, None)
    assert status == "FAILSAFE no encoder for 1 periods: rotors neutral"


def test_a_good_sample_after_missing_ones_resets_the_stale_count():
    cfg = Cfg(LAW)
    state, _, _, _ = step(cfg, State(), 0)
    state, _, _, _ = step(cfg, state, 1, None)
    state, _, _, status = step(cfg, state, 2)
    assert state.stale_periods == 0 and status == ""
    for k in (3, 4):
        state, _, _, _ = step(cfg, state, k, None)
    assert state.failsafe == ""  # two again, not three


# --- a bad sample -------------------------------------------------------------------------------


def test_a_bad_sample_puts_the_laws_safe_outputs_and_says_so_once():
    cfg = Cfg(LAW)
    state, _, _, _ = step(cfg, State(), 0)
    state, out, info, status = step(cfg, state, 1, sample(1, p=math.inf))
    assert status == "FAILSAFE gyro not finite: fins neutral"
    assert out == cfg.safe and state.outputs == cfg.safe
    assert state.invalid_samples == 1 and state.stale_periods == 0 and state.steps == 2
    assert info == Info(1, PERIOD_NS, 101, (math.inf, 100.0), False, cfg.safe,
                        "gyro not finite", "")
    state, out, info, status = step(cfg, state, 2, sample(2, alt=math.nan))
    assert status == "" and out == cfg.safe  # still in failsafe: no new text
    assert info.failsafe == "baro not finite" and state.failsafe == "baro not finite"
    assert state.invalid_samples == 2
    state, _, _, status = step(cfg, state, 3, None)  # and a missing one counts as stale
    assert state.stale_periods == 1 and state.invalid_samples == 2 and status == ""


def test_the_valid_range_is_inclusive_and_zero_means_unbounded():
    cfg = Cfg(LAW)
    state, out, _, status = step(cfg, State(), 0, sample(0, p=2.0, alt=1e12))
    assert status == "" and out == (2.0, 2.0)
    _, _, _, status = step(cfg, state, 1, sample(1, p=-2.0000001))
    assert status == "FAILSAFE gyro -2 rad/s over range: fins neutral"


# --- the step itself ----------------------------------------------------------------------------


def test_a_normal_period_says_nothing():
    state, out, info, status = step(Cfg(LAW), State(), 0)
    assert status == "" and isinstance(status, str)
    assert state.steps == 1 and state.stale_periods == 0 and state.last_t_ns == 0
    assert info == Info(0, 0, 100, (0.5, 100.0), True, (0.5, 0.5), "", "")


def test_a_law_that_does_not_slew_is_not_slew_limited():
    cfg = Cfg(LAW, output_rate=25.0)  # 0.25 per period
    state, out, _, _ = step(cfg, State(), 0)
    assert out == (0.25, 0.25)
    state, out, _, _ = step(cfg._replace(slews=False), State(), 0)
    assert out == (0.5, 0.5)


def test_a_law_with_the_wrong_number_of_outputs_or_names_is_an_error():
    with pytest.raises(ValueError):
        step(Cfg(LAW, output_rate=1.0, outputs=1), State(), 0)
    with pytest.raises(ValueError):
        step(Cfg(LAW, names=(("gyro", "rad/s"),)), State(), 0)


def test_the_base_laws_defaults():
    law = core.Law()
    law.name = "bare"
    assert law.output_noun(None) == "outputs"
    assert law.slews(None) is True
    assert law.refuse_param(None, "X", 1.0) == ("", "")
    assert law.safe_outputs(None, State(outputs=(1.0, 2.0, 3.0))) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="the bare law takes no gain 'kq'"):
        law.override(None, "kq", 1.0)
    with pytest.raises(KeyError, match="RR_X"):
        law.apply_param(None, None, "RR_X", 1.0)


# --- helpers around the loop --------------------------------------------------------------------


def test_sample_order():
    assert core.sample_order(-1, 0) == ("new", 0)
    assert core.sample_order(-1, 5) == ("new", 0)  # the first sample: nothing counted lost
    assert core.sample_order(4, 5) == ("new", 0)
    assert core.sample_order(4, 8) == ("new", 3)
    assert core.sample_order(4, 4) == ("duplicate", 0)
    assert core.sample_order(4, 2) == ("old", 0)
    assert core.sample_order(0, 1) == ("new", 0)
    assert core.sample_order(0, 3) == ("new", 2)  # from seq 0, not only from "none yet"
    assert core.sample_order(0, 0) == ("duplicate", 0)


def test_controller_name_is_the_preset_or_else_the_law():
    def sc(**c):
        return SimpleNamespace(controller=SimpleNamespace(law="roll", **c))

    assert core.controller_name(sc(preset="pi-ksp")) == "pi-ksp"
    assert core.controller_name(sc(preset=None)) == "roll"
    assert core.controller_name(sc()) == "roll"


def test_law_options_pass_a_deflection_and_a_step_time_only_when_given():
    assert core.law_options() == {"anti_windup": "conditional"}
    assert core.law_options("clamp", fin_deg=0.0, step_at_s=0.0) == {
        "anti_windup": "clamp", "fin_deg": 0.0, "step_at_s": 0.0}
    assert core.law_options(fin_deg=2.5) == {"anti_windup": "conditional", "fin_deg": 2.5}


def test_reference_over_must_be_a_sample_field_of_a_vehicle_with_a_programme():
    spec = SimpleNamespace(sample=ImuSample, kind="rocket")
    sc = SimpleNamespace(vehicle_spec=spec, source=Path("flight.toml"))
    core.check_reference_over(sc, SimpleNamespace(reference_over=""), "[controller]")
    with pytest.raises(ScenarioError, match=r"^flight\.toml: \[controller\] reference_over: "
                                            r"must be a field of the vehicle's sample, got 'met'"):
        core.check_reference_over(sc, SimpleNamespace(reference_over="met"), "[controller]")
    with pytest.raises(ScenarioError, match=r"^flight\.toml: \[controllers\.b\] reference_over: "
                                            r"rocket has no reference programme$"):
        core.check_reference_over(sc, SimpleNamespace(reference_over="t_ns"), "[controllers.b]")
    spec.reference_points = lambda sc: ()
    core.check_reference_over(sc, SimpleNamespace(reference_over="t_ns"), "[controller]")
