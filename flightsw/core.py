"""One control period of the flight software: a sample in, actuator commands out.

This is the code the node runs every period, in lockstep, in real time, on the HIL flight
computer and in replay alike; time comes only from the sample. It is the same for every
vehicle and every law:

1. the law reads its measurements from the sample (``Law.measure``: unit conversion, axis
   mapping and any estimation live in the law, once);
2. the failsafe: a non-finite measurement, one beyond its valid range, or ``stale_periods``
   periods without a sample put the outputs to the law's safe value in that same period and
   freeze the law; the first good sample resumes it without a kick (``Law.resume``), dt
   restarting from the nominal period;
3. dt from the sample timestamps, clamped to ``DT_BAND`` around the nominal period;
4. the law's step (saturation is in the law, so anti-windup sees the limit applied);
5. the command slew limit, and float32, MAVLink's wire type, on every output.

A law's configuration and state are NamedTuples of numbers with these fields besides its own:
configuration ``law`` (the law's ``LAW``), ``control_period_ns``, ``nominal_dt_s``,
``stale_periods``, ``max_valid`` (per measurement, 0: no limit), ``output_rate`` (slew
limit per second in the outputs' unit, 0: none); state ``last_t_ns``, ``steps``,
``invalid_samples``, ``stale_periods``, ``failsafe``, ``outputs``.
"""

from __future__ import annotations

import math
from typing import Any

from bridge.wire.contract import float32
from bridge.wire.vehicle import LawSpec

DT_BAND = (0.5, 2.0)  # dt from timestamps is clamped to this band around the nominal period


class Law(LawSpec):
    """A control law's runtime, called by ``control_step``; a law module's ``LAW``."""

    def configure(self, sc, **options) -> Any:
        """The law's configuration for scenario ``sc`` (gains designed here, as numbers).
        ``options``: ``preset``, ``anti_windup``, ``fin_deg``, ... as the law takes them; an
        option the law does not take is a ValueError that says so."""
        raise NotImplementedError

    def initial_state(self, cfg) -> Any:
        raise NotImplementedError

    def measure(self, cfg, sample) -> tuple[float, ...]:
        """The measurements the failsafe checks, in SI units, from a sample."""
        raise NotImplementedError

    def sensor_names(self, cfg) -> tuple[tuple[str, str], ...]:
        """(noun, unit) per measurement, for the failsafe's texts: ("gyro", "rad/s")."""
        raise NotImplementedError

    def output_noun(self, cfg) -> str:
        """What the outputs are called in a failsafe text: "fins"."""
        return "outputs"

    def safe_outputs(self, cfg, state) -> tuple[float, ...]:
        """The outputs while the failsafe holds (neutral)."""
        return (0.0,) * len(state.outputs)

    def step(self, cfg, state, sample, y: tuple[float, ...], dt: float):
        """(state with the law's own fields advanced, outputs before the slew limit, detail
        for ``info``)."""
        raise NotImplementedError

    def resume(self, cfg, state):
        """The state with which control resumes after a failsafe, without a kick."""
        return state

    def slews(self, cfg) -> bool:
        """Whether the slew limit applies (not to a fixed open-loop command)."""
        return True

    def info(self, cfg, state, t_ns: int, sample_seq: int, y, detail, outputs,
             failsafe: str = ""):
        """The law's info record of one period; ``detail`` is None when the law did not run
        (no sample, or the failsafe)."""
        raise NotImplementedError

    def commands_of(self, info) -> tuple[float, ...]:
        """The commands an info record says were sent (replay compares them)."""
        raise NotImplementedError

    def attitude(self, cfg, info, prev: tuple[float, ...], dt: float
                 ) -> tuple[float, ...] | None:
        """(roll, pitch, yaw [rad], rollspeed, pitchspeed, yawspeed [rad/s]) after the step
        ``info`` records, from the estimate before it (``prev``) and the period ``dt``; None
        when the law knows no attitude."""
        return None

    def override(self, cfg, name: str, value: float):
        """``cfg`` with one gain replaced before the flight (``replay --gain kp=3.5``)."""
        raise ValueError(f"the {self.name} law takes no gain {name!r}")

    def params(self, cfg) -> tuple:
        """The parameters a ground station sees (``flightsw.params.Param``)."""
        return ()

    def apply_param(self, cfg, state, name: str, value: float):
        """(cfg, state) with parameter ``name`` at ``value`` (already checked)."""
        raise KeyError(name)

    def refuse_param(self, cfg, name: str, value: float) -> tuple[str, str]:
        """A law's own reason to refuse a value in range: (full text, STATUSTEXT)."""
        return "", ""


def check_reference_over(sc, section, where: str) -> None:
    """A law's ``reference_over`` names a field of the sample, and the vehicle has a
    reference programme (``reference_points``) to run over it."""
    if not section.reference_over:
        return
    import msgspec

    from bridge.wire.scenario import check

    spec = sc.vehicle_spec
    names = [f.name for f in msgspec.structs.fields(spec.sample)]
    check(sc, section.reference_over in names, f"{where} reference_over",
          f"must be a field of the vehicle's sample, got {section.reference_over!r}")
    check(sc, hasattr(spec, "reference_points"), f"{where} reference_over",
          f"{spec.kind} has no reference programme")


