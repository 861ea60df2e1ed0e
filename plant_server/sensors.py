"""The vehicle's sensors as the flight computer sees them: gyroscope, accelerometer and
barometer, each with the mounting, unit, noise, bias, scale error, quantisation, range and
delay of its scenario section, and the gyro faults of fault injection.

All randomness comes from generators seeded by ``[sensors] seed``, one stream per sensor, so a
flight is reproducible sample for sample and one sensor's settings never change another's noise.
The order of operations is that of a real part: true value in body axes -> mounting (axis
mapping and sign) -> scale error -> bias -> noise -> range limit -> quantisation.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from bridge.scenario import AXES, Barometer, InertialSensor, Scenario

G0 = 9.80665
UNIT_SCALE = {"rad/s": 1.0, "deg/s": 180.0 / math.pi, "m/s^2": 1.0, "g": 1.0 / G0}


def mounting(axes: list[str] | tuple[str, ...]) -> tuple[tuple[int, float], ...]:
    """For each sensor axis, (body axis index, sign)."""
    for a in axes:
        if a not in AXES:
            raise ValueError(f"bad axis {a!r}")
    return tuple(("xyz".index(a[1]), -1.0 if a[0] == "-" else 1.0) for a in axes)


class Inertial:
    """A three-axis gyroscope or accelerometer."""

    def __init__(self, m: InertialSensor, rng: np.random.Generator, imu_period_s: float):
        self.m = m
        self.map = mounting(m.axes)
        self.scale = UNIT_SCALE[m.unit] * (1.0 + m.scale_error)
        self.rng = rng
        self.delay = round(m.delay_s / imu_period_s)
        # a second of past readings on top of the sensor's own delay, for delay faults
        self.history: deque = deque(maxlen=self.delay + round(1.0 / imu_period_s) + 1)
        self.ideal = (m.noise_std == 0.0 and m.bias == 0.0 and m.resolution == 0.0
                      and m.range == 0.0)

    def read(self, body: tuple[float, float, float], noise_std: float = 0.0,
             extra_delay: int = 0) -> tuple[float, float, float]:
        """The sensor's reading for a true body-axis vector; ``noise_std`` adds a noise burst
        (sensor units) and ``extra_delay`` older samples (fault injection)."""
        m, s = self.m, self.scale
        v = [body[i] * sign * s for i, sign in self.map]
        if not self.ideal or noise_std:
            sigma = math.hypot(m.noise_std, noise_std)
            noise = self.rng.standard_normal(3) * sigma if sigma else (0.0, 0.0, 0.0)
            v = [x + m.bias + float(n) for x, n in zip(v, noise, strict=True)]
            if m.range:
                v = [min(max(x, -m.range), m.range) for x in v]
            if m.resolution:
                v = [round(x / m.resolution) * m.resolution for x in v]
        reading = (v[0], v[1], v[2])
        self.history.append(reading)
        back = self.delay + extra_delay
        if back:
            return self.history[-1 - min(back, len(self.history) - 1)]
        return reading


class Baro:
    def __init__(self, b: Barometer, rng: np.random.Generator, imu_period_s: float):
        self.b = b
        self.rng = rng
        self.history: deque = deque(maxlen=round(b.delay_s / imu_period_s) + 1)

    def read(self, alt_m: float) -> float:
        b = self.b
        v = alt_m + b.bias_m
        if b.noise_std_m:
            v += float(self.rng.standard_normal()) * b.noise_std_m
        if b.resolution_m:
            v = round(v / b.resolution_m) * b.resolution_m
        self.history.append(v)
        return self.history[0]  # delay_s old once the flight is that long


class Sensors:
    def __init__(self, sc: Scenario):
        streams = [np.random.default_rng(s)
                   for s in np.random.SeedSequence(sc.sensors.seed).spawn(3)]
        period = 1.0 / sc.timing.imu_rate_hz
        self.gyro = Inertial(sc.sensors.gyro, streams[0], period)
        self.accel = Inertial(sc.sensors.accel, streams[1], period)
        self.baro = Baro(sc.sensors.baro, streams[2], period)
        self.gyro_scale = UNIT_SCALE[sc.sensors.gyro.unit]
