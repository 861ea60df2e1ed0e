"""The tPVTOL's sliding-mode controller (seed 003 section 4.3, Table 3; SPEC section 8).

The cascade of the backstepping controller (``tpvtol_backstepping``), with each loop's second
step a sliding surface and the reaching law the document chooses (eq. 48),
``s' = -k mu(s) - k' s``, on its reduced model (eq. 30). The laws that reaching law gives::

    z1 = theta_B_ref - x1    s2 = x2 - alpha1 z1
    u3 = b1 (-alpha1^2 z1 - alpha1 s2 - k1 mu(s2) - k2 s2)
         + cos(x1 - x3) (a3 (x2^2 + x4^2) - a4 f)
    z3 = theta_C_ref - x3    s4 = x4 - alpha2 z3
    u4 = a2 (-alpha2^2 z3 - alpha2 s4 - k3 mu(s4) - k4 s4) - cos(x1 - x3) (a4 f - a3 x2^2)
    z5 = x_C_ref - x5        s6 = x6 - alpha3 z5
    u1 = m (-alpha3^2 z5 - alpha3 s6 - k5 mu(s6) - k6 s6) - (a5 sin(x1) x2^2
         - a6 cos(x3) x4^2)
    z7 = z_C_ref - x7        s8 = x8 - alpha4 z7
    u2 = m (-alpha4^2 z7 - alpha4 s8 - k7 mu(s8) - k8 s8) - (m_B (l12 cos(x1) x2^2
         + l2 sin(x3) x4^2) - g m)

The printed laws (eqs. 49, 51-53) differ from what eq. 48 gives: they drop the
``- alpha s`` terms, put ``a5`` for ``a4`` in u3 and ``a2`` for ``m`` in u1 and u2, and
take ``a4`` without the thrust; and ``b1`` stands for ``b1 / a2`` as in the backstepping
controller (``printed = true`` flies all of it as printed). The references' derivatives are
taken as zero, as there.

The switching function: the document replaces sign(s) by a smooth mu(s) it does not print;
ours is ``mu(s) = s / (|s| + eps)`` (``smoothing_eps``, one width for every surface, in its
units, rad/s or m/s): near the surface a gain of ``k / eps``, far from it the sign.
``eps = 0`` is the sign function itself, which a fixed-rate loop cannot follow: the command
switches every period about the surface (the chattering docs/vehicles.md measures).
Parameters ``SM_A1`` .. ``SM_A4``, ``SM_K1`` .. ``SM_K8``, ``SM_EPS`` and the frame's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from bridge.wire.scenario import check
from flightsw.laws._tpvtol_law import TpvtolController, TpvtolLaw, clamp, thrust_for
from flightsw.params import Param

TABLE_3_ALPHA = (4.0, 5.0, 5.0, 3.0)  # alpha_1 (u3), alpha_2 (u4), alpha_3 (u1), alpha_4 (u2)
TABLE_3_K = (3.5, 3.5, 4.0, 4.0, 5.0, 7.0, 10.0, 10.0)  # k1 .. k8


@dataclass(frozen=True, kw_only=True)
class SlidingModeController(TpvtolController):
    """``[controller]`` of ``law = "tpvtol-sliding-mode"``."""

    alpha: list[float] = TABLE_3_ALPHA
    k: list[float] = TABLE_3_K
    smoothing_eps: float = 0.05  # mu(s) = s / (|s| + eps); 0: sign(s)


class SlidingGains(NamedTuple):
    alpha: tuple[float, ...]
    k: tuple[float, ...]
    eps: float


def mu(s: float, eps: float) -> float:
    """The smoothed switching function; the sign function for ``eps = 0``."""
    if eps > 0.0:
        return s / (abs(s) + eps)
    return 1.0 if s > 0.0 else -1.0 if s < 0.0 else 0.0


def sliding_mode(cfg, gains: SlidingGains, x: tuple, ref: tuple):
    """((f, tau_B, tau_CB), theta_B_ref, (s2, s4, s6, s8)) of one step."""
    m = cfg.model
    al1, al2, al3, al4 = gains.alpha
    k1, k2, k3, k4, k5, k6, k7, k8 = gains.k
    eps = gains.eps
    printed = cfg.printed
    lin = 0.0 if printed else 1.0  # the - alpha s terms eq. 48 gives
    th_b, w_b, th_c, w_c, px, vx, pz, vz = x
    x_r, z_r, thc_r = ref
    wb2, wc2 = w_b * w_b, w_c * w_c
    mass = m.a2 if printed else m.m
    z5 = x_r - px
    s6 = vx - al3 * z5
    u1 = mass * (-al3 * al3 * z5 - lin * al3 * s6 - k5 * mu(s6, eps) - k6 * s6) \
        - (m.a5 * math.sin(th_b) * wb2 - m.a6 * math.cos(th_c) * wc2)
    z7 = z_r - pz
    s8 = vz - al4 * z7
    u2 = mass * (-al4 * al4 * z7 - lin * al4 * s8 - k7 * mu(s8, eps) - k8 * s8) \
        - (m.m_b * (m.l12 * math.cos(th_b) * wb2 + m.l2 * math.sin(th_c) * wc2) - m.g * m.m)
    u1 = clamp(u1, -cfg.force_max, cfg.force_max)
    u2 = clamp(u2, 0.0, cfg.force_max)
    th_r = clamp(math.atan2(u1, u2), -cfg.theta_b_max, cfg.theta_b_max)
    f = thrust_for(u2, th_b)
    a4f = m.a4 if printed else m.a4 * f
    c13, s13 = math.cos(th_b - th_c), math.sin(th_b - th_c)
    b1 = m.a1 * m.a2 - m.a3 * m.a3 * s13 * s13
    if not cfg.printed:  # eq. 30's theta_B row is a2 / b1 (printed: 1 / b1)
        b1 /= m.a2
    z1 = th_r - th_b
    s2 = w_b - al1 * z1
    u3 = b1 * (-al1 * al1 * z1 - lin * al1 * s2 - k1 * mu(s2, eps) - k2 * s2) \
        + c13 * (m.a3 * (wb2 + wc2) - (m.a5 if printed else a4f))
    z3 = thc_r - th_c
    s4 = w_c - al2 * z3
    u4 = m.a2 * (-al2 * al2 * z3 - lin * al2 * s4 - k3 * mu(s4, eps) - k4 * s4) \
        - c13 * (a4f - m.a3 * wb2)
    return (f, u3, u4), th_r, (s2, s4, s6, s8)


class SlidingModeLaw(TpvtolLaw):
    name = "tpvtol-sliding-mode"
    description = "the tPVTOL's sliding-mode controller, seed 003 section 4.3 (Table 3)"
    controller = SlidingModeController
    prefix = "SM_"

    def validate_family(self, sc, section: SlidingModeController, where: str) -> None:
        check(sc, len(section.alpha) == 4 and all(a > 0 for a in section.alpha),
              f"{where} alpha", f"four positive gains alpha_1 .. alpha_4, got "
              f"{list(section.alpha)}")
        check(sc, len(section.k) == 8 and all(k >= 0 for k in section.k), f"{where} k",
              f"eight gains k1 .. k8, none negative, got {list(section.k)}")
        check(sc, section.smoothing_eps >= 0, f"{where} smoothing_eps",
              "must not be negative (0: the sign function)")

    def gains(self, section: SlidingModeController, cfg) -> SlidingGains:
        return SlidingGains(tuple(float(a) for a in section.alpha),
                            tuple(float(k) for k in section.k), float(section.smoothing_eps))

    def control(self, cfg, fam, x, ref, dt):
        u, th_r, surfaces = sliding_mode(cfg, cfg.gains, x, ref)
        return fam, u, th_r, surfaces

    def family_params(self, cfg) -> list[Param]:
        out = [Param(f"SM_A{i + 1}", 1e-3, 1e4, lambda k, s, i=i: k.gains.alpha[i])
               for i in range(4)]
        out += [Param(f"SM_K{i + 1}", 0.0, 1e4, lambda k, s, i=i: k.gains.k[i])
                for i in range(8)]
        out.append(Param("SM_EPS", 0.0, 100.0, lambda k, s: k.gains.eps))
        return out

    def apply_family(self, cfg, state, name: str, value: float):
        g = cfg.gains
        if name.startswith("SM_A"):
            i = int(name[4:]) - 1
            g = g._replace(alpha=g.alpha[:i] + (value,) + g.alpha[i + 1:])
        elif name.startswith("SM_K"):
            i = int(name[4:]) - 1
            g = g._replace(k=g.k[:i] + (value,) + g.k[i + 1:])
        elif name == "SM_EPS":
            g = g._replace(eps=value)
        else:
            raise KeyError(name)
        return cfg._replace(gains=g), state


LAW = SlidingModeLaw()
