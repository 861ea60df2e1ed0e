"""Sensor models any vehicle can mount: a three-axis gyroscope or accelerometer, a barometer,
a pitot probe and a single-axis ``Channel`` (an encoder, a position fix), each with the
mounting, unit, noise, bias, scale error, quantisation, range and delay its scenario section
gives (any object with those fields), and the sensor faults of fault injection.

All randomness comes from generators seeded by the scenario's ``[sensors] seed``, one stream per
sensor (``streams``), so a flight is reproducible sample for sample and one sensor's settings
never change another's noise.
The order of operations is that of a real part: true value in body axes -> mounting (axis
mapping and sign) -> scale error -> bias -> noise -> range limit -> quantisation.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from bridge.wire.units import FROM_SI, mounting


class Noise:
    """Standard normal draws from one seeded generator, fetched a block at a time (one numpy
    call per 3,072 numbers instead of one per sample)."""

    BLOCK = 3072

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.buf: list[float] = []
        self.i = 0

    def take(self) -> float:
        if self.i >= len(self.buf):
            self.buf = self.rng.standard_normal(self.BLOCK).tolist()
            self.i = 0
        self.i += 1
        return self.buf[self.i - 1]

    def take3(self) -> tuple[float, float, float]:
        i = self.i
        if i + 3 > len(self.buf):  # BLOCK is a multiple of 3: a block never splits a triple
            self.buf = self.rng.standard_normal(self.BLOCK).tolist()
            i = 0
        self.i = i + 3
        b = self.buf
        return b[i], b[i + 1], b[i + 2]


class Inertial:
    """A three-axis gyroscope or accelerometer."""

    def __init__(self, m, rng: np.random.Generator, imu_period_s: float):
        self.m = m
        self.map = mounting(m.axes)
        (self.i0, s0), (self.i1, s1), (self.i2, s2) = self.map
        self.scale = FROM_SI[m.unit] * (1.0 + m.scale_error)
        self.k0, self.k1, self.k2 = s0 * self.scale, s1 * self.scale, s2 * self.scale
        self.noise = Noise(rng)
        self.delay = round(m.delay_s / imu_period_s)
        # a second of past readings on top of the sensor's own delay, for delay faults
        self.history: deque = deque(maxlen=self.delay + round(1.0 / imu_period_s) + 1)
        self.ideal = (m.noise_std == 0.0 and m.bias == 0.0 and m.resolution == 0.0
                      and m.range == 0.0)

    def read(self, body: tuple[float, float, float], noise_std: float = 0.0,
             extra_delay: int = 0) -> tuple[float, float, float]:
        """The sensor's reading for a true body-axis vector; ``noise_std`` adds a noise burst
        (sensor units) and ``extra_delay`` older samples (fault injection)."""
        m = self.m
        v0, v1, v2 = body[self.i0] * self.k0, body[self.i1] * self.k1, body[self.i2] * self.k2
        if not self.ideal or noise_std:
            sigma = math.hypot(m.noise_std, noise_std) if noise_std else m.noise_std
            b = m.bias
            if sigma:
                n0, n1, n2 = self.noise.take3()
                v0, v1, v2 = v0 + b + sigma * n0, v1 + b + sigma * n1, v2 + b + sigma * n2
            else:
                v0, v1, v2 = v0 + b, v1 + b, v2 + b
            r = m.range
            if r and (abs(v0) > r or abs(v1) > r or abs(v2) > r):
                v0, v1, v2 = min(max(v0, -r), r), min(max(v1, -r), r), min(max(v2, -r), r)
            if m.resolution:
                q = m.resolution
                v0, v1, v2 = round(v0 / q) * q, round(v1 / q) * q, round(v2 / q) * q
        reading = (v0, v1, v2)
        self.history.append(reading)
        back = self.delay + extra_delay
        if back:
            return self.history[-1 - min(back, len(self.history) - 1)]
        return reading


class Baro:
    def __init__(self, b, rng: np.random.Generator, imu_period_s: float):
        self.b = b
        self.noise = Noise(rng)
        self.history: deque = deque(maxlen=round(b.delay_s / imu_period_s) + 1)

    def read(self, alt_m: float) -> float:
        b = self.b
        v = alt_m + b.bias_m
        if b.noise_std_m:
            v += self.noise.take() * b.noise_std_m
        if b.resolution_m:
            v = round(v / b.resolution_m) * b.resolution_m
        self.history.append(v)
        return self.history[0]  # delay_s old once the flight is that long


def impact_pressure(qbar_pa: float, mach: float) -> float:
    """What a pitot-static probe measures, subsonic: ``p ((1 + 0.2 M^2)^3.5 - 1)`` with the
    static pressure ``p = qbar / (0.7 M^2)``; tends to qbar as M goes to 0."""
    m2 = mach * mach
    if m2 < 1e-6:
        return qbar_pa * (1.0 + m2 / 4.0)
    return qbar_pa / (0.7 * m2) * ((1.0 + 0.2 * m2) ** 3.5 - 1.0)


class PitotProbe:
    def __init__(self, m, rng: np.random.Generator):
        self.m = m
        self.noise = Noise(rng)

    def read(self, qbar_pa: float, mach: float) -> float:
        m = self.m
        v = impact_pressure(qbar_pa, mach) + m.bias_pa
        if m.noise_std_pa:
            v += self.noise.take() * m.noise_std_pa
        if m.resolution_pa:
            v = round(v / m.resolution_pa) * m.resolution_pa
        return v


@dataclass(frozen=True)
class ChannelConfig:
    """One measured quantity (an encoder angle, a cart position, a rate gyro axis, a position
    fix), in SI units: ``[sensors.<name>]`` of a state-space vehicle."""

    noise_std: float = 0.0  # white noise, one sigma per sample
    bias: float = 0.0
    resolution: float = 0.0  # quantisation step; 0: none
    delay_s: float = 0.0  # the reading is this old (a whole number of sample periods)


class Channel:
    """A ``ChannelConfig`` sensor with the sensor faults: ``read(true, faults)``."""

    def __init__(self, name: str, m: ChannelConfig, rng: np.random.Generator,
                 period_s: float):
        self.name, self.m = name, m
        self.noise = Noise(rng)
        self.delay = round(m.delay_s / period_s)
        self.history: deque = deque(maxlen=self.delay + round(1.0 / period_s) + 1)
        self.period_s = period_s
        self.last: float | None = None

    def read(self, true: float, faults=None) -> float:
        m = self.m
        v = true + m.bias
        noise = faults.get(f"{self.name}:noise") if faults is not None else None
        sigma = math.hypot(m.noise_std, noise.value) if noise else m.noise_std
        if sigma:
            v += sigma * self.noise.take()
        if m.resolution:
            v = round(v / m.resolution) * m.resolution
        self.history.append(v)
        back = self.delay
        if faults is not None and faults.active:
            delay = faults.get(f"{self.name}:delay")
            back += round(delay.value / self.period_s) if delay else 0
        if back:
            v = self.history[-1 - min(back, len(self.history) - 1)]
        if faults is not None and faults.active:
            if faults.get(f"{self.name}:stuck") and self.last is not None:
                v = self.last
            if faults.get(f"{self.name}:off"):
                v = 0.0
            if faults.get(f"{self.name}:nan"):
                v = math.nan
        self.last = v
        return v


def streams(seed: int, n: int) -> list[np.random.Generator]:
    """``n`` independent generators from one seed; adding a sensor at the end leaves the
    others' noise as it was."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]
