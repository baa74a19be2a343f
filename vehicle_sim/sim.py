"""The whole simulated fleet as one pure object: messages in, datagrams out, time given by the caller.

:class:`Simulation` owns the :class:`~vehicle_sim.dynamics.Fleet` arrays and one
:class:`~vehicle_sim.autopilot.Vehicle` per system id. ``advance_to(t_s)`` steps physics,
autopilots and telemetry in fixed steps of ``physics_dt_s`` simulated seconds; ``deliver`` hands decoded
messages to the vehicles at the current simulated time; ``pop_datagrams`` returns each vehicle's
packed output, several MAVLink frames per datagram as ArduPilot does over UDP.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from utm_gcs.protocol import MavCodec
from vehicle_sim.autopilot import Vehicle, VehicleConfig
from vehicle_sim.dynamics import Fleet
from vehicle_sim.geo import Geo
from vehicle_sim.telemetry import FleetPositions, PackedMessage

__all__ = ["SimConfig", "Simulation"]

_MAX_DATAGRAM = 1400


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Everything that defines a simulated fleet (the CLI flags map onto these fields).

    ``home`` is (latitude deg, longitude deg, altitude AMSL m) of the ground; vehicle ``i`` spawns
    ``spacing_m`` apart on a 10-wide grid east/north of it. ``wind_from_deg`` is the direction the
    wind blows *from* (meteorological convention), ``gust_m_s`` the gust standard deviation and
    ``noise_m_s2`` the control-channel noise (standard deviation of acceleration, per axis).
    """

    count: int = 1
    home: tuple[float, float, float] = (-35.363261, 149.165230, 584.0)
    seed: int = 0
    wind_m_s: float = 0.0
    wind_from_deg: float = 0.0
    gust_m_s: float = 0.0
    noise_m_s2: float = 0.0
    physics_dt_s: float = 0.05
    spacing_m: float = 5.0
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)

    def __post_init__(self) -> None:
        if not 1 <= self.count <= 254:
            raise ValueError(f"count must be within 1..254 (MAVLink system ids), got {self.count}")
        lat, lon, _ = self.home
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError(f"home must be a valid latitude/longitude, got {self.home}")
        if not (self.physics_dt_s > 0 and math.isfinite(self.physics_dt_s)):
            raise ValueError(f"physics_dt_s must be positive, got {self.physics_dt_s}")
        for name in ("wind_m_s", "gust_m_s", "noise_m_s2"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


class Simulation:
    """``config.count`` copters sharing one set of arrays."""

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self.time_s = 0.0
        self.steps = 0
        self.errors = 0
        to = math.radians(config.wind_from_deg + 180.0)
        wind = np.array([math.sin(to), math.cos(to), 0.0]) * config.wind_m_s
        self.fleet = Fleet(config.count, rng=np.random.default_rng(config.seed), wind_m_s=wind,
                           gust_m_s=config.gust_m_s, noise_m_s2=config.noise_m_s2)
        self.geo = Geo(*config.home)
        self.vehicles: list[Vehicle] = []
        self._positions = FleetPositions(self.fleet, self.geo, self.vehicles)
        self._codecs: list[MavCodec] = []
        for i in range(config.count):
            spawn = np.array([(i % 10) * config.spacing_m, (i // 10) * config.spacing_m, 0.0])
            self.vehicles.append(Vehicle(i, self.fleet, self.geo, spawn, config.vehicle, positions=self._positions))
            self._codecs.append(MavCodec(i + 1, 1))
        # time_boot_ms of the position messages each vehicle sent lately: a setpoint that echoes one
        # of them was computed by a ground station from that very position (SimRunner's pacing)
        self.sent_position_ms: list[deque[int]] = [deque(maxlen=64) for _ in range(config.count)]

    def vehicle(self, sysid: int) -> Vehicle:
        return self.vehicles[sysid - 1]

    def deliver(self, index: int | None, messages: list[Any]) -> None:
        """Hand decoded messages to vehicle ``index`` (or to every vehicle when None: a shared endpoint)."""
        targets = self.vehicles if index is None else [self.vehicles[index]]
        for msg in messages:
            for v in targets:
                try:
                    v.receive(msg, self.time_s)
                except (ValueError, TypeError, ArithmeticError, IndexError, KeyError):
                    self.errors += 1  # counted (tests assert it stays 0), never fatal

    def inject_hold(self, sysid: int, duration_s: float) -> None:
        """Fault injection: freeze vehicle ``sysid`` for ``duration_s`` simulated seconds (0 releases)."""
        self.vehicle(sysid).inject_hold(duration_s, self.time_s)

    def advance_to(self, t_s: float, *, max_steps: int | None = None) -> int:
        """Step until simulated time reaches ``t_s``; returns the number of steps taken."""
        dt = self.config.physics_dt_s
        taken = 0
        while self.time_s + dt <= t_s + 1e-9 and (max_steps is None or taken < max_steps):
            self.fleet.step(dt)
            self.time_s = round(self.time_s + dt, 9)
            self._positions.moved()
            for v in self.vehicles:
                v.update(self.time_s)
            # every vehicle's update first (it may move its own row: a landing zeroes its velocity),
            # then the messages, whose position fields are computed for the fleet at once
            self._positions.open(self.time_s)
            for v in self.vehicles:
                v.periodic(self.time_s)
            self._positions.close()
            taken += 1
        self.steps += taken
        return taken

    def pop_datagrams(self) -> list[tuple[int, bytes]]:
        """(vehicle index, datagram) pairs with everything the vehicles queued since the last call."""
        out: list[tuple[int, bytes]] = []
        for v, codec in zip(self.vehicles, self._codecs):
            v.outbox_deferred()
            if not v.outbox:
                continue
            sent = self.sent_position_ms[v.index]
            frames = []
            for msg in v.outbox:
                if type(msg) is PackedMessage:  # the position messages (only they are packed so)
                    sent.append(msg.time_boot_ms)
                try:
                    frames.append(codec.encode(msg))
                except (struct.error, ValueError, TypeError):
                    self.errors += 1  # a field out of range: drop the message, never the simulator
            v.outbox.clear()
            out.extend((v.index, data) for data in _datagrams(frames))
        return out


def _datagrams(frames: list[bytes]) -> list[bytes]:
    """``frames`` packed into datagrams of at most _MAX_DATAGRAM bytes (a frame larger goes alone)."""
    if sum(map(len, frames)) <= _MAX_DATAGRAM:  # nearly always: one telemetry tick's few frames
        return [b"".join(frames)] if frames else []
    out, chunk = [], bytearray()
    for frame in frames:
        if chunk and len(chunk) + len(frame) > _MAX_DATAGRAM:
            out.append(bytes(chunk))
            chunk = bytearray()
        chunk += frame
    if chunk:
        out.append(bytes(chunk))
    return out
