"""What one control step sends, as MAVLink 2 frames: the same bytes on every path the flight
software runs on (the Zenoh node, the serial flight computer, the in-process flight), so a log
of any of them carries the same frames, and replay and the viewers read one format.

A step's frames, in this order: the command (ACTUATOR_OUTPUT_STATUS and SERVO_OUTPUT_RAW, always
first: the plant reads only the first frame); what the caller has for the ground station
between two steps (parameter answers, command acks: ``extra``); ATTITUDE when one is due
(``telemetry``); a STATUSTEXT when the failsafe was entered or cleared; HEARTBEAT when the
caller says one is due (by simulated time in lockstep and in one process, by the wall clock in
real time and on the serial line).
"""

from __future__ import annotations

from bridge.wire.mavlink import Encoder, mavlink2
from flightsw.telemetry import Attitude

HEARTBEAT_PERIOD_NS = 1_000_000_000


class Outbound:
    """The frames of each control step, and their counters (``failsafes``,
    ``failsafes_cleared``, ``failsafe_periods``, ``heartbeats``)."""

    def __init__(self, sc, cfg, encoder: Encoder):
        self.encoder = encoder
        self.limits = [a.limit for a in sc.vehicle_spec.actuators(sc)]
        self.mav_type = sc.vehicle_spec.mav_type
        self.attitude = Attitude(encoder, cfg.control_period_ns)
        self.counters = {"failsafes": 0, "failsafes_cleared": 0, "failsafe_periods": 0,
                         "heartbeats": 0}
        self.events: list[str] = []  # failsafe texts since the caller last took them

    def command(self, t_ns: int, outputs) -> bytes:
        """The command frames alone: the first of every step's frames."""
        return self.encoder.actuator_command(t_ns // 1000, outputs, self.limits)

    def rest(self, cfg, state, info, status: str, heartbeat_due: bool,
             extra: bytes = b"") -> bytes:
        """What follows the command in the same step's frames."""
        frames = extra + self.attitude.step(cfg, info)
        if status:
            entered = bool(state.failsafe)
            frames += self.encoder.statustext(
                status, mavlink2.MAV_SEVERITY_CRITICAL if entered
                else mavlink2.MAV_SEVERITY_INFO)
            self.counters["failsafes" if entered else "failsafes_cleared"] += 1
            self.events.append(status)
        if info.failsafe:
            self.counters["failsafe_periods"] += 1
        if heartbeat_due:
            frames += self.heartbeat()
        return frames

    def heartbeat(self) -> bytes:
        self.counters["heartbeats"] += 1
        return self.encoder.heartbeat(mav_type=self.mav_type)


class HeartbeatClock:
    """HEARTBEAT at 1 Hz of simulated time: due at the first step at or after each second."""

    def __init__(self):
        self.next_ns = 0

    def due(self, t_ns: int) -> bool:
        if t_ns >= self.next_ns:
            self.next_ns += HEARTBEAT_PERIOD_NS
            return True
        return False
