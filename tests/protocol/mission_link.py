"""An in-memory lossy MAVLink link between a GCS-role and a vehicle-role machine (fake clock)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from utm_gcs.protocol import MavCodec


@dataclass
class Link:
    """Carries real MAVLink bytes both ways; ``drop``, ``duplicate`` and ``reorder`` are probabilities."""

    gcs: Any
    vehicle: Any
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    now: float = 0.0
    tick_s: float = 0.05
    log: list[tuple[str, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._codecs = {"gcs": MavCodec(255, 190), "vehicle": MavCodec(self.vehicle.own_system, 1)}
        self._readers = {"gcs": MavCodec(255, 190), "vehicle": MavCodec(self.vehicle.own_system, 1)}

    def _carry(self, sender: str, machine: Any, receiver_name: str, receiver: Any) -> None:
        frames = [self._codecs[sender].encode(m) for m in machine.pop_outgoing()]
        wire: list[bytes] = []
        for frame in frames:
            if self.rng.random() < self.drop:
                continue
            wire.append(frame)
            if self.rng.random() < self.duplicate:
                wire.append(frame)
        if len(wire) > 1 and self.rng.random() < self.reorder:
            wire.reverse()
        for frame in wire:
            for msg in self._readers[receiver_name].decode(frame):
                self.log.append((sender, msg.get_type()))
                receiver.receive(msg, self.now)

    def run(self, until_s: float = 60.0) -> None:
        """Exchange until the GCS machine is finished (or ``until_s`` of fake time passes)."""
        while not self.gcs.finished and self.now < until_s:
            self._carry("gcs", self.gcs, "vehicle", self.vehicle)
            self._carry("vehicle", self.vehicle, "gcs", self.gcs)
            self.now += self.tick_s
            for machine in (self.gcs, self.vehicle):
                deadline = machine.next_deadline()
                if deadline is not None and self.now >= deadline:
                    machine.handle_timeout(self.now)
        self._carry("gcs", self.gcs, "vehicle", self.vehicle)  # the final ACK of a download
