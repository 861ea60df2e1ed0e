"""Units and axes: what a sensor's ``unit`` and ``axes`` in a scenario mean, in one place.

A sensor reads a true body-axis vector in SI units through its mounting and its unit:
``reading[i] = sign_i * body[axis_i] * FROM_SI[unit]``. The plant's sensor models apply it
(``plant_server.sensors``), the flight software inverts it for the one axis it needs
(``axis_in_si``), and the HIL line converts whole vectors both ways (``to_body``,
``from_body``). Body axes are FRD: x forward along the vehicle's axis, y right, z down.

The two directions are kept as two tables rather than one and its reciprocal: ``pi / 180``
and ``1 / (180 / pi)`` differ in the last bit, and the flight software's conversion is part of
what replay checks bit for bit.
"""

from __future__ import annotations

import functools
import math

from bridge.wire.atmosphere import G0

AXES = ("+x", "-x", "+y", "-y", "+z", "-z")

FROM_SI = {"rad/s": 1.0, "deg/s": 180.0 / math.pi,
           "m/s^2": 1.0, "g": 1.0 / G0}  # SI value -> reading in the unit
TO_SI = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "m/s^2": 1.0, "g": G0}  # reading -> SI
RATE_UNITS = ("rad/s", "deg/s")
ACCEL_UNITS = ("m/s^2", "g")


def mounting(axes) -> tuple[tuple[int, float], ...]:
    """For each sensor axis, (body axis index, sign): ``("+z", "-x", "+y")`` ->
    ``((2, 1.0), (0, -1.0), (1, 1.0))``."""
    return _mounting(tuple(axes))


@functools.cache
def _mounting(axes: tuple[str, ...]) -> tuple[tuple[int, float], ...]:
    for a in axes:
        if a not in AXES:
            raise ValueError(f"bad axis {a!r}")
    return tuple(("xyz".index(a[1]), -1.0 if a[0] == "-" else 1.0) for a in axes)


def axis_in_si(axis: str, unit: str) -> tuple[int, float]:
    """(index into the reading, factor) that give the body axis ``axis`` (e.g. ``"+x"``) in SI
    from a reading in ``unit``, for a sensor whose reading axis is that body axis."""
    if axis not in AXES:
        raise ValueError(f"bad axis {axis!r}")
    return "xyz".index(axis[1]), (-1.0 if axis[0] == "-" else 1.0) * TO_SI[unit]


def to_body(reading, unit: str, axes) -> tuple[float, float, float]:
    """A reading in a sensor's axes and unit as a body-axis vector in SI units."""
    scale = TO_SI[unit]
    body = [0.0, 0.0, 0.0]
    for value, (axis, sign) in zip(reading, mounting(axes), strict=True):
        body[axis] = sign * value * scale
    return body[0], body[1], body[2]


def from_body(body, unit: str, axes) -> tuple[float, float, float]:
    """A body-axis vector in SI units as the sensor reads it (no noise, no errors)."""
    scale = FROM_SI[unit]
    a, b, c = (sign * body[axis] * scale for axis, sign in mounting(axes))
    return a, b, c


_SUFFIX_UNITS = (("_rad_s", "rad/s"), ("_rad", "rad"), ("_deg_s", "deg/s"), ("_deg", "deg"),
                 ("_m_s2", "m/s^2"), ("_m_s", "m/s"), ("_m", "m"), ("_n_m", "N m"),
                 ("_n", "N"), ("_pa", "Pa"), ("_s", "s"), ("_kg", "kg"))


def unit_of(name: str) -> str:
    """A field's unit from its name's suffix, the project's rule (``theta_rad`` -> rad,
    ``v_m_s`` -> m/s); "" when the name carries none."""
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return ""
