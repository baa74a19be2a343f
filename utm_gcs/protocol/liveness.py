"""Link liveness from HEARTBEATs per (system, component), and the GCS's own heartbeat, sans-I/O.

A peer is *alive* from its first HEARTBEAT until ``timeout_s`` pass without any message from it. The monitor is
stepped like every protocol object here: ``receive(msg, now)``, ``next_deadline()``,
``handle_timeout(now)``; it emits :class:`PeerUp` / :class:`PeerLost` events and, every
``period_s``, a GCS HEARTBEAT (type GCS, autopilot INVALID) in ``pop_outgoing()`` — ArduPilot's GCS
failsafe counts these heartbeats from the MAV_GCS_SYSID/SYSID_MYGCS system only.

``period_s`` is in *vehicle* seconds. A simulator running faster than real time (vehicle_sim or
SITL ``--speedup``) would otherwise get one heartbeat per several of its seconds and trip
FS_GCS_TIMEOUT (5 s by default). The monitor therefore measures how fast each peer's clock runs
against ``now`` — from ``time_boot_ms`` when the peer streams it, else from the arrival rate of its
own 1 Hz HEARTBEATs — and beats every ``period_s / scale`` of ``now``, where ``scale`` is the
fastest peer's rate clipped to ``[1, max_time_scale]`` (never slower than ``period_s`` of ``now``).
A fixed ``time_scale`` switches the measurement off.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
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


_RATE_WINDOW_S = 2.0  # clock-rate samples older than this (in ``now``) are forgotten
_RATE_MIN_SPAN_S = 0.25  # shortest span of ``now`` a time_boot_ms rate is computed over
_HEARTBEATS_FOR_RATE = 3  # heartbeat arrivals needed before their rate counts
_RESCHEDULE_CHECK_S = 0.01  # how often (in ``now``) receive() looks whether the next heartbeat came closer


@dataclass
class _ClockRate:
    """How fast one peer's clock runs per second of ``now`` (None until measured)."""

    boot: deque[tuple[float, float]] = field(default_factory=deque)  # (now, time_boot_s)
    beats: deque[float] = field(default_factory=deque)  # HEARTBEAT arrival times

    def sample(self, msg: Any, now: float) -> None:
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None:
            boot_s = float(boot_ms) / 1e3
            if self.boot and boot_s < self.boot[-1][1]:
                self.boot.clear()  # the vehicle rebooted
            self.boot.append((now, boot_s))
            _trim(self.boot, now, key=lambda x: x[0])
        elif msg.get_type() == "HEARTBEAT":
            self.beats.append(now)
            _trim(self.beats, now, key=lambda x: x, keep=_HEARTBEATS_FOR_RATE)

    def rate(self) -> float | None:
        if len(self.boot) >= 2 and self.boot[-1][0] - self.boot[0][0] >= _RATE_MIN_SPAN_S:
            (t0, b0), (t1, b1) = self.boot[0], self.boot[-1]
            return (b1 - b0) / (t1 - t0)
        if len(self.beats) >= _HEARTBEATS_FOR_RATE and self.beats[-1] > self.beats[0]:
            return (len(self.beats) - 1) / (self.beats[-1] - self.beats[0])
        return None


