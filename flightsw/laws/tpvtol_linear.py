"""The tPVTOL's linear cascade (seed 003 section 3, eqs. 25-28; SPEC section 8).

Four compensators on four errors, as the document's Fig. 2 wires them:

- position (eq. 27): ``C_x(s) = (0.1515 s + 0.0752) / (0.002536 s^2 + 0.1007 s + 1)`` on
  ``x_C_ref - x_C`` gives the pitch reference, ``|theta_B_ref| <= 0.34 rad``;
- height (eq. 28): ``C_z(s) = (21.68 s + 86.72) / (0.008333 s + 1)`` on ``z_C_ref - z_C``
  gives the vertical force about hover, ``f_z = m g + C_z e_z`` (within ``0 .. f_max``),
  and the thrust ``f = f_z / cos(theta_B)``;
- pitch (eq. 25): ``C_thetaB(s) = (34.51 s + 690.2) / (0.001667 s + 1)`` on
  ``theta_B_ref - theta_B`` gives the net torque ``tau_B - tau_CB`` that eq. 23 acts on, so
  ``tau_B = C_thetaB e + tau_CB``;
- camera tilt (eq. 26): ``C_thetaC(s) = (20.23 s + 404.5) / (0.001667 s + 1)`` on
  ``theta_C_ref - theta_C``, with the feed-forward against the thrust's torque on the joint
  (eqs. 20, 24): ``tau_CB = C_thetaC e - a4 f cos(theta_CB)``.

Discretisation: Tustin (the bilinear transform, ``s = (2 / T) (1 - z^-1) / (1 + z^-1)`` at
the control period T, no prewarping). It maps the left half-plane into the unit disc, so a
stable compensator stays stable at any rate, and it keeps a lead's phase where a hold
equivalent (zero-order hold assumes its input is piecewise constant, which an error is not)
would lose half a period. ``bilinear`` computes the coefficients once; the step is the
difference equation in direct form II transposed (``filter_step``), two numbers of state
per compensator. ``tests/test_tpvtol.py`` checks both against ``scipy.signal.cont2discrete``
and ``control.c2d``.

Parameters (prefix ``LN_``): each compensator's coefficients, ``LN_<loop>_N<i>`` and
``LN_<loop>_D<i>`` for the power ``i`` of s (loops ``THB``, ``THC``, ``X``, ``Z``); a set
discretises that compensator again and keeps its state (no compensator integrates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from bridge.wire.scenario import check
from flightsw.laws._tpvtol_law import TpvtolController, TpvtolLaw, clamp, thrust_for
from flightsw.params import Param

LOOPS = ("theta_b", "theta_c", "x", "z")
PARAM_LOOP = {"theta_b": "THB", "theta_c": "THC", "x": "X", "z": "Z"}


@dataclass(frozen=True, kw_only=True)
class LinearController(TpvtolController):
    """``[controller]`` of ``law = "tpvtol-linear"``: each compensator's numerator and
    denominator in powers of s, highest first (as scipy and MATLAB write them)."""

    theta_b_num: list[float] = (34.51, 690.2)  # eq. 25
    theta_b_den: list[float] = (0.001667, 1.0)
    theta_c_num: list[float] = (20.23, 404.5)  # eq. 26
    theta_c_den: list[float] = (0.001667, 1.0)
    x_num: list[float] = (0.1515, 0.0752)  # eq. 27
    x_den: list[float] = (0.002536, 0.1007, 1.0)
    z_num: list[float] = (21.68, 86.72)  # eq. 28
    z_den: list[float] = (0.008333, 1.0)


class Discrete(NamedTuple):
    """``H(z) = (b0 + b1 z^-1 + ...) / (1 + a1 z^-1 + ...)``."""

    b: tuple[float, ...]
    a: tuple[float, ...]  # a[0] = 1


class LinearGains(NamedTuple):
    tf: tuple  # per loop (num, den), continuous, highest power first
    dz: tuple[Discrete, ...]  # per loop, at the control period


def _polymul(p: list[float], q: list[float]) -> list[float]:
    out = [0.0] * (len(p) + len(q) - 1)
    for i, a in enumerate(p):
        for j, b in enumerate(q):
            out[i + j] += a * b
    return out


def bilinear(num, den, dt: float) -> Discrete:
    """Tustin's discretisation of ``num(s) / den(s)`` at the period ``dt``: with n the
    order, each polynomial ``p(s) = sum p_i s^i`` becomes
    ``sum p_i (2/dt)^i (1 - z^-1)^i (1 + z^-1)^(n - i)``, normalised so that a0 = 1."""
    n = max(len(num), len(den)) - 1
    k = 2.0 / dt

    def image(poly) -> list[float]:
        coeffs = list(reversed([float(c) for c in poly]))  # p_0, p_1, ...
        out = [0.0] * (n + 1)
        for i, c in enumerate(coeffs):
            term = [c * k ** i]
            for _ in range(i):
                term = _polymul(term, [1.0, -1.0])
            for _ in range(n - i):
                term = _polymul(term, [1.0, 1.0])
            out = [a + b for a, b in zip(out, term, strict=True)]
        return out

    b, a = image(num), image(den)
    return Discrete(tuple(v / a[0] for v in b), tuple(v / a[0] for v in a))


def filter_step(d: Discrete, state: tuple[float, ...], e: float
                ) -> tuple[float, tuple[float, ...]]:
    """One step of the difference equation, direct form II transposed:
    ``y = b0 e + s1``, ``s_i = b_i e - a_i y + s_(i+1)``. Returns (y, new state)."""
    y = d.b[0] * e + (state[0] if state else 0.0)
    n = len(state)
    new = tuple(d.b[i + 1] * e - d.a[i + 1] * y + (state[i + 1] if i + 1 < n else 0.0)
                for i in range(n))
    return y, new


def linear(cfg, fam: tuple, x: tuple, ref: tuple):
    """(family state, (f, tau_B, tau_CB), theta_B_ref, (e_x, e_z, e_thetaB, e_thetaC))."""
    m = cfg.model
    d_b, d_c, d_x, d_z = cfg.gains.dz
    s_b, s_c, s_x, s_z = fam
    th_b, _, th_c, _, px, _, pz, _ = x
    x_r, z_r, thc_r = ref
    e_x = x_r - px
    u_x, s_x = filter_step(d_x, s_x, e_x)
    th_r = clamp(u_x, -cfg.theta_b_max, cfg.theta_b_max)
    e_z = z_r - pz
    u_z, s_z = filter_step(d_z, s_z, e_z)
    f = thrust_for(clamp(m.m * m.g + u_z, 0.0, cfg.force_max), th_b)
    e_b = th_r - th_b
    u_b, s_b = filter_step(d_b, s_b, e_b)
    e_c = thc_r - th_c
    u_c, s_c = filter_step(d_c, s_c, e_c)
    tau_cb = u_c - m.a4 * f * math.cos(th_c - th_b)
    # the body takes the joint's reaction: of the torque the joint can give, not of the one
    # asked for (a camera step asks for a hundred times its limit)
    tau_b = u_b + clamp(tau_cb, -cfg.tau_max, cfg.tau_max)
    return (s_b, s_c, s_x, s_z), (f, tau_b, tau_cb), th_r, (e_x, e_z, e_b, e_c)


class LinearLaw(TpvtolLaw):
    name = "tpvtol-linear"
    description = "the tPVTOL's linear cascade, seed 003 section 3 (eqs. 25-28), Tustin"
    controller = LinearController
    prefix = "LN_"

    def validate_family(self, sc, section: LinearController, where: str) -> None:
        for loop in LOOPS:
            num, den = getattr(section, f"{loop}_num"), getattr(section, f"{loop}_den")
            check(sc, 1 <= len(den) <= 3 and den[0] != 0, f"{where} {loop}_den",
                  f"a denominator of degree 0 to 2 with a leading coefficient, got {list(den)}")
            check(sc, 1 <= len(num) <= len(den), f"{where} {loop}_num",
                  f"a proper transfer function: no more coefficients than the denominator's "
                  f"{len(den)}, got {list(num)}")

    def gains(self, section: LinearController, cfg) -> LinearGains:
        tf = tuple((tuple(getattr(section, f"{loop}_num")), tuple(getattr(section,
                                                                          f"{loop}_den")))
                   for loop in LOOPS)
        return LinearGains(tf, tuple(bilinear(n, d, cfg.nominal_dt_s) for n, d in tf))

    def initial_family(self, cfg) -> tuple:
        return tuple((0.0,) * (len(d.a) - 1) for d in cfg.gains.dz)

    def control(self, cfg, fam, x, ref, dt):
        return linear(cfg, fam, x, ref)

    def family_params(self, cfg) -> list[Param]:
        out = []
        for j, loop in enumerate(LOOPS):
            num, den = cfg.gains.tf[j]
            for which, poly in (("N", num), ("D", den)):
                for i in range(len(poly)):
                    power = len(poly) - 1 - i
                    out.append(Param(f"LN_{PARAM_LOOP[loop]}_{which}{power}", -1e6, 1e6,
                                     lambda k, s, j=j, w=which, i=i:
                                     k.gains.tf[j][0 if w == "N" else 1][i]))
        return out

    def refuse_param(self, cfg, name: str, value: float) -> tuple[str, str]:
        loop, power = self._where(cfg, name)
        if loop is not None and name[-2] == "D" and power == len(cfg.gains.tf[loop][1]) - 1 \
                and value == 0.0:
            return f"{name} 0 leaves no denominator", f"PARAM_SET refused {name}: 0"
        return "", ""

    def _where(self, cfg, name: str):
        for j, loop in enumerate(LOOPS):
            head = f"LN_{PARAM_LOOP[loop]}_"
            if name.startswith(head) and name[len(head):][:1] in ("N", "D"):
                return j, int(name[len(head) + 1:])
        return None, None

    def apply_family(self, cfg, state, name: str, value: float):
        j, power = self._where(cfg, name)
        if j is None:
            raise KeyError(name)
        num, den = (list(p) for p in cfg.gains.tf[j])
        poly = num if name[len(f"LN_{PARAM_LOOP[LOOPS[j]]}_")] == "N" else den
        poly[len(poly) - 1 - power] = value
        tf = cfg.gains.tf[:j] + ((tuple(num), tuple(den)),) + cfg.gains.tf[j + 1:]
        dz = cfg.gains.dz[:j] + (bilinear(num, den, cfg.nominal_dt_s),) + cfg.gains.dz[j + 1:]
        return cfg._replace(gains=LinearGains(tf, dz)), state


LAW = LinearLaw()
