"""An in-memory MAVLink link between a GCS-role and a vehicle-role machine, on a fake clock.

Both sides are sans-I/O machines (``pop_outgoing()``, ``receive(msg, now)``, ``next_deadline()``,
``handle_timeout(now)``; the GCS side may have ``finished``). The link carries real MAVLink bytes.
Faults are either random (``drop``, ``duplicate``, ``reorder`` probabilities from a seeded rng) or
scripted with :class:`Fault`: "drop the 1st COMMAND_ACK the vehicle sends", "hold the 2nd one for
1.5 s" (which reorders it behind later traffic), "send the 1st one twice".
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from utm_gcs.protocol import MavCodec


@dataclass(frozen=True)
class Fault:
    """Scripted fault on the ``nth`` (1-based) message of type ``kind`` sent by ``sender``."""

    sender: str  # "gcs" or "vehicle"
    kind: str
    nth: int = 1
    action: str = "drop"  # "drop", "duplicate" (the copy ``delay_s`` later) or "delay"
    delay_s: float = 0.0


class Group:
    """Several GCS-side machines sharing one link, as a single machine (finished when all are)."""

    def __init__(self, *machines: Any) -> None:
        self.machines = machines

    @property
    def finished(self) -> bool:
        return all(m.finished for m in self.machines)

    def pop_outgoing(self) -> list[Any]:
        return [msg for m in self.machines for msg in m.pop_outgoing()]

    def receive(self, msg: Any, now: float) -> None:
        for m in self.machines:
            m.receive(msg, now)

    def next_deadline(self) -> float | None:
        times = [t for m in self.machines if (t := m.next_deadline()) is not None]
        return min(times) if times else None

    def handle_timeout(self, now: float) -> None:
        for m in self.machines:
            m.handle_timeout(now)


@dataclass
class Link:
    """Carries real MAVLink bytes both ways, with random and scripted faults (see module doc)."""

    gcs: Any
    vehicle: Any
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    faults: tuple[Fault, ...] = ()
    now: float = 0.0
    tick_s: float = 0.05
    log: list[tuple[str, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._codecs = {"gcs": MavCodec(255, 190), "vehicle": MavCodec(self.vehicle.own_system, 1)}
        self._readers = {"gcs": MavCodec(255, 190), "vehicle": MavCodec(self.vehicle.own_system, 1)}
        self._sent: Counter[tuple[str, str]] = Counter()
        self._held: list[tuple[float, str, bytes]] = []  # (release time, sender, frame)

    def _scripted(self, sender: str, kind: str) -> Fault | None:
        self._sent[(sender, kind)] += 1
        n = self._sent[(sender, kind)]
        return next((f for f in self.faults if (f.sender, f.kind, f.nth) == (sender, kind, n)), None)

    def _carry(self, sender: str, machine: Any, receiver_name: str, receiver: Any) -> None:
        wire: list[bytes] = []
        for msg in machine.pop_outgoing():
            frame = self._codecs[sender].encode(msg)
            fault = self._scripted(sender, msg.get_type())
            if fault is not None and fault.action == "delay":
                self._held.append((self.now + fault.delay_s, sender, frame))
                continue
            if (fault is not None and fault.action == "drop") or self.rng.random() < self.drop:
                continue
            wire.append(frame)
            if fault is not None and fault.action == "duplicate" and fault.delay_s > 0:
                self._held.append((self.now + fault.delay_s, sender, frame))
            elif (fault is not None and fault.action == "duplicate") or self.rng.random() < self.duplicate:
                wire.append(frame)
        if len(wire) > 1 and self.rng.random() < self.reorder:
            wire.reverse()
        due = [f for t, s, f in self._held if s == sender and t <= self.now]
        self._held = [h for h in self._held if not (h[1] == sender and h[0] <= self.now)]
        for frame in wire + due:  # held frames arrive behind whatever was sent meanwhile
            for msg in self._readers[receiver_name].decode(frame):
                self.log.append((sender, msg.get_type()))
                receiver.receive(msg, self.now)

    def step(self) -> None:
        """Carry one round each way, advance the fake clock one tick, fire due timers."""
        self._carry("gcs", self.gcs, "vehicle", self.vehicle)
        self._carry("vehicle", self.vehicle, "gcs", self.gcs)
        self.now = round(self.now + self.tick_s, 9)
        for machine in (self.gcs, self.vehicle):
            deadline = machine.next_deadline()
            if deadline is not None and self.now >= deadline:
                machine.handle_timeout(self.now)

    def run(self, until_s: float = 60.0) -> None:
        """Exchange until the GCS machine is finished (or the fake clock reaches ``until_s``)."""
        while not getattr(self.gcs, "finished", False) and self.now < until_s:
            self.step()
        self._carry("gcs", self.gcs, "vehicle", self.vehicle)  # the final ACK of a download
