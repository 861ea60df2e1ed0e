"""The tPVTOL's backstepping controller (seed 003 section 4.2, Table 2; SPEC section 8).

Cascaded as the document's Fig. 3: the position loop's virtual inputs ``u1 = f_x`` and
``u2 = f_z`` (eqs. 43-45, each within ``f_max``) give the pitch reference
``theta_B_ref = atan2(u1, u2)`` (``|theta_B_ref| <= 0.34 rad``) and the thrust
``f = u2 / cos(theta_B)``; the attitude loop gives ``u3 = tau_B`` (eq. 40) and
``u4 = tau_CB`` (eqs. 41-42), each from two backstepping steps on the document's reduced
model (eq. 30, its coefficients from ``[model]``)::

    z1 = theta_B_ref - x1          z2 = x2 - alpha1 z1
    u3 = (z1 - alpha1 (z2 + alpha1 z1) - alpha2 z2) b1
         + cos(x1 - x3) (a3 (x2^2 + x4^2) - a4 f)
    z3 = theta_C_ref - x3          z4 = x4 - alpha3 z3
    u4 = (z3 - alpha3 (z4 + alpha3 z3) - alpha4 z4) a2 - cos(x1 - x3) (a4 f - a3 x2^2)
    z5 = x_C_ref - x5              z6 = x6 - alpha5 z5
    u1 = (z5 - alpha5 (z6 + alpha5 z5) - alpha6 z6) m - a5 sin(x1) x2^2 + a6 cos(x3) x4^2
    z7 = z_C_ref - x7              z8 = x8 - alpha7 z7
    u2 = (z7 - alpha7 (z8 + alpha7 z7) - alpha8 z8) m - m_B (l12 cos(x1) x2^2
         + l2 sin(x3) x4^2) + g m

What the document prints and we fly otherwise (``printed = true`` flies it as printed):
eq. 30's theta_B row divides by ``b1 = a1 a2 - a3^2 sin^2(x1 - x3)``, a dimension slip for
``a2 / b1`` (about ``1 / a1``; as printed the attitude loop's torque comes out ``a2``, a
quarter, of what its gains mean), so ``b1`` above stands for ``b1 / a2``; and ``a4 f`` is the
thrust's torque on the camera joint where the document prints ``a4``, a length (the camera's
weight is then not held).

The references' derivatives are taken as zero: the steps of x_C, z_C and theta_C are held,
and of theta_B_ref, the outer loop's output, the document keeps the first derivative in z2
(eq. 37) and drops the second; differenced at the control rate that derivative made the
flight diverge from hover within a tenth of a second, so we drop both. Parameters ``BS_A1``
.. ``BS_A8`` (Table 2's alpha_1 .. alpha_8) and the frame's (``_tpvtol_law``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bridge.wire.scenario import check
from flightsw.laws._tpvtol_law import TpvtolController, TpvtolLaw, clamp, thrust_for
from flightsw.params import Param

TABLE_2 = (30.0, 15.0, 20.0, 10.0, 20.0, 15.0, 8.5, 5.0)


@dataclass(frozen=True, kw_only=True)
class BacksteppingController(TpvtolController):
    """``[controller]`` of ``law = "tpvtol-backstepping"``."""

    alpha: list[float] = TABLE_2  # alpha_1 .. alpha_8


def backstepping(cfg, alpha: tuple, x: tuple, ref: tuple):
    """((f, tau_B, tau_CB), theta_B_ref, (z2, z4, z6, z8)) of one step."""
    m = cfg.model
    k1, k2, k3, k4, k5, k6, k7, k8 = alpha
    th_b, w_b, th_c, w_c, px, vx, pz, vz = x
    x_r, z_r, thc_r = ref
    wb2, wc2 = w_b * w_b, w_c * w_c
    z5 = x_r - px
    z6 = vx - k5 * z5
    u1 = (z5 - k5 * (z6 + k5 * z5) - k6 * z6) * m.m - m.a5 * math.sin(th_b) * wb2 \
        + m.a6 * wc2 * math.cos(th_c)
    z7 = z_r - pz
    z8 = vz - k7 * z7
    u2 = (z7 - k7 * (z8 + k7 * z7) - k8 * z8) * m.m - m.l12 * m.m_b * math.cos(th_b) * wb2 \
        - m.l2 * m.m_b * math.sin(th_c) * wc2 + m.g * m.m
    u1 = clamp(u1, -cfg.force_max, cfg.force_max)
    u2 = clamp(u2, 0.0, cfg.force_max)
    th_r = clamp(math.atan2(u1, u2), -cfg.theta_b_max, cfg.theta_b_max)
    f = thrust_for(u2, th_b)
    a4f = m.a4 if cfg.printed else m.a4 * f
    c13, s13 = math.cos(th_b - th_c), math.sin(th_b - th_c)
    b1 = m.a1 * m.a2 - m.a3 * m.a3 * s13 * s13
    if not cfg.printed:  # eq. 30's theta_B row is a2 / b1 (printed: 1 / b1)
        b1 /= m.a2
    z1 = th_r - th_b
    z2 = w_b - k1 * z1
    u3 = (z1 - k1 * (z2 + k1 * z1) - k2 * z2) * b1 + c13 * (m.a3 * (wb2 + wc2) - a4f)
    z3 = thc_r - th_c
    z4 = w_c - k3 * z3
    u4 = (z3 - k3 * (z4 + k3 * z3) - k4 * z4) * m.a2 - c13 * (a4f - m.a3 * wb2)
    return (f, u3, u4), th_r, (z2, z4, z6, z8)


class BacksteppingLaw(TpvtolLaw):
    name = "tpvtol-backstepping"
    description = "the tPVTOL's backstepping controller, seed 003 section 4.2 (Table 2)"
    controller = BacksteppingController
    prefix = "BS_"

    def validate_family(self, sc, section: BacksteppingController, where: str) -> None:
        check(sc, len(section.alpha) == 8 and all(a > 0 for a in section.alpha),
              f"{where} alpha", f"eight positive gains alpha_1 .. alpha_8, got "
              f"{list(section.alpha)}")

    def gains(self, section: BacksteppingController, cfg) -> tuple[float, ...]:
        return tuple(float(a) for a in section.alpha)

    def control(self, cfg, fam, x, ref, dt):
        u, th_r, errors = backstepping(cfg, cfg.gains, x, ref)
        return fam, u, th_r, errors

    def family_params(self, cfg) -> list[Param]:
        return [Param(f"BS_A{i + 1}", 1e-3, 1e4, lambda k, s, i=i: k.gains[i])
                for i in range(8)]

    def apply_family(self, cfg, state, name: str, value: float):
        if name.startswith("BS_A"):
            i = int(name[4:]) - 1
            gains = cfg.gains[:i] + (value,) + cfg.gains[i + 1:]
            return cfg._replace(gains=gains), state
        raise KeyError(name)


LAW = BacksteppingLaw()