def _trim(samples: deque[Any], now: float, *, key: Any, keep: int = 2) -> None:
    while len(samples) > keep and now - key(samples[0]) > _RATE_WINDOW_S:
        samples.popleft()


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
        Silence (no message at all, once it has sent a HEARTBEAT) after which a peer is lost
        (ArduPilot's own GCS failsafe default is 5 s).
    period_s : float or None
        GCS heartbeat period in vehicle seconds; None sends none (a passive monitor).
    time_scale : float or None
        Vehicle seconds per second of ``now``; None measures it from the peers (module notes),
        1.0 keeps the period in ``now`` seconds whatever the vehicles do.
    max_time_scale : float
        Upper bound of the measured scale (heartbeats at most ``max_time_scale / period_s`` Hz).
    """

    def __init__(self, *, timeout_s: float = 3.0, period_s: float | None = 1.0, time_scale: float | None = None,
                 max_time_scale: float = 50.0) -> None:
        if timeout_s <= 0 or (period_s is not None and period_s <= 0):
            raise ValueError("timeout_s and period_s must be positive")
        if (time_scale is not None and time_scale <= 0) or max_time_scale < 1:
            raise ValueError("time_scale must be positive and max_time_scale at least 1")
        self.timeout_s = float(timeout_s)
        self.period_s = period_s
        self.fixed_time_scale = time_scale
        self.max_time_scale = float(max_time_scale)
        self.peers: dict[tuple[int, int], PeerInfo] = {}
        self._rates: dict[tuple[int, int], _ClockRate] = {}
        self._events: list[PeerUp | PeerLost] = []
        self._out: list[Any] = []
        self._beat_at: float | None = None  # when the last heartbeat was due
        self._planned: float | None = None  # the deadline next_deadline() last gave
        self._checked_s = -math.inf
        self._rescheduled = False  # see pop_rescheduled

    @property
    def time_scale(self) -> float:
        """Vehicle seconds per second of ``now`` the heartbeat follows (fixed, or measured)."""
        if self.fixed_time_scale is not None:
            return self.fixed_time_scale
        rates = [r for c in self._rates.values() if (r := c.rate()) is not None]
        return min(max(max(rates, default=1.0), 1.0), self.max_time_scale)

    def start(self, now: float) -> None:
        if self.period_s is not None:
            self._beat(now)

    def receive(self, msg: Any, now: float) -> None:
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.fixed_time_scale is None and self.period_s is not None:
            self._rates.setdefault(key, _ClockRate()).sample(msg, now)
        if self._planned is not None and now - self._checked_s >= _RESCHEDULE_CHECK_S:
            self._checked_s = now
            beat = self._next_beat()
            # a quarter interval late is harmless; the measured rate wanders a little with every sample
            if beat is not None and beat < self._planned - 0.25 * self._interval():
                self._rescheduled = True
        info = self.peers.get(key)
        if msg.get_type() != "HEARTBEAT":
            # any message of a peer that has sent a HEARTBEAT shows its link alive (as MAVProxy's link
            # status counts every packet): on a lossy radio the 10 Hz telemetry keeps a peer whose
            # 1 Hz heartbeats happen to be lost three times in a row
            if info is not None:
                info.last_s = now
                if not info.alive:
                    info.alive = True
                    self._events.append(PeerUp(key[0], key[1], now))
            return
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
        if (beat := self._next_beat()) is not None:
            times.append(beat)
        self._planned = min(times) if times else None
        return self._planned

    def handle_timeout(self, now: float) -> None:
        for (sysid, compid), p in self.peers.items():
            if p.alive and now >= p.last_s + self.timeout_s:
                p.alive = False
                self._events.append(PeerLost(sysid, compid, now, now - p.last_s))
        beat = self._next_beat()
        if beat is not None and now >= beat:
            self._beat(now)

    def pop_events(self) -> list[PeerUp | PeerLost]:
        out, self._events = self._events, []
        return out

    def pop_rescheduled(self) -> bool:
        """True once after receive() found the next heartbeat due well before the deadline
        next_deadline() last gave (the clock rate just measured, a shorter period_s): a caller
        sleeping until that deadline asks again."""
        out, self._rescheduled = self._rescheduled, False
        return out

    def pop_outgoing(self) -> list[Any]:
        out, self._out = self._out, []
        return out

    def _interval(self) -> float:
        assert self.period_s is not None
        return self.period_s / self.time_scale

    def _next_beat(self) -> float | None:
        return None if self._beat_at is None else self._beat_at + self._interval()

    def _beat(self, now: float) -> None:
        self._out.append(
            mavlink.MAVLink_heartbeat_message(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3)
        )
        # keep a fixed cadence even when handle_timeout runs late
        due = self._next_beat()
        self._beat_at = due if due is not None and now - due < self._interval() else now
