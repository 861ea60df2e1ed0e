"""Unit tests of the standard atmosphere (bridge/wire/atmosphere.py) and the kernel's copy."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from bridge.wire import atmosphere as atm
from bridge.wire.atmosphere import isa
from plant_server.vehicles import _rocket_kernel as kernel

# U.S. Standard Atmosphere 1976, geometric altitude: T [K], P [Pa], rho [kg/m^3]
USSA_1976 = [
    (0.0, 288.15, 101325.0, 1.2250),
    (1000.0, 281.65, 89876.0, 1.1117),
    (5000.0, 255.68, 54048.0, 0.73643),
    (11000.0, 216.77, 22700.0, 0.36480),
    (20000.0, 216.65, 5529.3, 0.088910),
    (32000.0, 228.49, 889.06, 0.013555),
]


@pytest.mark.parametrize(("h", "t", "p", "rho"), USSA_1976)
def test_isa_matches_us_standard_atmosphere_1976(h, t, p, rho):
    t_got, p_got, rho_got, a_got = isa(h)
    assert t_got == pytest.approx(t, rel=1e-4)
    assert p_got == pytest.approx(p, rel=1e-3)
    assert rho_got == pytest.approx(rho, rel=1e-3)
    assert a_got == pytest.approx(math.sqrt(1.4 * 287.05287 * t_got), rel=1e-12)


def test_sea_level_values():
    t, p, rho, a = isa(0.0)
    assert t == 288.15
    assert p == 101325.0
    assert rho == pytest.approx(1.2250, rel=1e-4)
    assert a == pytest.approx(340.29, rel=1e-4)
    assert atm.RHO_SL == pytest.approx(rho, rel=1e-15)


def test_ideal_gas_law_holds():
    for h in np.linspace(0.0, 80_000.0, 41):
        t, p, rho, _ = isa(float(h))
        assert p == pytest.approx(rho * atm.R_AIR * t, rel=1e-12)


def test_pressure_and_density_fall_with_altitude():
    hs = np.linspace(-1000.0, 84_000.0, 400)
    ps = [isa(float(h))[1] for h in hs]
    rhos = [isa(float(h))[2] for h in hs]
    assert all(b < a for a, b in zip(ps, ps[1:], strict=False))
    assert all(b < a for a, b in zip(rhos, rhos[1:], strict=False))


def test_tropopause_is_isothermal():
    t11 = isa(11_100.0)[0]
    assert isa(15_000.0)[0] == pytest.approx(t11, abs=1e-9)
    assert isa(19_900.0)[0] == pytest.approx(216.65, abs=1e-9)


@pytest.mark.parametrize("base", [b[0] for b in atm._LAYERS[1:]])
def test_profile_is_continuous_at_layer_bases(base):
    # a layer base is a geopotential altitude: find the geometric altitudes just around it
    r = atm.EARTH_RADIUS_M
    geometric = r * base / (r - base)
    assert atm.geopotential_m(geometric) == pytest.approx(base, abs=1e-6)
    below, above = isa(geometric - 1e-3), isa(geometric + 1e-3)
    for x, y in zip(below, above, strict=True):
        assert x == pytest.approx(y, rel=1e-6)


def test_geopotential_altitude():
    assert atm.geopotential_m(0.0) == 0.0
    assert atm.geopotential_m(11_019.0) == pytest.approx(11_000.0, abs=1.0)
    assert atm.geopotential_m(86_000.0) == pytest.approx(84_852.0, abs=1.0)


def test_below_sea_level_extends_the_troposphere():
    t, p, rho, _ = isa(-500.0)
    assert t == pytest.approx(288.15 - 0.0065 * atm.geopotential_m(-500.0), rel=1e-6)
    assert p > 101325.0
    assert rho > 1.2250


@pytest.mark.parametrize("h", [86_500.0, 90_000.0, 150_000.0])
def test_above_86_km_raises(h):
    with pytest.raises(ValueError, match="86 km"):
        isa(h)


def test_just_below_the_top_is_defined():
    t, p, rho, a = isa(85_000.0)
    assert 180.0 < t < 190.0
    assert 0.0 < p < 1.0
    assert rho > 0.0 and a > 0.0


def test_layer_bases_start_at_sea_level():
    assert atm._BASES[0] == (0.0, -0.0065, 288.15, 101325.0)
    assert [b[0] for b in atm._BASES] == [layer[0] for layer in atm._LAYERS]
    assert atm._BASES[2][2] == pytest.approx(216.65, abs=1e-9)  # base of the stratosphere


def test_kernel_air_agrees_with_isa():
    layers = np.array(atm._BASES, dtype=float)
    hs = np.concatenate([np.linspace(0.0, 30_000.0, 601), [11_019.0, 11_020.0, 20_063.1],
                         np.random.default_rng(0).uniform(0.0, 30_000.0, 200)])
    for h in hs:
        p, rho, a = kernel.air(float(h), layers)
        _, p_ref, rho_ref, a_ref = isa(float(h))
        assert p == pytest.approx(p_ref, rel=1e-9)
        assert rho == pytest.approx(rho_ref, rel=1e-9)
        assert a == pytest.approx(a_ref, rel=1e-9)


def test_kernel_air_agrees_with_isa_above_30_km_and_below_sea_level():
    layers = np.array(atm._BASES, dtype=float)
    for h in [-500.0, 35_000.0, 48_000.0, 60_000.0, 75_000.0, 84_000.0]:
        p, rho, a = kernel.air(h, layers)
        _, p_ref, rho_ref, a_ref = isa(h)
        assert (p, rho, a) == pytest.approx((p_ref, rho_ref, a_ref), rel=1e-9)


# U.S. Standard Atmosphere 1976, table 4: base geopotential altitude [m], lapse rate [K/m],
# base temperature [K] and base pressure [Pa] of each layer
USSA_1976_BASES = [
    (0.0, -0.0065, 288.15, 101325.0),
    (11_000.0, 0.0, 216.65, 22632.06),
    (20_000.0, 0.0010, 216.65, 5474.889),
    (32_000.0, 0.0028, 228.65, 868.0187),
    (47_000.0, 0.0, 270.65, 110.9063),
    (51_000.0, -0.0028, 270.65, 66.93887),
    (71_000.0, -0.0020, 214.65, 3.956420),
]


def test_the_layers_are_the_standards():
    # the table is built once at import; build it again here so the builder itself is tested
    bases = atm._bases()
    assert bases == atm._BASES
    for (h, lapse, t, p), (h_ref, lapse_ref, t_ref, p_ref) in zip(bases, USSA_1976_BASES,
                                                                  strict=True):
        assert (h, lapse) == (h_ref, lapse_ref)
        assert t == pytest.approx(t_ref, abs=1e-9)
        assert p == pytest.approx(p_ref, rel=1e-5)  # the table rounds R and M differently


def test_the_standards_top_itself_is_in_range():
    # the geometric altitude whose geopotential altitude is exactly the top, 84 852 m
    r, h = atm.EARTH_RADIUS_M, atm.TOP_GEOPOTENTIAL_M
    top = r * h / (r - h)
    assert atm.geopotential_m(top) == atm.TOP_GEOPOTENTIAL_M
    assert atm.isa(top)[0] == pytest.approx(186.946, abs=1e-6)
    with pytest.raises(ValueError, match="above the standard"):
        atm.isa(math.nextafter(top, math.inf))


def test_the_standards_constants():
    assert (atm.G0, atm.R_AIR, atm.GAMMA_AIR) == (9.80665, 287.05287, 1.4)
    assert (atm.EARTH_RADIUS_M, atm.T_SL, atm.P_SL) == (6_356_766.0, 288.15, 101_325.0)
    assert atm.TOP_GEOPOTENTIAL_M == 84_852.0


def test_the_top_is_84852_m_geopotential():
    r = atm.EARTH_RADIUS_M
    top = r * 84_852.0 / (r - 84_852.0)  # its geometric altitude, 86 km
    t, p, rho, a = isa(top - 1e-3)
    assert t == pytest.approx(186.946, abs=1e-3)
    with pytest.raises(ValueError, match="^" + re.escape(
            f"altitude {top + 0.5:.0f} m is above the standard's 86 km") + "$"):
        isa(top + 0.5)


def test_an_isothermal_layer_falls_exponentially():
    t0, p0 = atm._in_layer(0.0, 0.0, 216.65, 22632.06)
    assert (t0, p0) == (216.65, 22632.06)
    t, p = atm._in_layer(1000.0, 0.0, 216.65, 22632.06)
    assert t == 216.65
    assert p == pytest.approx(22632.06 * math.exp(-9.80665 * 1000.0 / (287.05287 * 216.65)),
                              rel=1e-15)
    t, p = atm._in_layer(1000.0, -0.0065, 288.15, 101325.0)
    assert t == pytest.approx(281.65, abs=1e-12)
    assert p == pytest.approx(101325.0 * (281.65 / 288.15) ** (9.80665 / (287.05287 * 0.0065)),
                              rel=1e-14)
