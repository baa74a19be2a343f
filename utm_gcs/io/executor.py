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
   telemetry (the decisions are the pure :class:`~utm_gcs.monitor.FleetMonitor`'s; this module
   only paces it: it wakes when a position arrives, hands the monitor the *newest* position of
   each vehicle, never a queue of old ones, and carries out what the monitor returns): the
   :class:`~mission.timecritical.TimeCriticalController` steps every operation with the measured positions
   (the neighbour term couples them), and the ground station sends ``SET_POSITION_TARGET_GLOBAL_INT`` with
   ``p(ζ)`` and ``p'(ζ) ζ̇`` (GUIDED), or corrects the mission's speed with ``DO_CHANGE_SPEED`` (AUTO, below).
4. **Conformance**: at every plan step t_j of an operation, the first position at or after t_j
   is checked against the reserved cell x_j (:mod:`mission.conformance`, the rule the report and
   the robustness experiment share).
   A completed operation is watched until its last step time has passed, so every step counts.
5. **Endings**: an operation whose ζ reaches its end is *completed* (the vehicle then lands, or
   RTLs; in AUTO the mission's own last item, LAND or RTL, does it, and LOITER is a mode change);
   one that breaks (9) is *aborted* and takes the abort action (:meth:`FleetExecutor.abort_vehicle`,
   the one used wherever the executor aborts a flying vehicle: rule (9), Ctrl-C, the run's timeout);
   by default HOLD: GUIDED with a position target at its current point, which ArduCopter holds with no
   timeout (LOITER, the old default, lands a vehicle without a pilot: its throttle stick at minimum
   makes LOITER descend); a vehicle whose link is lost is *aborted* with that reason (after a grace,
   see "Links"); one whose clock jumps or reboots is aborted alone (:meth:`FleetMonitor.observe`).
   A vehicle that fails its preparation (no answer to a parameter read, a refused takeoff) is aborted alone, with its
   system id and the reason; the others fly. Each ending is reported
   through ``on_event`` as an :class:`ExecutorEvent`, for the ANSP (Algorithm 1 releases the reservation).

Links
-----
A ground station that flies a fleet must not leave it hovering when the radio fades:

* For the flight each vehicle's own GCS failsafe is armed: FS_GCS_ENABLE = ``link_loss_action``
  (LAND 5, default, or RTL 1; NONE leaves it), the user's value read first and restored once the
  vehicle is down. The ground station's heartbeat goes at 4 Hz of vehicle time from the
  preparation until every vehicle is down, so FS_GCS_TIMEOUT (5 s, heartbeats only) is not
  tripped by a lossy link, only by a dead one; a dead link then ends in LAND or RTL on the
  vehicle itself, not in a hover.
* A vehicle whose link goes silent is kept trying (the session recovers at its next message; the
  GCS heartbeat never stops); its operation is aborted, "link lost", only after
  ``position_timeout_s`` (5 s) without a position. A shorter fade changes nothing: the controller
  judges the operation by rule (9) when its positions come back. ``report.link_fades`` counts them.
* A vehicle that leaves GUIDED/AUTO by itself (its failsafe after a fade, a pilot) has its
  operation aborted with the mode and the vehicle's failsafe text; no mode change of ours.
* **Completed means landed.** Whatever ended the flight (its end, an error, a cancellation, the
  timeout), every vehicle is then brought down in its own task: one armed and not already landing
  (LAND, RTL, or AUTO on its mission's final LAND) is put in LAND, also one that arms late (an
  ARM whose ack was still on the way), and each is waited for (``land_timeout_s`` of vehicle time;
  a silent one for ``link_retry_s`` wall seconds) until seen disarmed: ``report.landed``. The
  abort action (a HOLD) therefore holds only while the fleet flies. ``utm-gcs fly``'s exit status
  says which ending it was (docs/architecture.md, "Exit statuses of utm-gcs fly").

AUTO
----
The mission is :func:`~utm_gcs.protocol.plan_mission.build_mission` of the trajectory, checked
against ``red``, for the vehicle's own WPNAV_SPEED and WPNAV_RADIUS (``Flight.vehicle``; read after setting
``FlightOptions.wpnav_params``, if any): straight legs between cell centres at the turns, each
leg's planned speed as a DO_CHANGE_SPEED item, LAND (or RTL) at the end. After the GUIDED
preparation, DO_SET_MISSION_CURRENT makes the speed item just before waypoint 0 (the start cell, where
the vehicle holds) the resume point (:attr:`~utm_gcs.protocol.plan_mission.PlannedMission.start_seq`);
at ``t_i^0 − auto_start_lead_s`` of plan time the loop switches to AUTO, and the mission starts at
once in the air (docs/ardupilot.md §3): entering AUTO puts WPNAV_SPEED back in force (ModeAuto::init),
the current speed item runs first (AP_Mission::resume), then waypoint 0, whose leg is a few decimetres
long, so the vehicle leaves its start cell at the planned speed. Made current at waypoint 0 instead,
the first leg's S-curve started at WPNAV_SPEED before the speed item after waypoint 0 ran, and could
not be slowed any more (SCurve::set_speed_max): on SITL the vehicle flew the first leg at 7 m/s
instead of 2 and was 19-28 m ahead of plan at step 1-2 (issue 19). The lead (1 s) pays for the jerk-limited start: from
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
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mission.grid import Grid
from mission.timecritical import ControllerParams
from mission.trajectory import Trajectory
from utm_gcs.io.connection import IoError, IoTimeout
from utm_gcs.io.errors import VehicleLost
from utm_gcs.io.session import JUDGE_S, Position, VehicleSession
from utm_gcs.monitor import (
    AbortVehicle,
    ChangeSpeed,
    EventKind,
    ExecutorEvent,
    FleetMonitor,
    FlightOptions,
    FlightReport,
    MonitoredFlight,
    Output,
    SetMode,
    Setpoint,
    StartHover,
)
from utm_gcs.protocol import CommandError
from utm_gcs.protocol.plan_mission import PlannedMission, WaypointNav, build_mission
from utm_gcs.protocol.vehicle_params import VehicleParams

__all__ = ["ExecutorEvent", "EventKind", "Flight", "FlightOptions", "FlightReport", "FleetExecutor"]


_BOOTING = (0, 1)  # MAV_STATE_UNINIT, MAV_STATE_BOOT
_FS_GCS_ENABLE = {"LAND": 5, "RTL": 1}  # ArduCopter FS_GCS_ENABLE values (failsafe.cpp / events.cpp)
_FLIGHT_HEARTBEAT_S = 0.25  # GCS heartbeat period (vehicle s), preparation to landing: FS_GCS_TIMEOUT holds at 30 %
_SETTLE_S = 2.0  # vehicle seconds after the flight before a disarmed vehicle counts as down
_IDLE_WAKE_S = 0.25  # the loop looks at the links at least this often (wall s) when no position comes


@dataclass(frozen=True)
class Flight:
    """One planned operation to fly: its plan cells ``[step, i, j]``, trajectory and vehicle."""

    op_id: str
    cells: np.ndarray
    trajectory: Trajectory
    session: VehicleSession
    vehicle: VehicleParams | None = None  # its limits as read (None: read before an AUTO upload)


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
        self.params = params
        n = len(self.flights)
        self.adjacency = np.asarray(adjacency, dtype=bool).reshape(n, n)
        self.on_event = on_event
        self.reports = [FlightReport(f.op_id, f.session.system_id) for f in flights]
        self.events: list[ExecutorEvent] = []
        self.red = None if red is None else np.asarray(red, dtype=bool)
        self.missions: list[PlannedMission | None] = [None] * n  # AUTO: what each vehicle flies
        self._navs: list[WaypointNav | None] = [None] * n
        self.monitor: FleetMonitor | None = None
        self._index: dict[str, int] = {}  # op id -> flight index
        self._tasks: set[asyncio.Task[Any]] = set()
        self._fs_saved: dict[int, float] = {}  # flight index -> the user's FS_GCS_ENABLE, restored at the end

    @property
    def ages_s(self) -> list[float]:
        """Vehicle seconds between each position the loop acted on and the moment it acted."""
        return [] if self.monitor is None else self.monitor.ages_s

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

    def _spawn(self, coro: Any, done: Callable[[BaseException | None], None] | None = None) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        if done is not None:
            task.add_done_callback(lambda t: done(None if t.cancelled() else t.exception()))

    # -- 1. prepare ----------------------------------------------------------------------------
    async def _prepare(self, k: int) -> None:
        f, o = self.flights[k], self.options
        v = f.session
        await v.request_streams(max(o.rate_hz, 10.0))
        await self._arm_gcs_failsafe(k)
        for name, value in o.wpnav_params:
            await v.param_set_translated(name, value)  # either naming, for the vehicle's
        if o.mode == "auto":
            await self._upload(k)
        await self._arm_and_take_off(k)
        start = f.trajectory.position([f.trajectory.start_s])[0]
        lat, lon = self._latlon(start)
        loop = asyncio.get_running_loop()
        # on the vehicle's own clock: a simulator slowed by a busy machine after its rate was measured
        # keeps its seconds (wall_s would convert at the old rate); bounded as if at real time
        end_boot_s: float | None = None
        wall_end = loop.time() + o.prepare_timeout_s
        # in gusts (and at 30 % loss, on a late setpoint) a hover wanders a few decimetres: 0.5 m
        # with < 0.3 m/s was not met once in 120 vehicle seconds by one vehicle 0.6 m away
        hover = StartHover(o.position_tolerance_m, o.start_settle_s)
        async for p in v.positions(timeout=5.0):
            if end_boot_s is None:
                end_boot_s = p.time_boot_s + o.prepare_timeout_s
            v.send_position_target(lat, lon, o.alt_m, use_velocity=False)
            d = float(np.linalg.norm(self._enu(p) - start))
            if hover.feed(p.time_boot_s, d, math.hypot(p.vn_m_s, p.ve_m_s), p.vd_m_s, p.relative_alt_m - o.alt_m):
                if self.missions[k] is not None:  # AUTO will begin at waypoint 0, the start cell
                    await v.set_mission_current(self.missions[k].start_seq)  # type: ignore[union-attr]
                return
            if p.time_boot_s > end_boot_s or loop.time() > wall_end:
                raise IoTimeout(f"{f.op_id}: vehicle {v.system_id} did not reach its start cell "
                                f"({d:.1f} m away after {o.prepare_timeout_s:g} s of vehicle time)")

    async def _arm_gcs_failsafe(self, k: int) -> None:
        """Arm the vehicle's own GCS failsafe for the flight: FS_GCS_ENABLE = ``link_loss_action``
        (LAND 5, RTL 1), the user's value kept for :meth:`_end` to restore."""
        action = self.options.link_loss_action.upper()
        if action == "NONE":
            return
        v = self.flights[k].session
        saved = await v.param_get("FS_GCS_ENABLE")
        self._fs_saved[k] = saved
        got = saved
        for _ in range(3):  # a PARAM_VALUE of the read, duplicated or late on the link, may answer the set
            if got == _FS_GCS_ENABLE[action]:
                return
            got = await v.param_set("FS_GCS_ENABLE", _FS_GCS_ENABLE[action])
        if got != _FS_GCS_ENABLE[action]:
            raise IoError(f"vehicle {v.system_id} kept FS_GCS_ENABLE {got:g} (asked {_FS_GCS_ENABLE[action]})")

    async def _arm_and_take_off(self, k: int) -> None:
        """Arm in GUIDED and take off, judged by what the vehicle does: a refused takeoff of a vehicle
        that disarmed meanwhile (ArduCopter's auto-disarm of a vehicle left on the ground, which a
        slow ground station on a busy machine can provoke) arms again; one refused because the vehicle
        is already climbing ("can't takeoff again" after a lost ack) is taken as done."""
        f, o = self.flights[k], self.options
        v = f.session
        loop = asyncio.get_running_loop()
        end = loop.time() + v.wall_s(o.prepare_timeout_s)
        for attempt in range(1, 4):
            await self._arm_in_guided(k)
            try:
                await v.takeoff(o.alt_m, wait=False)
            except CommandError:
                # judge by a HEARTBEAT sent after the refusal: on a lossy link the last one may be
                # seconds old and still say armed when the vehicle has auto-disarmed (DISARM_DELAY)
                with contextlib.suppress(IoError):
                    await v.wait_message(lambda m: m.get_type() == "HEARTBEAT",
                                         timeout=v.wall_s(JUDGE_S))
                climbing = v.armed and v.position is not None and v.position.relative_alt_m > 0.5
                if not climbing and (v.armed or attempt == 3 or loop.time() >= end):
                    raise
                if not climbing:
                    continue  # disarmed between the arm and the takeoff: once more
            if await v.position_within(lambda p: p.relative_alt_m >= 0.95 * o.alt_m, o.prepare_timeout_s) is None:
                raise IoTimeout(f"{f.op_id}: vehicle {v.system_id} did not climb to {0.95 * o.alt_m:g} m within "
                                f"{o.prepare_timeout_s:g} s of vehicle time")
            return

    async def _arm_in_guided(self, k: int) -> None:
        """Arm in GUIDED. ArduCopter ends its boot by switching to INITIAL_MODE, undoing a mode set
        while its heartbeat still says BOOT (seen on SITL), so wait for the boot to end first, and
        set GUIDED again before every attempt: a vehicle that armed in another mode is disarmed."""
        f, o = self.flights[k], self.options
        v = f.session
        loop = asyncio.get_running_loop()
        end = loop.time() + v.wall_s(o.prepare_timeout_s)
        if v.heartbeat is None or int(v.heartbeat.system_status) in _BOOTING:
            await v.wait_message(lambda m: m.get_type() == "HEARTBEAT" and int(m.system_status) not in _BOOTING,
                                 timeout=v.wall_s(o.prepare_timeout_s))
        while True:
            await v.set_mode("GUIDED")
            await v.arm_when_ready(timeout=max(1.0, end - loop.time()))
            if v.mode == "GUIDED":
                return
            await v.disarm()
            if loop.time() >= end:
                raise IoError(f"{f.op_id}: vehicle {v.system_id} armed in {v.mode}, not GUIDED")

    async def _upload(self, k: int) -> None:
        """AUTO: build the mission for this vehicle's own waypoint speed and radius (as read with its
        flight; read here only when the flight came without them or ``wpnav_params`` changed them), and
        upload it."""
        f, o = self.flights[k], self.options
        v = f.session
        fresh = f.vehicle is None or bool(o.wpnav_params)  # wpnav_params were just set: what was read is stale
        nav = (await v.vehicle_params() if fresh else f.vehicle).nav  # type: ignore[union-attr]
        end = "rtl" if o.final_action.upper() == "RTL" else "land"
        mission = build_mission(f.trajectory, self.red, alt_m=o.alt_m, nav=nav, end=end)
        await v.upload_mission(mission.wire_items(), timeout=o.prepare_timeout_s, attempts=8)
        self.missions[k] = mission
        self._navs[k] = nav

    # -- 2.-5. fly -----------------------------------------------------------------------------
    async def run(self, *, timeout: float | None = None) -> list[FlightReport]:
        """Prepare, fly and end every flight; returns their reports (also in ``self.reports``). Whatever
        happens (an error, a cancellation, the timeout) every vehicle is brought down at the end
        (:meth:`_end`)."""
        # the vehicles' GCS failsafe (armed in the preparation) counts heartbeats: on every link (the
        # built-in fleet of the demo has one per vehicle), the flight's faster beat
        beats = {id(r): (r, r.monitor.period_s) for r in (f.session.router for f in self.flights)}
        for r, beat in beats.values():
            if beat is not None:
                r.monitor.period_s = min(beat, _FLIGHT_HEARTBEAT_S)
        try:
            ready = await self._prepare_all()
            if ready:
                await self._fly(ready, timeout)
        finally:
            try:
                await self._end()
            finally:
                for r, beat in beats.values():
                    r.monitor.period_s = beat
        return self.reports

    async def _fly(self, ready: list[int], timeout: float | None) -> None:
        loop = asyncio.get_running_loop()
        flights = [self.flights[k] for k in ready]
        self._index = {self.flights[k].op_id: k for k in ready}
        mon = self.monitor = FleetMonitor(
            self.grid, [MonitoredFlight(f.op_id, f.session.system_id, f.cells, f.trajectory, self.missions[k],
                                        self._navs[k]) for k, f in zip(ready, flights)],
            self.params.select(ready), self.adjacency[np.ix_(ready, ready)], self.options)
        for j, k in enumerate(ready):
            mon.reports[j] = self.reports[k]  # one report object per flight, shared with the caller
        mon.anchor([f.session.position.time_boot_s for f in flights], loop.time(),  # type: ignore[union-attr]
                   time_scale=flights[0].session.router.monitor.time_scale)
        wake = asyncio.Event()
        for f in flights:
            f.session.watch_positions(wake)
        try:
            async with asyncio.timeout(timeout):
                await self._loop(mon, flights, wake)
        except (asyncio.CancelledError, TimeoutError):
            # interrupted or out of time: the vehicles still flying take the abort action, not the last setpoint
            flying = [k for k, r in zip(ready, mon.reports) if r.status in ("pending", "flying")]
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.gather(*(self._safe(
                    self.abort_vehicle(self.flights[k].session, timeout=2.0), k, "abort action") for k in flying),
                    return_exceptions=True), 3.0)
            raise
        finally:
            for f in flights:
                f.session.unwatch_positions(wake)
            if self._tasks:
                await asyncio.gather(*list(self._tasks), return_exceptions=True)

    async def _prepare_all(self) -> list[int]:
        """Prepare every vehicle at once; the indices of those ready to fly. One that fails is
        aborted alone, with its system id and the reason, and landed if it was armed."""
        results = await asyncio.gather(*(self._prepare(k) for k in range(len(self.flights))), return_exceptions=True)
        fatal = next((r for r in results if isinstance(r, BaseException) and not isinstance(r, Exception)), None)
        if fatal is not None:  # cancelled or interrupted: run() brings every vehicle down (_end)
            raise fatal
        ready = []
        for k, (f, r) in enumerate(zip(self.flights, results)):
            why = r if isinstance(r, Exception) else "no position" if f.session.position is None else None
            if why is None:
                ready.append(k)
                continue
            rep = self.reports[k]
            rep.status, rep.reason = "aborted", f"vehicle {f.session.system_id} not ready: {why}"
            self._emit(EventKind.ABORTED, k, float(f.trajectory.start_s), rep.reason)
        return ready  # the vehicles not ready are landed (if armed, or when they arm) by _end

    async def _end(self) -> None:
        """Bring every vehicle down, each in its own task, and wait (bounded) until it is seen on the
        ground and disarmed; restore the user's FS_GCS_ENABLE. Shielded from a cancellation of run()."""
        task = asyncio.ensure_future(asyncio.gather(*(self._land(k) for k in range(len(self.flights))),
                                                    return_exceptions=True))
        try:
            await asyncio.shield(task)
        except asyncio.CancelledError:
            await task  # finish bringing them down, then let the cancellation through
            raise

    async def _land(self, k: int) -> None:
        """One vehicle after the flight (see "Links" in the module notes): armed and not already coming
        down (LAND, RTL, or AUTO running its mission's final LAND) → LAND; then until it is disarmed,
        seen in a HEARTBEAT sent at least _SETTLE_S vehicle seconds after this began (a vehicle whose
        arm was still on the way is caught too). At most ``land_timeout_s`` vehicle seconds, and
        ``link_retry_s`` wall seconds of silence; ``report.landed`` says which."""
        f, o, rep = self.flights[k], self.options, self.reports[k]
        v = f.session
        loop = asyncio.get_running_loop()
        start = loop.time()
        silent_since: float | None = None
        boot0 = None if v.position is None else v.position.time_boot_s
        while True:
            now = loop.time()
            scale = v.router.monitor.time_scale
            if v.lost or v.heartbeat is None:
                silent_since = now if silent_since is None else silent_since
                if now - silent_since >= o.link_retry_s:
                    rep.landed = False
                    return
            else:
                silent_since = None
                settled = (now - start) * scale >= _SETTLE_S and (
                    boot0 is None or v.position is None or v.position.time_boot_s - boot0 >= _SETTLE_S)
                if not v.armed and settled:
                    rep.landed = True
                    break
                if v.armed and v.mode not in ("LAND", "RTL", "AUTO"):
                    await self._safe(v.set_mode("LAND", timeout=3.0), k, "LAND")
            if (now - start) * scale > o.land_timeout_s:
                rep.landed = False
                return
            with contextlib.suppress(IoError, ConnectionError):
                await v.wait_message(lambda m: m.get_type() == "HEARTBEAT", timeout=0.5)
        if k in self._fs_saved:  # on the ground and disarmed: give the user back their failsafe
            await self._safe(v.param_set("FS_GCS_ENABLE", self._fs_saved[k], timeout=5.0), k,
                             "restoring FS_GCS_ENABLE")

    async def _loop(self, mon: FleetMonitor, flights: list[Flight], wake: asyncio.Event) -> None:
        loop = asyncio.get_running_loop()
        seen = [-1] * len(flights)
        reached = [0] * len(flights)
        fading = [False] * len(flights)
        beats: list[Any] = [None] * len(flights)
        while not mon.done:
            wake.clear()
            now = loop.time()
            for j, f in enumerate(flights):
                v = f.session
                if v.position_seq != seen[j] and v.position is not None:
                    seen[j] = v.position_seq
                    p = v.position
                    mon.observe(j, p.time_boot_s, p.lat_deg, p.lon_deg, v.position_rx_s or now, ve_m_s=p.ve_m_s,
                                vn_m_s=p.vn_m_s)
                while reached[j] < len(v.items_reached):
                    mon.item_reached(j, v.items_reached[reached[j]])
                    reached[j] += 1
                if v.heartbeat is not beats[j]:
                    beats[j] = v.heartbeat
                    failsafe = ("" if v.mode in ("GUIDED", "AUTO") else
                                v.last_text("GCS Failsafe", "Failsafe", "EKF Failsafe", "Battery Failsafe") or "")
                    mon.mode(j, v.mode, failsafe)
                if v.lost and not fading[j]:  # kept trying: the monitor aborts it after position_timeout_s
                    mon.reports[j].link_fades += 1
                fading[j] = v.lost
                if v.router.closed:
                    mon.lost(j, f"system {v.system_id}: {v.lost_reason}")
            scale = flights[0].session.router.monitor.time_scale
            for out in mon.tick(now, time_scale=scale):
                self._do(out, flights)
            if mon.done:
                return
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(_IDLE_WAKE_S):
                    await wake.wait()

    def _do(self, out: Output, flights: list[Flight]) -> None:
        if isinstance(out, ExecutorEvent):
            self._emit(out.kind, self._index[out.op_id], out.t_s, out.reason)
            return
        v = flights[out.k].session
        if isinstance(out, Setpoint):
            with contextlib.suppress(IoError, ConnectionError):
                v.send_position_target(out.lat_deg, out.lon_deg, out.alt_m, vn_m_s=out.vn_m_s, ve_m_s=out.ve_m_s,
                                       time_boot_ms=out.time_boot_ms)
        elif isinstance(out, AbortVehicle):
            self._spawn(self._safe(self.abort_vehicle(v), self._index[flights[out.k].op_id], "abort action"))
        elif isinstance(out, SetMode):
            self._spawn(self._safe(v.set_mode(out.mode), self._index[flights[out.k].op_id], out.mode))
        elif isinstance(out, ChangeSpeed):
            mon, j = self.monitor, out.k
            assert mon is not None
            self._spawn(v.change_speed(out.speed_m_s), lambda exc: mon.speed_done(j, exc is None))

    async def abort_vehicle(self, v: VehicleSession, *, timeout: float = 5.0) -> None:
        """The abort action (``FlightOptions.abort_action``), wherever the executor aborts a flying vehicle.

        HOLD (the default): GUIDED, then a position target at the vehicle's current point and altitude,
        which ArduCopter holds with no timeout (docs/ardupilot.md §5), sent twice against a lost datagram;
        the vehicle stays armed and hovering there for its operator. RTL, LAND, BRAKE, LOITER: that mode.
        A vehicle whose link is lost when the abort comes gets it when it is heard again, within
        ``link_retry_s`` (wall seconds).
        """
        action = self.options.abort_action.upper()
        loop = asyncio.get_running_loop()
        end = loop.time() + max(timeout, self.options.link_retry_s)
        while True:
            try:
                await v.set_mode("GUIDED" if action == "HOLD" else action, timeout=timeout)
                break
            except VehicleLost:
                # the link faded as the abort came (seen on SITL): the abort is kept for when the vehicle
                # is heard again, for link_retry_s, instead of given up with the vehicle flying its plan
                left = end - loop.time()
                if left <= 0:
                    raise
                await v.wait_message(lambda m: m.get_type() == "HEARTBEAT", timeout=left)
        if action != "HOLD":
            return
        p = v.position
        if p is not None:
            for _ in range(2):
                v.send_position_target(p.lat_deg, p.lon_deg, p.relative_alt_m, use_velocity=False)

    async def _safe(self, coro: Any, k: int, what: str) -> None:
        """Await a command to vehicle ``k`` whose failure must not stop the others; a failure is kept in
        its report (``command_failures``), not hidden."""
        try:
            await coro
        except (IoError, ConnectionError, TimeoutError, RuntimeError, PermissionError, CommandError) as exc:
            self.reports[k].command_failures.append(f"{what}: {exc}")
