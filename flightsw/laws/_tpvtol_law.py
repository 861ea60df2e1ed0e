"""The frame the tPVTOL's three controller families (``tpvtol-linear``,
``tpvtol-backstepping``, ``tpvtol-sliding-mode``) share: the measurements, the estimator,
the reference, the mixer and limits, the info record and the parameters every family has.

A family gives its ``[controller]`` fields (on top of ``TpvtolController``'s), its gains
(``gains``), the state its control law keeps (``initial_family``) and the law itself:
``control(cfg, family_state, x, ref, dt) -> (family_state, (f, tau_B, tau_CB), theta_B_ref,
errors)``, from the estimated state ``x`` (the document's x1..x8) and the reference
``(x_C, z_C, theta_C)``. The frame then mixes ``f`` and ``tau_B`` into the rotors' thrusts
(``mix``) and limits every command as the document's section 5 does: each rotor and the
translational inputs within ``f_max``, ``|tau_CB| <= 4 m_C g l2``, ``|theta_B_ref| < 0.34``.

The failsafe (``flightsw.core``) checks the sensors: a non-finite one, or a fix older than
``max_fix_age_s`` (``fix_age_s`` is one of the measurements, its range that age), holds the
model's hover commands. A fix that is merely not new is no failure: the estimator runs on the
IMU until the next one. None of the families integrates, so a gain set takes effect at the
next step with nothing to take up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, NamedTuple

from bridge.wire.contract import Message, doc
from bridge.wire.scenario import check
from flightsw.core import Law
from flightsw.laws._tpvtol_estimator import (
    EstimatorConfig,
    EstimatorState,
    TpvtolModel,
    estimate,
    estimator_config,
    hover,
    mix,
    model_of,
    unmixed,
)
from flightsw.params import Param

MEASUREMENTS = (("gyro_rad_s", "rad/s"), ("accel_x_m_s2", "m/s^2"), ("accel_z_m_s2", "m/s^2"),
                ("theta_cb_rad", "rad"), ("x_fix_m", "m"), ("z_fix_m", "m"),
                ("fix_age_s", "s"))
NAN8 = (math.nan,) * 8


@dataclass(frozen=True, kw_only=True)
class TpvtolController:
    """What every tPVTOL family's ``[controller]`` has besides its gains."""

    law: str
    printed: bool = False  # the model's a2 as printed (- mu l2^2), and the family's slips
    theta_b_ref_limit_rad: float = 0.34  # |theta_B_ref| the position loop may ask for
    force_limit_n: float = 26.58  # |f_x| and f_z at most (the document's f_max = 2 m g)
    stale_periods: int = 25  # 0.1 s at 250 Hz: then hover commands
    max_fix_age_s: float = 0.5  # failsafe on a position fix older than this
    output_rate_limit: float = 0.0  # command slew limit [unit/s]; 0: none
    # the estimator's design: what it takes the sensors and the camera joint to do
    encoder_noise_rad: float = 1e-5
    joint_accel_rad_s2: float = 20.0
    accel_noise_m_s2: float = 0.05
    fix_noise_m: float = 0.002


class TpvtolControlInfo(Message, frozen=True):
    """What a tPVTOL controller computed in one step."""

    seq: Annotated[int, doc("control step counter")]
    sample_seq: Annotated[int, doc("seq of the sample this step answered")]
    t_ns: Annotated[int, doc("simulated time of that sample [ns]")]
    estimate: Annotated[tuple[float, ...], doc(
        "the state it acted on: theta_B, theta_B', theta_C, theta_C', x_C, x_C', z_C, z_C' "
        "(SI)")]
    reference: Annotated[tuple[float, ...], doc(
        "x_C [m], z_C [m], theta_C [rad] it drives to, and theta_B_ref [rad] of the "
        "position loop")]
    virtual: Annotated[tuple[float, ...], doc("f [N], tau_B [N m], tau_CB [N m] asked for")]
    errors: Annotated[tuple[float, ...], doc(
        "the family's four loop variables: errors (linear), z2 z4 z6 z8 (backstepping), "
        "s2 s4 s6 s8 (sliding mode)")]
    output_raw: Annotated[tuple[float, ...], doc("f1 [N], f2 [N], tau_CB [N m] before "
                                                 "the limits")]
    outputs: Annotated[tuple[float, ...], doc("f1 [N], f2 [N], tau_CB [N m] sent")]
    saturated: Annotated[bool, doc("true when a command was limited")]
    failsafe: Annotated[str, doc("why the outputs are held at hover; empty in control")]


