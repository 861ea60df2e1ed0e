"""What the flight software tells a ground station besides its commands: its attitude.

Each law says what it knows of the vehicle's attitude (``Law.attitude``): the rocket's roll
loop integrates its measured roll rate, as an autopilot without other attitude sensors would
(it drifts with the gyro's bias), and knows nothing of pitch and yaw (sent as zero); a
state-space law reports its state estimate. ATTITUDE goes out at ``ATTITUDE_RATE_HZ`` by
simulated time, the rate ground stations draw their horizon at; the estimate is updated every
control step. A law that knows no attitude sends none.
"""

from __future__ import annotations

from bridge.wire.mavlink import Encoder

ATTITUDE_RATE_HZ = 25
ATTITUDE_PERIOD_NS = 1_000_000_000 // ATTITUDE_RATE_HZ
LEVEL = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class Attitude:
    def __init__(self, encoder: Encoder, control_period_ns: int):
        self.encoder = encoder
        self.dt = control_period_ns * 1e-9
        self.estimate: tuple[float, ...] = LEVEL  # roll, pitch, yaw, and their rates
        self._slot = -1
        self.sent = 0

    def step(self, cfg, info) -> bytes:
        """Update with one control step; the ATTITUDE frame when one is due, else b""."""
        new = cfg.law.attitude(cfg, info, self.estimate, self.dt)
        if new is None:
            return b""
        self.estimate = new
        slot = info.t_ns // ATTITUDE_PERIOD_NS
        if slot == self._slot:
            return b""
        self._slot = slot
        self.sent += 1
        roll, pitch, yaw, p, q, r = new
        return self.encoder.attitude(info.t_ns // 1_000_000, roll, p, pitch, yaw, q, r)