def controller_name(sc) -> str:
    """The name of a scenario's default controller: its preset, or its law's name."""
    return getattr(sc.controller, "preset", None) or sc.controller.law


def make_config(sc, controller: str | None = None, **options):
    """The loop's configuration for a scenario: the law of ``[controller]``, or of
    ``[controllers.<controller>]`` when the scenario has one by that name; otherwise
    ``controller`` is a preset of the default law (``options["preset"]``)."""
    name = controller
    section = sc.controller
    if name is not None and name in sc.controllers:
        section = sc.controllers[name]
    elif name is not None and name != sc.controller.law:
        options["preset"] = name
    from bridge.wire import plugins

    law = plugins.law(section.law)
    return law.configure(sc, section=section, **options)


def law_options(anti_windup: str = "conditional", fin_deg: float | None = None,
                step_at_s: float | None = None) -> dict:
    """The command line's law options as ``make_config`` takes them: a fixed deflection and
    its step time only when given (most laws take neither)."""
    out: dict = {"anti_windup": anti_windup}
    if fin_deg is not None:
        out["fin_deg"] = fin_deg
    if step_at_s is not None:
        out["step_at_s"] = step_at_s
    return out


def initial_state(cfg):
    return cfg.law.initial_state(cfg)


def sample_order(last_seq: int, seq: int) -> tuple[str, int]:
    """Where a sample's ``seq`` stands after the last one used (-1: none yet): "duplicate",
    "old" (out of order), or "new", with the number of samples lost in between."""
    if seq == last_seq:
        return "duplicate", 0
    if seq < last_seq:
        return "old", 0
    return "new", seq - last_seq - 1 if last_seq >= 0 else 0


def is_control_sample(cfg, sample) -> bool:
    """In lockstep the loop runs on the samples that fall on its own period."""
    return sample.t_ns % cfg.control_period_ns == 0


def _why(cfg, law: Law, y) -> str:
    for (noun, unit), v, lim in zip(law.sensor_names(cfg), y, cfg.max_valid, strict=True):
        if not math.isfinite(v):
            return f"{noun} not finite"
        if lim and abs(v) > lim:
            return f"{noun} {v:+.0f} {unit} over range"
    return ""


def control_step(cfg, state, sample, t_ns: int | None = None):
    """Run one control period. ``sample`` is the newest sample, or None when none came this
    period (then ``t_ns`` says when the period is). Returns the new state, the commands
    (float32 as on the wire, one per actuator), the law's info record, and a status text when
    the failsafe state changed ("" otherwise; at most 50 characters, STATUSTEXT's limit)."""
    law: Law = cfg.law
    t = sample.t_ns if sample is not None else t_ns
    y = law.measure(cfg, sample) if sample is not None else None
    why = ""
    if sample is None:
        stale = state.stale_periods + 1
        if stale >= cfg.stale_periods:
            why = f"no {law.sensor_names(cfg)[0][0]} for {cfg.stale_periods} periods"
    else:
        stale = 0
        why = _why(cfg, law, y)

    if sample is None and not why:
        # no new data, not yet a failsafe: hold the last commands, leave the law alone
        new_state = state._replace(steps=state.steps + 1, stale_periods=stale)
        return new_state, state.outputs, law.info(cfg, state, t, -1, y, None,
                                                  state.outputs), ""
    if why:
        status = "" if state.failsafe else f"FAILSAFE {why}: {law.output_noun(cfg)} neutral"
        safe = law.safe_outputs(cfg, state)
        new_state = state._replace(steps=state.steps + 1, stale_periods=stale, failsafe=why,
                                   invalid_samples=state.invalid_samples + (sample is not None),
                                   outputs=safe)
        return new_state, safe, law.info(cfg, state, t, sample.seq if sample else -1, y,
                                         None, safe, why), status

    status = ""
    if state.failsafe:  # good data again: resume without a kick
        status = "FAILSAFE cleared: control resumed"
        state = law.resume(cfg, state)._replace(last_t_ns=-1, failsafe="")
    nominal = cfg.nominal_dt_s
    if state.last_t_ns < 0:
        dt = nominal
    else:
        dt = (sample.t_ns - state.last_t_ns) * 1e-9
        dt = min(max(dt, DT_BAND[0] * nominal), DT_BAND[1] * nominal)
    before = state
    state, raw, detail = law.step(cfg, state, sample, y, dt)
    rate = cfg.output_rate if law.slews(cfg) else 0.0
    if rate:
        lim = rate * dt
        prev = before.outputs
        raw = tuple(min(max(u, p - lim), p + lim) for u, p in zip(raw, prev, strict=True))
    outputs = tuple(float32(u) for u in raw)
    new_state = state._replace(last_t_ns=sample.t_ns, steps=before.steps + 1, stale_periods=0,
                               failsafe="", outputs=outputs)
    return new_state, outputs, law.info(cfg, before, t, sample.seq, y, detail, outputs), status