class TpvtolConfig(NamedTuple):
    law: Any
    model: TpvtolModel
    gains: Any  # the family's
    printed: bool
    est: EstimatorConfig
    target: tuple[float, float, float]  # x_C, z_C, theta_C from start_ns
    initial: tuple[float, float, float]  # before it
    start_ns: int
    theta_b_max: float
    force_max: float
    f_max: float  # each rotor
    tau_max: float  # the camera joint
    safe: tuple[float, float, float]
    control_period_ns: int
    nominal_dt_s: float
    stale_periods: int
    max_valid: tuple[float, ...]
    output_rate: float


class TpvtolState(NamedTuple):
    est: EstimatorState = EstimatorState()
    family: Any = ()
    estimate: tuple[float, ...] = NAN8
    last_t_ns: int = -1
    steps: int = 0
    invalid_samples: int = 0
    stale_periods: int = 0
    failsafe: str = ""
    outputs: tuple[float, ...] = ()


def thrust_for(f_z: float, theta_b: float) -> float:
    """The thrust whose vertical part is ``f_z`` at the body's pitch (kept from dividing by
    nothing beyond 84 degrees)."""
    return f_z / max(math.cos(theta_b), 0.1)


def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


class TpvtolLaw(Law):
    """The frame; a family module subclasses it (see the module's text)."""

    vehicles = ("tpvtol",)
    info_type = TpvtolControlInfo
    prefix = ""  # the family's parameter prefix, e.g. "BS_"

    # --- what a family provides ---------------------------------------------------------------

    def gains(self, section, cfg: TpvtolConfig) -> Any:
        raise NotImplementedError

    def initial_family(self, cfg) -> Any:
        return ()

    def control(self, cfg: TpvtolConfig, fam, x: tuple, ref: tuple, dt: float):
        raise NotImplementedError

    def family_params(self, cfg) -> list[Param]:
        return []

    def apply_family(self, cfg: TpvtolConfig, state, name: str, value: float):
        raise KeyError(name)

    def validate_family(self, sc, section, where: str) -> None:
        pass

    # --- the frame ---------------------------------------------------------------------------

    def validate(self, sc, section: TpvtolController, where: str) -> None:
        check(sc, 0 < section.theta_b_ref_limit_rad < math.pi / 2,
              f"{where} theta_b_ref_limit_rad", "must be between 0 and pi/2")
        for name in ("force_limit_n", "max_fix_age_s", "encoder_noise_rad",
                     "joint_accel_rad_s2", "accel_noise_m_s2", "fix_noise_m"):
            check(sc, getattr(section, name) > 0, f"{where} {name}", "must be positive")
        check(sc, section.stale_periods >= 1, f"{where} stale_periods", "must be at least 1")
        check(sc, section.output_rate_limit >= 0, f"{where} output_rate_limit",
              "must not be negative")
        self.validate_family(sc, section, where)

    def configure(self, sc, section=None, preset: str | None = None,
                  anti_windup: str = "conditional", **unknown) -> TpvtolConfig:
        if preset is not None:
            raise ValueError(f"the {self.name} law has no presets (got --controller "
                             f"{preset}); the scenario's controllers: "
                             f"{', '.join(sc.controllers) or 'none'}")
        if unknown:
            raise ValueError(f"the {self.name} law takes no {', '.join(sorted(unknown))}")
        c = section or sc.controller
        model = model_of(sc.model, c.printed)
        period = sc.timing.control_period_ns
        dt = period * 1e-9
        r, i = sc.reference, sc.initial
        acts = sc.vehicle_spec.actuators(sc)
        cfg = TpvtolConfig(
            law=self, model=model, gains=None, printed=c.printed,
            est=estimator_config(model, dt, c.encoder_noise_rad, c.joint_accel_rad_s2,
                                 c.accel_noise_m_s2, c.fix_noise_m),
            target=(r.x_c_m, r.z_c_m, r.theta_c_rad),
            initial=(i.x_c_m, i.z_c_m, i.theta_c_rad), start_ns=round(r.start_s * 1e9),
            theta_b_max=c.theta_b_ref_limit_rad, force_max=c.force_limit_n,
            f_max=acts[0].limit, tau_max=acts[2].limit,
            safe=hover(model, i.theta_c_rad - i.theta_b_rad), control_period_ns=period,
            nominal_dt_s=dt, stale_periods=c.stale_periods,
            max_valid=(0.0,) * 6 + (c.max_fix_age_s,), output_rate=c.output_rate_limit)
        return cfg._replace(gains=self.gains(c, cfg))

    def initial_state(self, cfg: TpvtolConfig) -> TpvtolState:
        return TpvtolState(family=self.initial_family(cfg), outputs=cfg.safe)

    def measure(self, cfg, sample) -> tuple[float, ...]:
        return (sample.gyro_rad_s, sample.accel_x_m_s2, sample.accel_z_m_s2,
                sample.theta_cb_rad, sample.x_fix_m, sample.z_fix_m, sample.fix_age_s)

    def sensor_names(self, cfg):
        return MEASUREMENTS

    def output_noun(self, cfg) -> str:
        return "hover"

    def safe_outputs(self, cfg: TpvtolConfig, state) -> tuple[float, ...]:
        return cfg.safe

    def reference(self, cfg: TpvtolConfig, t_ns: int) -> tuple[float, float, float]:
        return cfg.target if t_ns >= cfg.start_ns else cfg.initial

    def step(self, cfg: TpvtolConfig, state: TpvtolState, sample, y, dt: float):
        est, x = estimate(cfg.est, state.est, y, sample.t_ns, dt)
        ref = self.reference(cfg, sample.t_ns)
        fam, (f, tau_b, tau_cb), theta_b_ref, errors = self.control(cfg, state.family, x, ref,
                                                                    dt)
        raw = unmixed(f, tau_b, tau_cb, cfg.model)
        out, saturated = mix(f, tau_b, tau_cb, cfg.model, cfg.f_max, cfg.tau_max)
        state = state._replace(est=est, family=fam, estimate=x)
        return state, out, (x, (*ref, theta_b_ref), (f, tau_b, tau_cb), errors, raw, saturated)

    def info(self, cfg: TpvtolConfig, state: TpvtolState, t_ns, sample_seq, y, detail,
             outputs, failsafe: str = "") -> TpvtolControlInfo:
        if detail is None:
            x, ref = state.estimate, (*self.reference(cfg, t_ns), math.nan)
            virtual, errors, raw, saturated = (math.nan,) * 3, (math.nan,) * 4, outputs, False
        else:
            x, ref, virtual, errors, raw, saturated = detail
        return TpvtolControlInfo(
            seq=state.steps, sample_seq=sample_seq, t_ns=t_ns, estimate=tuple(x),
            reference=tuple(ref), virtual=tuple(virtual), errors=tuple(errors),
            output_raw=tuple(raw), outputs=tuple(outputs), saturated=saturated,
            failsafe=(failsafe or state.failsafe) if detail is None else "")

    def commands_of(self, info: TpvtolControlInfo) -> tuple[float, ...]:
        return info.outputs

    def attitude(self, cfg, info: TpvtolControlInfo, prev, dt: float):
        th, w = info.estimate[0], info.estimate[1]
        return (0.0, th if math.isfinite(th) else prev[1], 0.0, 0.0,
                w if math.isfinite(w) else prev[4], 0.0)

    # --- parameters -----------------------------------------------------------------------------

    def params(self, cfg: TpvtolConfig) -> tuple[Param, ...]:
        p = self.prefix
        return (*self.family_params(cfg),
                Param(f"{p}X_REF", -1e4, 1e4, lambda k, s: k.target[0]),
                Param(f"{p}Z_REF", -1e4, 1e4, lambda k, s: k.target[1]),
                Param(f"{p}THC_REF", -math.pi, math.pi, lambda k, s: k.target[2]),
                Param(f"{p}THB_MAX", 0.01, 1.5, lambda k, s: k.theta_b_max),
                Param(f"{p}FIX_AGE_S", 0.001, 60.0, lambda k, s: k.max_valid[6]),
                Param(f"{p}STALE_PER", 1.0, 1000.0, lambda k, s: float(k.stale_periods),
                      integer=True))

    def apply_param(self, cfg: TpvtolConfig, state, name: str, value: float):
        key = name[len(self.prefix):]
        refs = {"X_REF": 0, "Z_REF": 1, "THC_REF": 2}
        if key in refs:
            target = list(cfg.target)
            target[refs[key]] = value
            return cfg._replace(target=tuple(target)), state
        if key == "THB_MAX":
            return cfg._replace(theta_b_max=value), state
        if key == "FIX_AGE_S":
            return cfg._replace(max_valid=cfg.max_valid[:6] + (value,)), state
        if key == "STALE_PER":
            return cfg._replace(stale_periods=int(value)), state
        return self.apply_family(cfg, state, name, value)
