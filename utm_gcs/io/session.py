"""Async vehicle sessions over a shared MAVLink connection: what a ground station does with a copter.

Theory of operation
-------------------
:class:`MavRouter` owns one :class:`~utm_gcs.io.connection.MavlinkConnection` (which may carry a
whole fleet). Every message is handed, in the event-loop callback that read it (the connection's sink, no
queue), to the session for its source system and to a :class:`~utm_gcs.protocol.LinkMonitor`; a ticker sends
the GCS heartbeat (1 Hz, which ArduPilot's GCS failsafe counts) and declares a system lost after
``link_timeout_s`` of silence. The heartbeat period is in *vehicle* seconds: the monitor measures how fast the
vehicles' clocks run against the event loop's (``time_boot_ms``, else their own heartbeat rate), so a simulator at
speed-up 8 gets 8 heartbeats per wall second and its FS_GCS_TIMEOUT (5 s) is not tripped;
``time_scale=`` fixes the ratio instead. ``link_timeout_s`` stays in wall seconds.

:class:`VehicleSession` is the async face of one vehicle. It keeps the latest HEARTBEAT,
GLOBAL_POSITION_INT, HOME_POSITION and STATUSTEXTs, and runs the sans-I/O protocol machines
(commands with ack, mission transfers, parameter reads and writes) with ``loop.time()`` as their
clock: the session feeds them every message and wakes the awaiting coroutine, which calls
``handle_timeout`` at their deadlines. Every await takes ``timeout=`` and raises
:class:`~utm_gcs.io.connection.IoTimeout`; telemetry iterators raise :class:`VehicleLost` when
the vehicle falls silent or the link closes, instead of hanging. Errors of the vehicle (a refused
arm, a rejected mission) are the typed protocol errors (:class:`~utm_gcs.protocol.CommandError`,
:class:`~utm_gcs.protocol.MissionTransferError`) with the vehicle's own explanation (its last
``PreArm:``/``Mode change`` STATUSTEXT) appended.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import deque
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from typing import Any

from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.errors import IoError, IoTimeout, LinkClosed, NoHeartbeat, VehicleLost
from utm_gcs.protocol import (
    COPTER_MODES,
    deg_e7,
    FORCE_ARM_MAGIC,
    FORCE_DISARM_MAGIC,
    CommandDenied,
    CommandError,
    CommandFailed,
    CommandRejected,
    CommandSender,
    LinkMonitor,
    MissionCancelled,
    MissionClearer,
    MissionDownloader,
    MissionItem,
    MissionTimeout,
    MissionUploader,
    ParamError,
    ParamTimeout,
    ParamUnknown,
    PeerLost,
    mavlink,
    mode_name,
)
from utm_gcs.protocol.plan_mission import GuidedSetpoint
from utm_gcs.protocol.settle import Settling
from utm_gcs.protocol.vehicle_params import (NAMINGS, ParamExchange, VehicleParams, limit_names, naming_of,
                                             translate)

__all__ = ["COPTER_MODES", "MavRouter", "Position", "VehicleLost", "VehicleSession", "NoHeartbeat"]


def _deadline_s(timeout: float | None) -> float:
    """A parameter exchange's own deadline: the caller's timeout (none: ask until answered)."""
    return math.inf if timeout is None else timeout


#: Vehicle seconds between attempts of a command without its COMMAND_ACK (the deadline bounds the
#: attempts), and the least wall seconds between them.
COMMAND_RETRY_S = 0.4
_MIN_RETRY_S = 0.05
#: Vehicle seconds a refusal waits for an ACCEPTED of the same command before it stands: a duplicated
#: command's second copy is refused ("can't takeoff again") and its ack can overtake the first's
#: (CommandSender's ``settle_s``).
COMMAND_SETTLE_S = 0.3
#: Vehicle seconds the session watches the vehicle to judge an ambiguous refusal (a refused retry).
JUDGE_S = 3.0


@dataclass(frozen=True)
class Position:
    """GLOBAL_POSITION_INT decoded: SI units, NED velocity."""

    time_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float

    @classmethod
    def from_message(cls, m: Any) -> Position:
        return cls(m.time_boot_ms / 1e3, m.lat / 1e7, m.lon / 1e7, m.alt / 1e3, m.relative_alt / 1e3,
                   m.vx / 100.0, m.vy / 100.0, m.vz / 100.0)


class MavRouter:
    """One MAVLink connection shared by many :class:`VehicleSession` objects (async context manager).

    Parameters
    ----------
    connection : MavlinkConnection
    heartbeat_period_s : float or None
        GCS heartbeat period in vehicle seconds (None: send none).
    link_timeout_s : float
        Wall seconds of silence after which a vehicle is lost.
    time_scale : float or None
        Vehicle seconds per wall second; None measures it from the vehicles (module notes).
    """

    def __init__(self, connection: MavlinkConnection, *, heartbeat_period_s: float | None = 1.0,
                 link_timeout_s: float = 3.0, time_scale: float | None = None) -> None:
        self.connection = connection
        self.monitor = LinkMonitor(timeout_s=link_timeout_s, period_s=heartbeat_period_s, time_scale=time_scale)
        self._sessions: dict[int, VehicleSession] = {}
        self._heard: asyncio.Event | None = None
        self._reschedule = asyncio.Event()  # the ticker's sleep is too long: the next heartbeat came closer
        self._tasks: list[asyncio.Task[None]] = []
        self.closed = False

    async def __aenter__(self) -> MavRouter:
        loop = asyncio.get_running_loop()
        self._heard = asyncio.Event()
        self.monitor.start(loop.time())
        self._flush_monitor()
        self.connection.set_sink(self._dispatch, self._link_closed)
        self._tasks = [loop.create_task(self._ticker(), name="mav-router-ticker")]
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.connection.set_sink(None)
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t

    def send(self, msg: Any, target_system: int | None = None) -> None:
        self.connection.send(msg, target_system)

    def session(self, system_id: int, **options: Any) -> VehicleSession:
        """A new (not yet entered) session for ``system_id`` on this router."""
        return VehicleSession(self, system_id, **options)

    @contextlib.asynccontextmanager
    async def sessions(self, system_ids: Sequence[int], **options: Any) -> AsyncIterator[list[VehicleSession]]:
        """Entered sessions for ``system_ids`` (in that order), all closed on exit."""
        async with contextlib.AsyncExitStack() as stack:
            yield [await stack.enter_async_context(self.session(s, **options)) for s in system_ids]

    async def wait_systems(self, count: int, *, timeout: float | None = 10.0) -> list[int]:
        """Wait until ``count`` systems have sent a heartbeat; return their ids (sorted)."""
        loop = asyncio.get_running_loop()
        end = None if timeout is None else loop.time() + timeout
        while True:
            alive = sorted(s for (s, c), p in self.monitor.peers.items() if p.alive and c == 1)
            if len(alive) >= count:
                return alive
            assert self._heard is not None
            self._heard.clear()
            left = None if end is None else end - loop.time()
            if left is not None and left <= 0:
                raise IoTimeout(f"{self.connection.spec}: {len(alive)} of {count} vehicles heard within {timeout:g} s")
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(left):
                    await self._heard.wait()

    # -- internals ----------------------------------------------------------------------------
    def _attach(self, session: VehicleSession) -> None:
        if session.system_id in self._sessions:
            raise IoError(f"system {session.system_id} already has an open session on this router")
        self._sessions[session.system_id] = session

    def _detach(self, session: VehicleSession) -> None:
        if self._sessions.get(session.system_id) is session:
            del self._sessions[session.system_id]

    def _flush_monitor(self) -> None:
        for msg in self.monitor.pop_outgoing():
            with contextlib.suppress(LinkClosed):
                self.connection.send(msg)
        for event in self.monitor.pop_events():
            if isinstance(event, PeerLost) and event.component == 1 and event.system in self._sessions:
                self._sessions[event.system]._lost(f"no HEARTBEAT for {event.silent_s:.1f} s")

    def _dispatch(self, msg: Any) -> None:
        """Every message, synchronously in the callback that read it (the connection's sink)."""
        now = asyncio.get_running_loop().time()
        self.monitor.receive(msg, now)
        if self.monitor.pop_rescheduled():
            self._reschedule.set()
        if msg.get_type() == "HEARTBEAT" and self._heard is not None:
            self._heard.set()
        session = self._sessions.get(msg.get_srcSystem())
        if session is not None:
            session._receive(msg, now)
        self._flush_monitor()

    def _link_closed(self) -> None:
        self.closed = True
        for s in list(self._sessions.values()):
            s._lost("the link closed")

    async def _ticker(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            deadline = self.monitor.next_deadline()
            self._reschedule.clear()
            # woken early when the next heartbeat came closer: a sleep planned on the unmeasured clock
            # (1 s per vehicle second) would leave a simulator at speed-up 25 without one for 5 of its seconds
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.2 if deadline is None else min(max(deadline - loop.time(), 0.0), 0.2)):
                    await self._reschedule.wait()
            self.monitor.handle_timeout(loop.time())
            self._flush_monitor()


class VehicleSession:
    """One vehicle (an async context manager); see the module notes.

    Parameters
    ----------
    router : MavRouter
    system_id : int
    component_id : int
        The autopilot's component (1).
    heartbeat_timeout_s : float
        How long ``__aenter__`` waits for the first HEARTBEAT.
    """

    def __init__(self, router: MavRouter, system_id: int, *, component_id: int = 1,
                 heartbeat_timeout_s: float = 10.0) -> None:
        self.router = router
        self.system_id = int(system_id)
        self.component_id = int(component_id)
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.heartbeat: Any = None
        self.position: Position | None = None
        self.home: Any = None
        self.statustexts: deque[tuple[int, str]] = deque(maxlen=50)
        self.mission_current: int | None = None
        self.items_reached: list[int] = []
        self.position_seq = 0  # GLOBAL_POSITION_INT received so far
        self.position_rx_s: float | None = None  # loop time the latest one arrived
        self.naming: str | None = None  # "classic" or "2026", once a parameter read has told it
        self._machines: set[Any] = set()
        self._wake = asyncio.Event()
        self._position_events: set[asyncio.Event] = set()
        self._message_waiters: list[tuple[Any, asyncio.Future[Any]]] = []
        self._lost_reason: str | None = None
        self._entered = False
        self._closed = False

    # -- lifecycle --------------------------------------------------------------------------
    async def __aenter__(self) -> VehicleSession:
        if self._entered:
            raise IoError(f"session for system {self.system_id} is already open (not re-entrant)")
        self._entered = True
        self.router._attach(self)
        try:
            await self.wait_message(lambda m: m.get_type() == "HEARTBEAT", timeout=self.heartbeat_timeout_s)
        except IoTimeout:
            self.router._detach(self)
            self._entered = False
            raise NoHeartbeat(f"system {self.system_id}: no HEARTBEAT within {self.heartbeat_timeout_s:g} s "
                              f"on {self.router.connection.spec}") from None
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.router._detach(self)
        self._entered = False
        self._closed = True
        for ev in list(self._position_events):
            ev.set()

    # -- state ----------------------------------------------------------------------------------
    @property
    def mode(self) -> str | None:
        if self.heartbeat is None:
            return None
        return mode_name(self.heartbeat.custom_mode)

    @property
    def armed(self) -> bool:
        return self.heartbeat is not None and bool(self.heartbeat.base_mode & 128)

    @property
    def lost(self) -> bool:
        return self._lost_reason is not None

    @property
    def lost_reason(self) -> str | None:
        """Why the vehicle is lost (None while it is not)."""
        return self._lost_reason

    def last_text(self, *prefixes: str) -> str | None:
        """The latest STATUSTEXT starting with one of ``prefixes`` (any when none given)."""
        for _, text in reversed(self.statustexts):
            if not prefixes or text.startswith(prefixes):
                return text
        return None

    # -- feeding ------------------------------------------------------------------------------
    def _receive(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcComponent() == self.component_id:
            self.heartbeat = msg
            self._lost_reason = None
        elif kind == "GLOBAL_POSITION_INT":
            self.position = Position.from_message(msg)
            self.position_seq += 1
            self.position_rx_s = now
            for ev in self._position_events:
                ev.set()
        elif kind == "STATUSTEXT":
            self.statustexts.append((int(msg.severity), str(msg.text)))
        elif kind == "HOME_POSITION":
            self.home = msg
        elif kind == "MISSION_CURRENT":
            self.mission_current = int(msg.seq)
        elif kind == "MISSION_ITEM_REACHED":
            self.items_reached.append(int(msg.seq))
        for m in list(self._machines):
            m.receive(msg, now)
            self._flush(m)
        for pred, fut in list(self._message_waiters):
            if not fut.done() and pred(msg):
                fut.set_result(msg)
        self._wake.set()

    def _lost(self, reason: str) -> None:
        self._lost_reason = reason
        for ev in list(self._position_events):
            ev.set()
        for _, fut in self._message_waiters:
            if not fut.done():
                fut.set_exception(VehicleLost(f"system {self.system_id}: {reason}"))
        self._wake.set()

    def _flush(self, machine: Any) -> None:
        for out in machine.pop_outgoing():
            self.router.send(out, self.system_id)

    # -- primitives -----------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        """Send a message to this vehicle (no acknowledgement)."""
        self.router.send(msg, self.system_id)

    async def wait_message(self, predicate: Any, *, timeout: float | None = 5.0) -> Any:
        """The next message from this vehicle for which ``predicate(msg)`` is true."""
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        entry = (predicate, fut)
        self._message_waiters.append(entry)
        try:
            async with asyncio.timeout(timeout):
                return await fut
        except TimeoutError:
            raise IoTimeout(f"system {self.system_id}: no matching message within {timeout:g} s") from None
        finally:
            self._message_waiters.remove(entry)

    async def wait_position(self, predicate: Callable[[Position], bool], *, timeout: float | None = 5.0) -> Position:
        """The next GLOBAL_POSITION_INT, decoded, for which ``predicate`` is true."""
        msg = await self.wait_message(lambda m: m.get_type() == "GLOBAL_POSITION_INT"
                                      and predicate(Position.from_message(m)), timeout=timeout)
        return Position.from_message(msg)

    async def position_within(self, predicate: Callable[[Position], bool], vehicle_s: float) -> Position | None:
        """The first GLOBAL_POSITION_INT for which ``predicate`` is true within ``vehicle_s`` seconds of
        the vehicle's own clock (``time_boot_ms``, counted from its latest position), or None.

        Judged on the vehicle's clock, not through :meth:`wall_s`: a simulator that a busy machine
        slows down after its rate was measured still gets its seconds. Bounded in wall time as if the
        vehicle ran at real time (never slower), and by silence (:class:`VehicleLost`)."""
        start = None if self.position is None else self.position.time_boot_s

        def done(p: Position) -> bool:
            nonlocal start
            if start is None or p.time_boot_s < start:  # the first position, or a reboot
                start = p.time_boot_s
            return predicate(p) or p.time_boot_s - start >= vehicle_s

        try:
            p = await self.wait_position(done, timeout=max(vehicle_s, 5.0))
        except IoTimeout:
            return None
        return p if predicate(p) else None

    async def _run(self, machine: Any, timeout: float | None, what: str) -> Any:
        loop = asyncio.get_running_loop()
        end = None if timeout is None else loop.time() + timeout
        self._machines.add(machine)
        try:
            machine.start(loop.time())
            self._flush(machine)
            while not machine.finished:
                if self._lost_reason is not None:
                    raise VehicleLost(f"system {self.system_id}: {what}: {self._lost_reason}")
                now = loop.time()
                if end is not None and now >= end:
                    if isinstance(machine, Settling) and machine.settling:  # a refusal came in time: the answer
                        machine.settle_now()
                        break
                    raise IoTimeout(f"system {self.system_id}: {what} did not finish within {timeout:g} s")
                deadline = machine.next_deadline()
                waits = [d - now for d in (deadline, end) if d is not None]
                self._wake.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(max(0.0, min(waits)) if waits else None):
                        await self._wake.wait()
                machine.handle_timeout(loop.time())
                self._flush(machine)
        finally:
            self._machines.discard(machine)
        if machine.error is not None:
            raise machine.error
        return machine

    async def command(self, command: int, *params: float, use_int: bool = False, frame: int = 6,
                      timeout: float | None = 5.0, explain: Sequence[str] = ()) -> None:
        """Send a command and wait for ACCEPTED, re-sending it every :data:`COMMAND_RETRY_S` of vehicle
        time until ``timeout`` (wall); a refusal (final after :data:`COMMAND_SETTLE_S`) raises the typed
        CommandError, with the vehicle's latest STATUSTEXT starting with one of ``explain`` appended to its
        message."""
        # re-sent every COMMAND_RETRY_S until the deadline: at 30 % loss each way an attempt is answered
        # only half the time, so a fixed three retries lose one command in fifteen
        # (in vehicle seconds: a speed-up 8 simulator must not wait 3 of its seconds for a lost DO_CHANGE_SPEED)
        retry_s = max(_MIN_RETRY_S, self.wall_s(COMMAND_RETRY_S))
        retries = 3 if timeout is None else max(3, math.ceil(timeout / retry_s) - 1)
        sender = CommandSender(self.system_id, self.component_id, command, *params, use_int=use_int, frame=frame,
                               retry_s=retry_s, retries=retries, settle_s=self._settle_s())
        mark = len(self.statustexts)
        try:
            await self._run(sender, timeout, f"command {command}")
        except CommandError as exc:
            await asyncio.sleep(0.05)  # the explanation STATUSTEXT usually follows the ack
            texts = [t for _, t in list(self.statustexts)[mark:] if not explain or t.startswith(tuple(explain))]
            if texts:
                exc.args = (f"{exc.args[0]} ({'; '.join(texts[-3:])})",)
            raise

    def _settle_s(self) -> float:
        """Wall seconds a refusal (a command's, a mission upload's last ERROR) settles: COMMAND_SETTLE_S."""
        return max(_MIN_RETRY_S, self.wall_s(COMMAND_SETTLE_S))

    def wall_s(self, vehicle_s: float) -> float:
        """Ground-station seconds for ``vehicle_s`` seconds of this vehicle's clock, at the rate the router
        measures the vehicles' clocks run (``time_boot_ms``; 1 until measured, and never below 1): a
        timeout stated in vehicle time, as ArduPilot's own are, for SITL at --speedup 5 as for a real vehicle."""
        return vehicle_s / self.router.monitor.time_scale

    # -- parameters -----------------------------------------------------------------------------
    async def param_get(self, name: str, *, timeout: float | None = 10.0) -> float:
        """Read a parameter, named as the vehicle names it (asked again every 0.5 s until ``timeout``).

        Raises
        ------
        ParamUnknown
            The vehicle answered PARAM_ERROR: it has no such parameter (at once, no waiting).
        IoTimeout
            Neither PARAM_VALUE nor PARAM_ERROR came; the message names the parameter.
        """
        return (await self.param_get_any((name,), timeout=timeout))[1]

    async def param_get_any(self, names: Sequence[str], *, timeout: float | None = 10.0) -> tuple[str, float]:
        """Read whichever of ``names`` (one quantity in several namings) the vehicle has: all are asked
        at once, the first PARAM_VALUE wins, a name answered with PARAM_ERROR is not asked again; if
        every one is, :class:`ParamUnknown`. The naming is told by the answers, never by a timeout."""
        ex = await self._params(ParamExchange(self.system_id, self.component_id, [tuple(names)], required=True,
                                              deadline_s=_deadline_s(timeout)), timeout)
        name, value = next(iter(ex.values.items()))
        return name, value

    async def param_set(self, name: str, value: float, *, timeout: float | None = 10.0) -> float:
        """Set a parameter (named as the vehicle names it) and return the value the vehicle reports back.
        A PARAM_ERROR answer (unknown name, value out of range, read-only) raises at once."""
        ex = await self._params(ParamExchange(self.system_id, self.component_id, [(name,)], set_value=value,
                                              deadline_s=_deadline_s(timeout)), timeout)
        return ex.values[name]

    async def param_set_translated(self, name: str, value: float, *,
                                   timeout: float | None = 10.0) -> tuple[str, float, float]:
        """Set ``name = value`` given in either ArduPilot naming (``WPNAV_ACCEL=500`` or ``WP_ACC=5``),
        translated into this vehicle's (:meth:`detect_naming`); returns the name and value sent and the
        value the vehicle reports back."""
        own, own_value = translate(name, value, await self.detect_naming(timeout=timeout))
        return own, own_value, await self.param_set(own, own_value, timeout=timeout)

    async def detect_naming(self, *, timeout: float | None = 10.0) -> str:
        """This vehicle's parameter naming, ``"classic"`` or ``"2026"``: told once by its answer to the
        waypoint speed asked by both names (PARAM_VALUE for one, PARAM_ERROR for the other), then kept."""
        if self.naming is None:
            name, _ = await self.param_get_any(tuple(limit_names(n)[0] for n in NAMINGS), timeout=timeout)
            self.naming = naming_of(name)
        return self.naming  # type: ignore[return-value]

    async def _params(self, ex: ParamExchange, timeout: float | None) -> ParamExchange:
        what = "parameter " + " or ".join(n for g in ex.groups for n in g)
        try:
            await self._run(ex, None if timeout is None else timeout + 1.0, what)
        except ParamTimeout as exc:
            raise IoTimeout(f"system {self.system_id}: {exc}") from None
        except ParamError as exc:
            exc.args = (f"system {self.system_id}: {exc}",)
            raise
        return ex

    async def vehicle_params(self, *, timeout: float | None = 10.0) -> VehicleParams:
        """The vehicle's speed, acceleration, jerk and waypoint radius, read in one exchange and decoded
        once (:class:`~utm_gcs.protocol.vehicle_params.VehicleParams`). The first read asks both
        namings (WPNAV_SPEED … and WP_SPD …) and keeps the one the vehicle answers in
        :attr:`naming`; later reads ask only that one. The speed must answer; a limit the vehicle
        answers with PARAM_ERROR takes ArduPilot's default. ``timeout`` bounds the whole read."""
        namings = [self.naming] if self.naming else list(NAMINGS)
        groups = [tuple(limit_names(n)[k] for n in namings) for k in range(4)]
        ex = await self._params(ParamExchange(self.system_id, self.component_id, groups,
                                              deadline_s=_deadline_s(timeout)), timeout)
        if groups[0] in ex.unknown:
            raise ParamUnknown(f"system {self.system_id}: the vehicle has no parameter {' or '.join(groups[0])}",
                               names=groups[0])
        decoded = VehicleParams.decode(ex.values)
        self.naming = decoded.naming
        return decoded

    async def request_streams(self, rate_hz: float = 10.0, *, timeout: float | None = 5.0) -> None:
        """Ask for GLOBAL_POSITION_INT at ``rate_hz`` and the mission/system messages at 2 Hz."""
        for msg_id, hz in ((mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, rate_hz),
                           (mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 2.0), (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1.0)):
            await self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, timeout=timeout)

    async def set_mode(self, mode: str, *, timeout: float | None = 5.0) -> None:
        """Change flight mode (DO_SET_MODE) and wait until the HEARTBEAT shows it."""
        try:
            custom = COPTER_MODES[mode.upper()]
        except KeyError:
            raise ValueError(f"unknown ArduCopter mode {mode!r}; one of {', '.join(COPTER_MODES)}") from None
        await self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, custom, timeout=timeout, explain=("Mode change",))
        if self.mode != mode.upper():
            await self.wait_message(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == custom,
                                    timeout=timeout)

    async def arm(self, *, force: bool = False, timeout: float | None = 5.0) -> None:
        """Arm; a refusal names the vehicle's PreArm/Arm reasons. A refusal of a retry (the first
        copy's ack lost: AP_Arming::arm returns false when already armed) is judged by the HEARTBEAT."""
        mark = len(self.statustexts)
        try:
            await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM_MAGIC if force else 0,
                               timeout=timeout, explain=("PreArm", "Arm"))
        except CommandError as exc:
            if not exc.ambiguous:
                raise
            with contextlib.suppress(IoTimeout):
                if not self.armed:
                    await self.wait_message(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & 128,
                                            timeout=self.wall_s(JUDGE_S))
            if not self.armed:
                raise
        if not self.armed:
            try:
                await self.wait_message(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & 128, timeout=timeout)
            except IoTimeout:
                said = "; ".join(t for _, t in list(self.statustexts)[mark:][-3:])  # "GCS Failsafe - Disarming"
                raise IoTimeout(f"system {self.system_id}: ARM accepted, but no HEARTBEAT said armed within "
                                f"{timeout:g} s" + (f" ({said})" if said else "")) from None

    async def arm_when_ready(self, *, timeout: float = 120.0, retry_s: float = 0.5) -> None:
        """Arm, retrying while the vehicle refuses (EKF still converging, PreArm checks); the
        last refusal is raised when ``timeout`` runs out."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while True:
            try:
                await self.arm(timeout=min(5.0, max(0.1, end - loop.time())))
                return
            except (CommandFailed, CommandDenied, CommandRejected):
                if loop.time() + retry_s >= end:
                    raise
                await asyncio.sleep(retry_s)

    async def disarm(self, *, force: bool = False, timeout: float | None = 5.0) -> None:
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM_MAGIC if force else 0, timeout=timeout)

    async def takeoff(self, alt_m: float, *, wait: bool = True, timeout: float | None = 60.0) -> None:
        """NAV_TAKEOFF to ``alt_m`` above home (GUIDED, armed); with ``wait`` until 95 % of it.

        TAKEOFF is not safe to repeat: when the ack of the first copy is lost, the retry is refused
        because the vehicle is already climbing (Copter::do_user_takeoff, "can't takeoff again" once
        not landed). Such an ambiguous refusal is judged by what the vehicle does: armed and climbing
        within :data:`JUDGE_S` vehicle seconds is a takeoff; otherwise the refusal stands."""
        try:
            await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m,
                               timeout=min(timeout or 5, 5))
        except CommandError as exc:
            if not (exc.ambiguous and await self._climbing()):
                raise
        if wait:
            await self.wait_position(lambda p: p.relative_alt_m >= 0.95 * alt_m, timeout=timeout)

    async def _climbing(self) -> bool:
        """Armed and climbing (0.3 m above home, or rising at 0.2 m/s) within JUDGE_S vehicle seconds."""
        def up(p: Position) -> bool:
            return p.relative_alt_m > 0.3 or p.vd_m_s < -0.2

        if self.armed and self.position is not None and up(self.position):
            return True
        return await self.position_within(up, JUDGE_S) is not None and self.armed

    async def change_speed(self, speed_m_s: float, *, timeout: float | None = 3.0) -> None:
        """DO_CHANGE_SPEED (ground speed, m/s; throttle unchanged)."""
        await self.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, speed_m_s, -1, timeout=timeout)

    async def start_mission(self, *, timeout: float | None = 5.0) -> None:
        await self.command(mavlink.MAV_CMD_MISSION_START, 0, 0, timeout=timeout, explain=("Missing", "Mission"))

    async def set_mission_current(self, seq: int, *, timeout: float | None = 5.0) -> None:
        """DO_SET_MISSION_CURRENT: AUTO starts (or resumes) at item ``seq``; outside AUTO only the resume
        point moves."""
        await self.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, seq, 0, timeout=timeout)

    async def return_to_launch(self, *, timeout: float | None = 5.0) -> None:
        await self.set_mode("RTL", timeout=timeout)

    async def land(self, *, timeout: float | None = 5.0) -> None:
        await self.set_mode("LAND", timeout=timeout)

    def send_position_target(self, lat_deg: float, lon_deg: float, relative_alt_m: float, *,
                             vn_m_s: float = 0.0, ve_m_s: float = 0.0, vd_m_s: float = 0.0,
                             use_velocity: bool = True, time_boot_ms: int | None = None) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT (frame GLOBAL_RELATIVE_ALT_INT): position, optionally velocity.

        ``time_boot_ms`` is the vehicle time of the data the setpoint was computed from (MAVLink's
        use of the field: the setpoint's transport delay); default: the latest position's."""
        if time_boot_ms is None:
            time_boot_ms = 0 if self.position is None else round(self.position.time_boot_s * 1e3)
        msg = GuidedSetpoint(deg_e7(lat_deg), deg_e7(lon_deg), relative_alt_m, vn_m_s, ve_m_s,
                             vd_m_s).to_message(self.system_id, self.component_id, time_boot_ms=time_boot_ms)
        if not use_velocity:
            msg.type_mask |= 0b111000  # ignore vx, vy, vz as well: a plain position target
        self.send(msg)

    # -- missions -------------------------------------------------------------------------------
    async def upload_mission(self, items: Sequence[MissionItem], *, timeout: float | None = 30.0,
                             attempts: int = 3) -> None:
        """Upload ``items`` (item 0 is the home slot; send a placeholder, ArduPilot overwrites it).

        An upload whose every item went out but whose final MISSION_ACK never came is repeated from
        the start, up to ``attempts`` times in all (an upload is idempotent, and ArduPilot answers a
        repeated last item with ERROR, so a fresh upload is the only way to learn the outcome); so is
        one the vehicle cancelled (OPERATION_CANCELLED: eight seconds without the item it asked for,
        which a 30 % lossy radio causes about once in six 40-item uploads) or that went silent
        midway (the vehicle's cancel lost too)."""
        loop = asyncio.get_running_loop()
        end = None if timeout is None else loop.time() + timeout
        for attempt in range(1, attempts + 1):
            machine = MissionUploader(self.system_id, list(items), self.component_id, settle_s=self._settle_s())
            try:
                await self._run(machine, None if end is None else max(0.1, end - loop.time()), "mission upload")
                return
            except (MissionCancelled, MissionTimeout):
                if attempt == attempts or (end is not None and loop.time() >= end):
                    raise

    async def download_mission(self, *, timeout: float | None = 30.0) -> list[MissionItem]:
        """The vehicle's mission, item 0 (home) included."""
        machine = await self._run(MissionDownloader(self.system_id, self.component_id), timeout, "mission download")
        return list(machine.items)

    async def clear_mission(self, *, timeout: float | None = 10.0) -> None:
        await self._run(MissionClearer(self.system_id, self.component_id), timeout, "mission clear")

    # -- telemetry ------------------------------------------------------------------------------
    def watch_positions(self, event: asyncio.Event) -> None:
        """Set ``event`` at every new GLOBAL_POSITION_INT (and when the vehicle is lost or the
        session closes); :meth:`unwatch_positions` stops it. The newest is :attr:`position`."""
        self._position_events.add(event)

    def unwatch_positions(self, event: asyncio.Event) -> None:
        self._position_events.discard(event)

    async def positions(self, *, timeout: float | None = 5.0) -> AsyncIterator[Position]:
        """The newest GLOBAL_POSITION_INT each time the consumer asks, from now on: positions that
        arrived while the consumer was busy are coalesced into the latest (never a backlog of old
        ones); raises :class:`VehicleLost` or :class:`IoTimeout`."""
        ev = asyncio.Event()
        seen = self.position_seq
        self.watch_positions(ev)
        try:
            while True:
                try:
                    # asyncio.timeout, not wait_for: on Python 3.11 wait_for can swallow a
                    # cancellation that races with a ready item, and the iterator never stops
                    async with asyncio.timeout(timeout):
                        while self.position_seq == seen and self._lost_reason is None and not self._closed:
                            ev.clear()
                            await ev.wait()
                except TimeoutError:
                    raise IoTimeout(f"system {self.system_id}: no position within {timeout:g} s") from None
                if self.position_seq == seen:
                    raise VehicleLost(f"system {self.system_id}: {self._lost_reason or 'session closed'}")
                seen = self.position_seq
                assert self.position is not None
                yield self.position
        finally:
            self.unwatch_positions(ev)
