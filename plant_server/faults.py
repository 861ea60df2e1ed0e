"""Fault injection: which faults are active at a given time, and the events to log.

Faults come from the scenario's ``[[faults]]`` tables and from ``--fault`` on the command line
(``bridge.wire.scenario.parse_fault``). Each fault starts at ``start_s`` and lasts ``duration_s``
(0: to the end). The plant asks ``update(t_ns)`` once per IMU sample and logs every start and
end it returns on ``arc/plant/fault``, stamped with the simulated time it took effect.
"""

from __future__ import annotations

from bridge.wire.contract import FaultEvent
from bridge.wire.scenario import Fault


class FaultSchedule:
    def __init__(self, faults: tuple[Fault, ...]):
        self.faults = tuple(sorted(faults, key=lambda f: f.start_s))
        self.active: dict[str, Fault] = {}  # label -> fault
        self._started: set[int] = set()
        self._ended: set[int] = set()
        self._seq = 0

    def update(self, t_ns: int) -> list[FaultEvent]:
        t = t_ns * 1e-9
        events = []
        for i, f in enumerate(self.faults):
            if i not in self._started and t >= f.start_s - 1e-12:
                self._started.add(i)
                self.active[f.label] = f
                events.append(self._event(t_ns, f, "start"))
            if (i in self._started and i not in self._ended and f.duration_s > 0
                    and t >= f.start_s + f.duration_s - 1e-12):
                self._ended.add(i)
                if self.active.get(f.label) is f:
                    del self.active[f.label]
                events.append(self._event(t_ns, f, "end"))
        return events

    def _event(self, t_ns: int, f: Fault, phase: str) -> FaultEvent:
        ev = FaultEvent(seq=self._seq, t_ns=t_ns, target=f.target, kind=f.kind, phase=phase,
                        start_s=f.start_s, duration_s=f.duration_s, value=f.value)
        self._seq += 1
        return ev

    def get(self, label: str) -> Fault | None:
        return self.active.get(label)
