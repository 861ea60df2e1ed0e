"""What the flight software tells a ground station besides its fin commands: its attitude.

The vehicle's roll angle is the integral of the measured roll rate, as an autopilot without
other attitude sensors would estimate it (it drifts with the gyro's bias); ``rollspeed`` is the
measured rate itself. Pitch and yaw are not estimated (a roll-only loop has no use for them)
and are sent as zero. ATTITUDE goes out at ``ATTITUDE_RATE_HZ`` by simulated time, the rate
ground stations draw their horizon at; the estimate is updated every control step.
"""

from __future__ import annotations

import math

from bridge.wire.contract import ControlInfo
from bridge.wire.mavlink import Encoder

ATTITUDE_RATE_HZ = 25
ATTITUDE_PERIOD_NS = 1_000_000_000 // ATTITUDE_RATE_HZ


class Attitude:
    def __init__(self, encoder: Encoder, control_period_ns: int):
        self.encoder = encoder
        self.dt = control_period_ns * 1e-9
        self.roll_rad = 0.0
        self.rate_rad_s = 0.0
        self._slot = -1
        self.sent = 0

    def step(self, info: ControlInfo) -> bytes:
        """Update with one control step; the ATTITUDE frame when one is due, else b""."""
        m = info.measurement_rad_s
        if math.isfinite(m):  # no sample, or a bad one: hold the estimate
            self.rate_rad_s = m
            self.roll_rad = math.remainder(self.roll_rad + m * self.dt, math.tau)
        slot = info.t_ns // ATTITUDE_PERIOD_NS
        if slot == self._slot:
            return b""
        self._slot = slot
        self.sent += 1
        return self.encoder.attitude(info.t_ns // 1_000_000, self.roll_rad, self.rate_rad_s)
