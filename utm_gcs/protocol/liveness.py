"""Link liveness from HEARTBEATs per (system, component), and the GCS's own heartbeat, sans-I/O.

A peer is *alive* from its first HEARTBEAT until ``timeout_s`` pass without one. The monitor is
stepped like every protocol object here: ``receive(msg, now)``, ``next_deadline()``,
``handle_timeout(now)``; it emits :class:`PeerUp` / :class:`PeerLost` events and, every
``period_s``, a GCS HEARTBEAT (type GCS, autopilot INVALID) in ``pop_outgoing()`` — ArduPilot's GCS
failsafe counts these heartbeats from the MAV_GCS_SYSID/SYSID_MYGCS system only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from utm_gcs.protocol.codec import mavlink

__all__ = ["LinkMonitor", "PeerUp", "PeerLost", "PeerInfo"]

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4


@dataclass(frozen=True)
class PeerUp:
    system: int
    component: int
    at_s: float


@dataclass(frozen=True)
class PeerLost:
    system: int
    component: int
    at_s: float
    silent_s: float


@dataclass
class PeerInfo:
    """What the last HEARTBEAT of a peer said."""

    last_s: float
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    alive: bool = True

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & 128)


class LinkMonitor:
    """Heartbeat liveness of every peer seen, plus the GCS heartbeat generator.

    Parameters
    ----------
    timeout_s : float
        Silence after which a peer is lost (ArduPilot's own GCS failsafe default is 5 s).
    period_s : float or None
        GCS heartbeat period; None sends none (a passive monitor).
    """

    def __init__(self, *, timeout_s: float = 3.0, period_s: float | None = 1.0) -> None:
        if timeout_s <= 0 or (period_s is not None and period_s <= 0):
            raise ValueError("timeout_s and period_s must be positive")
        self.timeout_s = float(timeout_s)
        self.period_s = period_s
        self.peers: dict[tuple[int, int], PeerInfo] = {}
        self._events: list[PeerUp | PeerLost] = []
        self._out: list[Any] = []
        self._next_beat: float | None = None

    def start(self, now: float) -> None:
        if self.period_s is not None:
            self._beat(now)

    def receive(self, msg: Any, now: float) -> None:
        if msg.get_type() != "HEARTBEAT":
            return
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        info = self.peers.get(key)
        fresh = info is None or not info.alive
        self.peers[key] = PeerInfo(now, int(msg.type), int(msg.autopilot), int(msg.base_mode), int(msg.custom_mode),
                                   int(msg.system_status))
        if fresh:
            self._events.append(PeerUp(key[0], key[1], now))

    def is_alive(self, system: int, component: int = 1) -> bool:
        info = self.peers.get((system, component))
        return info is not None and info.alive

    def next_deadline(self) -> float | None:
        times = [p.last_s + self.timeout_s for p in self.peers.values() if p.alive]
        if self._next_beat is not None:
            times.append(self._next_beat)
        return min(times) if times else None

    def handle_timeout(self, now: float) -> None:
        for (sysid, compid), p in self.peers.items():
            if p.alive and now >= p.last_s + self.timeout_s:
                p.alive = False
                self._events.append(PeerLost(sysid, compid, now, now - p.last_s))
        if self._next_beat is not None and now >= self._next_beat:
            self._beat(now)

    def pop_events(self) -> list[PeerUp | PeerLost]:
        out, self._events = self._events, []
        return out

    def pop_outgoing(self) -> list[Any]:
        out, self._out = self._out, []
        return out

    def _beat(self, now: float) -> None:
        self._out.append(mavlink.MAVLink_heartbeat_message(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3))
        assert self.period_s is not None
        # keep a fixed cadence even when handle_timeout runs late
        base = self._next_beat if self._next_beat is not None and now - self._next_beat < self.period_s else now
        self._next_beat = base + self.period_s
