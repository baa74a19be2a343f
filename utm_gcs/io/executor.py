"""Flying planned operations with the time-critical controller as the outer loop.

Theory of operation
-------------------
A :class:`FleetExecutor` flies a set of :class:`Flight` objects (one planned operation and its
trajectory on one vehicle) through their :class:`~utm_gcs.io.session.VehicleSession`:

1. **Prepare** every vehicle: GUIDED, arm, take off to the flight layer, fly to the centre of
   its start cell and hold there (these legs come before the plan starts and are not part of it).
   In AUTO the mission is built and uploaded first, and waypoint 0 made current (see "AUTO").
2. **Anchor the plan clock** on the vehicles' own clocks (design.md): at one instant each
   vehicle's ``time_boot_ms`` is tied to plan time ``min(t_i^0) − lead_s``; from then on
   ``t = anchor + (time_boot − time_boot_at_anchor)``. A simulator at 10× runs the loop 10× faster
   in wall time and nothing else changes.
3. **Outer loop** on that clock, at ``rate_hz`` of plan time, driven by the vehicles' position
   telemetry: the :class:`~mission.timecritical.TimeCriticalController` steps every operation with
   the measured positions (the neighbour term couples them), and the ground station sends
   ``SET_POSITION_TARGET_GLOBAL_INT`` with ``p(ζ)`` and ``p'(ζ) ζ̇`` (GUIDED), or corrects the
   mission's speed with ``DO_CHANGE_SPEED`` (AUTO, below).
4. **Conformance**: at every plan step t_j of an operation, the first position at or after t_j
   is checked against the reserved cell x_j.
   A completed operation is watched until its last step time has passed, so every step counts.
5. **Endings**: an operation whose ζ reaches its end is *completed* (the vehicle then lands, or
   RTLs; in AUTO the mission's own last item, LAND or RTL, does it, and LOITER is a mode change);
   one that breaks (9) is *aborted* (LOITER or RTL, configurable: a mode change, so it leaves AUTO
   too); a vehicle whose link is lost is *aborted* with that reason. Each ending is reported
   through ``on_event`` as an :class:`ExecutorEvent`, for the ANSP (Algorithm 1 releases the reservation).

AUTO
----
The mission is :func:`~utm_gcs.protocol.plan_mission.build_mission` of the trajectory, checked
against ``red``, for the vehicle's own WPNAV_SPEED and WPNAV_RADIUS (read after setting
``FlightOptions.wpnav_params``, if any): straight legs between cell centres at the turns, each
leg's planned speed as a DO_CHANGE_SPEED item, LAND (or RTL) at the end. After the GUIDED
preparation, DO_SET_MISSION_CURRENT makes waypoint 0 (the start cell, where the vehicle holds) the
resume point; at ``t_i^0 − auto_start_lead_s`` of plan time the loop switches to AUTO, and the
mission starts at once in the air (ardupilot-behaviour.md §3): the leg to waypoint 0 has length 0,
so the vehicle leaves its start cell then. The lead (1 s) pays for the jerk-limited start: from
the hover ArduCopter needs about ``2·sqrt(v/WPNAV_JERK)`` ≈ 3 s to reach 2 m/s, half of it lost.

Open loop the vehicle falls behind: it slows into every corner and accelerates out with WPNAV_JERK
(and wind and noise add up); on fig1 (10 s steps, wind 3 m/s, noise 0.3) it ended 6-9 s late,
with 44-68 % of its steps in the reserved cell (closed loop: 100 %, see README). The outer loop
speeds it up: on every tick of an active operation it asks for

    v = ζ̇ ‖p'(ζ + look-ahead)‖ + k · p̂'(ζ)ᵀ (p(ζ) − y),

the planned speed along the curve a little ahead (``speed_lookahead_s``, 1 s: the S-curve reaches
a new speed about that much later) plus ``speed_gain_1_s`` (k = 1 /s) times the along-track gap
from the vehicle ``y`` to its virtual target ``p(ζ)``. The gap term is what GUIDED's position
controller does with the setpoint ``p(ζ)`` (its gain PSC_POSXY_P is 1 /s too); without it the
vehicle flies ``ζ̇‖p'‖`` while ζ (held back by ᾱ) waits for it, and the lateness of each corner
is never made up (measured: all four aborted by (9) at θ = 10 s). The value is clamped to
[0.2 m/s, WPNAV_SPEED] and sent as MAV_CMD_DO_CHANGE_SPEED only when it differs from the override
in force by more than ``speed_deadband_m_s`` and at most once per ``speed_min_interval_s`` of plan
time, one at a time per vehicle, in a task whose ack is checked (refusals counted in the report,
never awaited by the loop). The mission's own speed items replace the override when the vehicle
runs them (MISSION_ITEM_REACHED of their seq), and the loop then compares against that value.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mission.grid import Grid
from mission.timecritical import ControllerParams, OpStatus, TimeCriticalController
from mission.trajectory import Trajectory, TrajectoryBundle
from utm_gcs.io.connection import IoError, IoTimeout
from utm_gcs.io.session import Position, VehicleLost, VehicleSession
from utm_gcs.protocol import CommandError
from utm_gcs.protocol.plan_mission import PlannedMission, WaypointNav, build_mission

__all__ = ["ExecutorEvent", "EventKind", "Flight", "FlightOptions", "FlightReport", "FleetExecutor"]


_DO_CHANGE_SPEED = 178
_MIN_AUTO_SPEED_M_S = 0.2  # ArduCopter applies no horizontal speed below 0.1 m/s in AUTO (§4); keep moving


_BOOTING = (0, 1)  # MAV_STATE_UNINIT, MAV_STATE_BOOT


class EventKind(str, enum.Enum):
    STARTED = "started"
    COMPLETED = "completed"
    ABORTED = "aborted"


@dataclass(frozen=True)
class ExecutorEvent:
    """What the executor tells the ANSP: an operation started, completed, or aborted (with why)."""

    kind: EventKind
    op_id: str
    t_s: float
    reason: str = ""


@dataclass(frozen=True)
class Flight:
    """One planned operation to fly: its plan cells ``[step, i, j]``, trajectory and vehicle."""

    op_id: str
    cells: np.ndarray
    trajectory: Trajectory
    session: VehicleSession


@dataclass(frozen=True)
class FlightOptions:
    """How to fly (see the module notes)."""

    mode: str = "guided"
    alt_m: float = 30.0
    rate_hz: float = 10.0
    lead_s: float = 2.0
    abort_action: str = "LOITER"
    final_action: str = "LAND"
    position_tolerance_m: float = 1.5
    prepare_timeout_s: float = 120.0

    # AUTO only (see the module notes, "AUTO")
    auto_start_lead_s: float = 1.0
    speed_lookahead_s: float = 1.0
    speed_deadband_m_s: float = 0.15
    speed_min_interval_s: float = 0.5
    speed_gain_1_s: float = 1.0
    # param_set on every vehicle first (both modes), e.g. (("WPNAV_ACCEL", 500.0), ("WPNAV_JERK", 5.0))
    wpnav_params: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in ("guided", "auto"):
            raise ValueError(f"mode must be 'guided' or 'auto', got {self.mode!r}")
        for name in ("auto_start_lead_s", "speed_lookahead_s", "speed_deadband_m_s", "speed_min_interval_s",
                     "speed_gain_1_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.abort_action.upper() not in ("LOITER", "RTL", "LAND", "BRAKE"):
            raise ValueError(f"abort_action must be LOITER, RTL, LAND or BRAKE, got {self.abort_action!r}")
        if self.final_action.upper() not in ("LAND", "RTL", "LOITER"):
            raise ValueError(f"final_action must be LAND, RTL or LOITER, got {self.final_action!r}")
        if not (self.rate_hz >= 5.0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"rate_hz must be at least 5 (ArduPilot's GUIDED needs a steady stream), got {self.rate_hz}")
        if not self.alt_m > 0:
            raise ValueError(f"alt_m must be positive, got {self.alt_m}")


@dataclass
class FlightReport:
    """The outcome of one flight."""

    op_id: str
    system_id: int
    status: str = "pending"
    reason: str = ""
    steps_total: int = 0
    steps_in_cell: int = 0
    max_schedule_error_s: float = 0.0
    min_cell_margin_m: float = math.inf  # closest approach to the reserved cell's edge at a step (< 0: outside)
    speed_commands: int = 0  # AUTO: DO_CHANGE_SPEED sent by the outer loop
    speed_rejected: int = 0  # ... of which refused or unanswered
    speed_cmd_m_s: float = math.nan  # the latest speed asked of the vehicle (GUIDED ‖ṗ‖, AUTO DO_CHANGE_SPEED)
    track: list[tuple[float, float, float]] = field(default_factory=list)  # (plan t, east m, north m)
    zeta: list[tuple[float, float]] = field(default_factory=list)  # (plan t, ζ)

    @property
    def conformance(self) -> float:
        return self.steps_in_cell / self.steps_total if self.steps_total else 1.0

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.op_id, "system_id": self.system_id, "status": self.status, "reason": self.reason,
                "steps": self.steps_total, "steps_in_cell": self.steps_in_cell, "conformance": self.conformance,
                "max_schedule_error_s": self.max_schedule_error_s,
                "min_cell_margin_m": self.min_cell_margin_m if self.steps_total else None,
                "speed_commands": self.speed_commands, "speed_rejected": self.speed_rejected}


@dataclass
class _AutoSpeed:
    """Per-vehicle state of the AUTO speed loop."""

    nav: WaypointNav = field(default_factory=WaypointNav)
    speed_items: dict[int, float] = field(default_factory=dict)  # mission seq -> its DO_CHANGE_SPEED m/s
    switched: bool = False  # AUTO requested
    in_force_m_s: float | None = None  # the speed override the vehicle flies (ours or the mission's)
    last_sent_t: float = -math.inf  # plan time of our last DO_CHANGE_SPEED
    busy: bool = False  # one awaiting its ack
    reached: int = 0  # MISSION_ITEM_REACHED seen so far


class FleetExecutor:
    """Fly ``flights`` together (see the module notes).

    Parameters
    ----------
    grid : Grid
        The plans' grid (its origin ties cells to WGS84).
    flights : sequence of Flight
    params : ControllerParams
    adjacency : (n, n) bool array-like
        Neighbour sets N_i (``mission.timecritical.neighbour_matrix``).
    options : FlightOptions
    on_event : callable(ExecutorEvent), optional
    red : (n_steps, nx, ny) bool array-like, optional
        Red cells; AUTO missions check their legs and corner cuts against them (``build_mission``).
    """

    def __init__(self, grid: Grid, flights: Sequence[Flight], params: ControllerParams, adjacency: Any,
                 options: FlightOptions | None = None, *,
                 on_event: Callable[[ExecutorEvent], None] | None = None, red: Any = None) -> None:
        if not flights:
            raise ValueError("no flights to fly")
        self.grid = grid
        self.flights = list(flights)
        self.options = options or FlightOptions()
        self.controller = TimeCriticalController(TrajectoryBundle([f.trajectory for f in flights]), adjacency, params)
        self.on_event = on_event
        self.reports = [FlightReport(f.op_id, f.session.system_id) for f in flights]
        self.events: list[ExecutorEvent] = []
        self._anchor_t = 0.0
        self._anchor_boot: list[float] = []
        self._next_step = [0] * len(flights)
        self._step_times = [grid.step_time_s(f.cells[:, 0]) for f in flights]
        self._tasks: set[asyncio.Task[Any]] = set()
        self._latest: np.ndarray | None = None  # the latest measured positions, ENU (n, 2)
        self.red = None if red is None else np.asarray(red, dtype=bool)
        n = len(self.flights)
        self.missions: list[PlannedMission | None] = [None] * n  # AUTO: what each vehicle flies
        self._auto = [_AutoSpeed() for _ in range(n)]

    # -- geometry ------------------------------------------------------------------------------
    def _enu(self, p: Position) -> np.ndarray:
        return self.grid.geodetic_to_enu([p.lat_deg, p.lon_deg, 0.0])[:2]

    def _latlon(self, enu: np.ndarray) -> tuple[float, float]:
        lla = self.grid.enu_to_geodetic([float(enu[0]), float(enu[1]), 0.0])
        return float(lla[0]), float(lla[1])

    def _emit(self, kind: EventKind, k: int, t_s: float, reason: str = "") -> None:
        event = ExecutorEvent(kind, self.flights[k].op_id, t_s, reason)
        self.events.append(event)
        if self.on_event is not None:
            self.on_event(event)

    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # -- 1. prepare ----------------------------------------------------------------------------
    async def _prepare(self, k: int) -> None:
        f, o = self.flights[k], self.options
        v = f.session
        await v.request_streams(max(o.rate_hz, 10.0))
        for name, value in o.wpnav_params:
            await v.param_set(name, value)
        if o.mode == "auto":
            await self._upload(k)
        await self._arm_in_guided(k)
        await v.takeoff(o.alt_m, timeout=o.prepare_timeout_s)
        start = f.trajectory.position([f.trajectory.start_s])[0]
        lat, lon = self._latlon(start)
        loop = asyncio.get_running_loop()
        end = loop.time() + o.prepare_timeout_s
        async for p in v.positions(timeout=5.0):
            v.send_position_target(lat, lon, o.alt_m, use_velocity=False)
            d = float(np.linalg.norm(self._enu(p) - start))
            if d < 0.5 and math.hypot(p.vn_m_s, p.ve_m_s) < 0.3:
                if self.missions[k] is not None:  # AUTO will begin at waypoint 0, the start cell
                    await v.set_mission_current(self.missions[k].first_waypoint_seq)  # type: ignore[union-attr]
                return
            if loop.time() > end:
                raise IoTimeout(f"{f.op_id}: vehicle {v.system_id} did not reach its start cell "
                                f"({d:.1f} m away after {o.prepare_timeout_s:g} s)")

    async def _arm_in_guided(self, k: int) -> None:
        """Arm in GUIDED. ArduCopter ends its boot by switching to INITIAL_MODE, undoing a mode set
        while its heartbeat still says BOOT (seen on SITL), so wait for the boot to end first, and
        set GUIDED again before every attempt: a vehicle that armed in another mode is disarmed."""
        f, o = self.flights[k], self.options
        v = f.session
        loop = asyncio.get_running_loop()
        end = loop.time() + o.prepare_timeout_s
        if v.heartbeat is None or int(v.heartbeat.system_status) in _BOOTING:
            await v.wait_message(lambda m: m.get_type() == "HEARTBEAT" and int(m.system_status) not in _BOOTING,
                                 timeout=o.prepare_timeout_s)
        while True:
            await v.set_mode("GUIDED")
            await v.arm_when_ready(timeout=max(1.0, end - loop.time()))
            if v.mode == "GUIDED":
                return
            await v.disarm()
            if loop.time() >= end:
                raise IoError(f"{f.op_id}: vehicle {v.system_id} armed in {v.mode}, not GUIDED")

    async def _upload(self, k: int) -> None:
        """AUTO: build the mission for this vehicle's own waypoint speed and radius, and upload it."""
        f, o = self.flights[k], self.options
        v = f.session
        nav = WaypointNav.from_params(await v.waypoint_params())
        end = "rtl" if o.final_action.upper() == "RTL" else "land"
        mission = build_mission(f.trajectory, self.red, alt_m=o.alt_m, nav=nav, end=end)
        await v.upload_mission(mission.wire_items())
        self.missions[k] = mission
        self._auto[k] = _AutoSpeed(nav, {seq: float(it.param2) for seq, it in enumerate(mission.wire_items())
                                         if it.command == _DO_CHANGE_SPEED})

    # -- 2.-5. fly -----------------------------------------------------------------------------
    async def run(self, *, timeout: float | None = None) -> list[FlightReport]:
        """Prepare, fly and end every flight; returns their reports (also in ``self.reports``)."""
        loop = asyncio.get_running_loop()
        try:
            await asyncio.gather(*(self._prepare(k) for k in range(len(self.flights))))
        except BaseException:
            # never leave a vehicle armed (or hovering) behind a failed preparation: LAND disarms it
            await asyncio.gather(*(self._safe(f.session.set_mode("LAND")) for f in self.flights if f.session.armed),
                                 return_exceptions=True)
            raise
        for f in self.flights:
            if f.session.position is None:
                raise IoError(f"{f.op_id}: no position from vehicle {f.session.system_id}")
        self._anchor_t = float(min(f.trajectory.start_s for f in self.flights)) - self.options.lead_s
        self._anchor_boot = [f.session.position.time_boot_s for f in self.flights]  # type: ignore[union-attr]
        queue: asyncio.Queue[tuple[int, Position | Exception]] = asyncio.Queue()

        async def feed(k: int) -> None:
            try:
                async for p in self.flights[k].session.positions(timeout=5.0):
                    queue.put_nowait((k, p))
            except (VehicleLost, IoTimeout) as exc:
                queue.put_nowait((k, exc))
            except Exception as exc:  # pragma: no cover - surfaced to the loop, never lost
                queue.put_nowait((k, exc))
                raise

        feeders = [loop.create_task(feed(k)) for k in range(len(self.flights))]
        try:
            await asyncio.wait_for(self._loop(queue), timeout)
        finally:
            for t in feeders:
                t.cancel()
            for t in feeders:
                with contextlib.suppress(asyncio.CancelledError):
                    await t
            if self._tasks:
                await asyncio.gather(*list(self._tasks), return_exceptions=True)
        return self.reports

    def _plan_time(self, k: int, p: Position) -> float:
        return self._anchor_t + (p.time_boot_s - self._anchor_boot[k])

    async def _loop(self, queue: asyncio.Queue[tuple[int, Position | Exception]]) -> None:
        n = len(self.flights)
        ctl = self.controller
        state = ctl.initial_state()
        period = 1.0 / self.options.rate_hz
        latest = self._latest = np.full((n, 2), np.nan)
        t_last: float | None = None
        started = [False] * n
        finished = [False] * n
        silent = [False] * n

        def settled(k: int) -> bool:  # a completed operation is watched until its last step time has passed
            return finished[k] and (silent[k] or self.reports[k].status != "completed"
                                    or self._next_step[k] >= len(self._step_times[k]))

        while not all(settled(k) for k in range(n)):
            k, item = await queue.get()
            if isinstance(item, Exception):
                silent[k] = True
                if not finished[k]:
                    finished[k] = True
                    state.status[k] = OpStatus.ABORTED
                    self.reports[k].status, self.reports[k].reason = "aborted", f"link lost: {item}"
                    self._emit(EventKind.ABORTED, k, t_last or self._anchor_t, f"link lost: {item}")
                continue
            t = self._plan_time(k, item)
            enu = self._enu(item)
            latest[k] = enu
            self._conformance(k, t, enu, state)
            if t_last is not None and t - t_last < period - 1e-9:
                continue
            dt = period if t_last is None else t - t_last
            t_last = t
            state, cmd = ctl.step(state, t_s=t, dt_s=dt, positions_m=latest)
            for a in cmd.aborts:
                finished[a.op] = True  # the abort action below takes the vehicle out of AUTO too
                self.reports[a.op].status, self.reports[a.op].reason = "aborted", a.reason
                self._emit(EventKind.ABORTED, a.op, t, a.reason)
                self._spawn(self._safe(self.flights[a.op].session.set_mode(self.options.abort_action.upper())))
            for i in range(n):
                if finished[i]:
                    continue
                status = OpStatus(int(cmd.status[i]))
                if status == OpStatus.ACTIVE and not started[i]:
                    started[i] = True
                    self.reports[i].status = "flying"
                    self._emit(EventKind.STARTED, i, t)
                if status in (OpStatus.ACTIVE, OpStatus.PENDING):
                    self._command(i, cmd, t)
                    self.reports[i].zeta.append((t, float(cmd.zeta_s[i])))
                    if status == OpStatus.ACTIVE:
                        self.reports[i].max_schedule_error_s = max(self.reports[i].max_schedule_error_s,
                                                                   abs(float(cmd.zeta_s[i]) - t))
                if OpStatus(int(state.status[i])) == OpStatus.DONE:
                    finished[i] = True
                    self.reports[i].status = "completed"
                    self._emit(EventKind.COMPLETED, i, t)
                    final = self.options.final_action.upper()
                    if self.missions[i] is None or final == "LOITER":  # AUTO: the mission ends with LAND/RTL
                        self._spawn(self._safe(self.flights[i].session.set_mode(final)))

    def _conformance(self, k: int, t: float, enu: np.ndarray, state: Any) -> None:
        rep = self.reports[k]
        if OpStatus(int(state.status[k])) in (OpStatus.ABORTED,):
            return
        rep.track.append((t, float(enu[0]), float(enu[1])))
        times = self._step_times[k]
        cells = self.flights[k].cells
        j = self._next_step[k]
        cell = self.grid.enu_to_cell(enu)
        while j < len(times) and t >= times[j] - 1e-9:
            rep.steps_total += 1
            rep.steps_in_cell += int(cell[0] == cells[j, 1] and cell[1] == cells[j, 2])
            half = self.grid.cell_m / 2
            off = np.abs(enu - self.grid.cell_center_enu(cells[j, 1:])[:2])
            rep.min_cell_margin_m = min(rep.min_cell_margin_m, float(half - off.max()))
            j += 1
        self._next_step[k] = j

    def _command(self, i: int, cmd: Any, t: float) -> None:
        """GUIDED: the setpoint p(ζ) with velocity p'(ζ) ζ̇ (held by the vehicle until the next one).
        AUTO: GUIDED hold at the start until ``auto_start_lead_s`` before t_i^0, then AUTO and the speed loop."""
        if self.missions[i] is not None:
            a = self._auto[i]
            if not a.switched and t >= float(self.flights[i].trajectory.start_s) - self.options.auto_start_lead_s:
                a.switched = True
                self._spawn(self._safe(self.flights[i].session.set_mode("AUTO")))
            if a.switched:
                if OpStatus(int(cmd.status[i])) == OpStatus.ACTIVE:
                    self._command_speed(i, cmd, t)
                return
        v = self.flights[i].session
        lat, lon = self._latlon(cmd.position_m[i])
        ve, vn = (float(x) for x in cmd.velocity_m_s[i])
        v.send_position_target(lat, lon, self.options.alt_m, vn_m_s=vn, ve_m_s=ve)
        self.reports[i].speed_cmd_m_s = math.hypot(ve, vn)

    def _command_speed(self, i: int, cmd: Any, t: float) -> None:
        """AUTO: DO_CHANGE_SPEED ζ̇·‖p'(ζ + look-ahead)‖, past a deadband, rate-limited, never awaited here."""
        a, v, o = self._auto[i], self.flights[i].session, self.options
        while a.reached < len(v.items_reached):  # the mission's own speed items replace our override
            seq = v.items_reached[a.reached]
            a.reached += 1
            if seq in a.speed_items:
                a.in_force_m_s = a.speed_items[seq]
        traj = self.flights[i].trajectory
        zeta = float(cmd.zeta_s[i])
        ahead = min(zeta + o.speed_lookahead_s, float(traj.end_s))
        want = float(cmd.rate[i]) * float(np.linalg.norm(traj.velocity([ahead])[0]))
        # the gap to the virtual target p(ζ) along the path, positive when the vehicle is behind it
        tangent = traj.velocity([zeta])[0]
        norm = float(np.linalg.norm(tangent))
        if norm > 1e-6 and self._latest is not None:
            want += o.speed_gain_1_s * float(tangent @ (cmd.position_m[i] - self._latest[i])) / norm
        want = min(max(want, _MIN_AUTO_SPEED_M_S), a.nav.speed_m_s)
        if a.busy or t - a.last_sent_t < o.speed_min_interval_s:
            return
        if a.in_force_m_s is not None and abs(want - a.in_force_m_s) <= o.speed_deadband_m_s:
            return
        a.busy, a.last_sent_t, a.in_force_m_s = True, t, want
        self.reports[i].speed_commands += 1
        self.reports[i].speed_cmd_m_s = want
        self._spawn(self._send_speed(i, want))

    async def _send_speed(self, i: int, speed_m_s: float) -> None:
        a, rep = self._auto[i], self.reports[i]
        try:
            await self.flights[i].session.change_speed(speed_m_s)
        except (CommandError, IoError, ConnectionError):
            rep.speed_rejected += 1
            a.in_force_m_s = None  # unknown: the next tick sends again
        finally:
            a.busy = False

    @staticmethod
    async def _safe(coro: Any) -> None:
        with contextlib.suppress(IoError, ConnectionError, TimeoutError, RuntimeError, PermissionError):
            await coro
