"""International Standard Atmosphere (ISO 2533 / U.S. Standard Atmosphere 1976), 0-84.852 km.

The standard defines temperature as piecewise linear in geopotential altitude; pressure follows
from the hydrostatic equation layer by layer, density from the ideal-gas law.
"""

from __future__ import annotations

import math

G0 = 9.80665  # standard gravity [m/s^2]
R_AIR = 287.05287  # specific gas constant of dry air [J/(kg K)]
GAMMA_AIR = 1.4
EARTH_RADIUS_M = 6_356_766.0  # radius used by the standard for geopotential altitude
T_SL = 288.15  # [K]
P_SL = 101_325.0  # [Pa]
RHO_SL = P_SL / (R_AIR * T_SL)  # 1.225 kg/m^3

# (base geopotential altitude [m], lapse rate [K/m]) of each layer
_LAYERS = (
    (0.0, -0.0065),
    (11_000.0, 0.0),
    (20_000.0, 0.0010),
    (32_000.0, 0.0028),
    (47_000.0, 0.0),
    (51_000.0, -0.0028),
    (71_000.0, -0.0020),
)
TOP_GEOPOTENTIAL_M = 84_852.0


def _bases() -> list[tuple[float, float, float, float]]:
    """(base altitude, lapse, base temperature, base pressure) of every layer."""
    out = []
    t, p = T_SL, P_SL
    for i, (h0, lapse) in enumerate(_LAYERS):
        out.append((h0, lapse, t, p))
        h1 = _LAYERS[i + 1][0] if i + 1 < len(_LAYERS) else TOP_GEOPOTENTIAL_M
        t, p = _in_layer(h1 - h0, lapse, t, p)
    return out


def _in_layer(dh: float, lapse: float, t0: float, p0: float) -> tuple[float, float]:
    if lapse == 0.0:
        return t0, p0 * math.exp(-G0 * dh / (R_AIR * t0))
    t = t0 + lapse * dh
    return t, p0 * (t / t0) ** (-G0 / (R_AIR * lapse))


_BASES = _bases()


def geopotential_m(geometric_m: float) -> float:
    return EARTH_RADIUS_M * geometric_m / (EARTH_RADIUS_M + geometric_m)


def isa(geometric_alt_m: float) -> tuple[float, float, float, float]:
    """Temperature [K], pressure [Pa], density [kg/m^3], speed of sound [m/s] at an altitude.

    Below sea level the tropospheric layer is extended (the standard goes down to -5 km).
    """
    h = geopotential_m(geometric_alt_m)
    if h > TOP_GEOPOTENTIAL_M:
        raise ValueError(f"altitude {geometric_alt_m:.0f} m is above the standard's 86 km")
    base = _BASES[0]
    for b in _BASES:
        if h >= b[0]:
            base = b
        else:
            break
    h0, lapse, t0, p0 = base
    t, p = _in_layer(h - h0, lapse, t0, p0)
    rho = p / (R_AIR * t)
    return t, p, rho, math.sqrt(GAMMA_AIR * R_AIR * t)
