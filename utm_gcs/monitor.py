"""The pure part of the flight loop: clock anchoring, step conformance, the controller, the AUTO
speed law and each flight's status, with no I/O and no clock of its own.

Theory of operation
-------------------
:class:`FleetMonitor` is fed what the ground station learns and asked what to do:

- :meth:`~FleetMonitor.observe` gives it the newest position of vehicle ``k`` with the vehicle's
  own time (``time_boot_ms``) and the ground station's time ``now`` when it arrived. Positions are
  not queued: a newer one replaces an unread older one (the ground station acts on the newest
  state, never on a backlog).
- :meth:`~FleetMonitor.tick` (at any rate; the runner calls it when positions arrive) checks the
  plan steps that came due (:class:`mission.conformance.StepChecker`, the rule shared with the
  report and the robustness experiment) and, once ``1 / rate_hz`` of plan time has passed since
  the last step, steps the :class:`~mission.timecritical.TimeCriticalController` on the newest
  positions. It returns the commands (:class:`Setpoint`, :class:`ChangeSpeed`, :class:`SetMode`,
  :class:`AbortVehicle`) and events (:class:`ExecutorEvent`) for the runner to carry out. No step is
  taken while a flying vehicle's first position is missing (it is waited for, up to the link timeout).
- :meth:`~FleetMonitor.lost`, :meth:`~FleetMonitor.item_reached` and
  :meth:`~FleetMonitor.speed_done` report a lost link, a MISSION_ITEM_REACHED and the answer to a
  speed command.

The plan clock (design.md) is anchored on each vehicle's clock by :meth:`~FleetMonitor.anchor`:
``t = anchor + (time_boot − time_boot_at_anchor)``. ``now`` is used only for two things that are
about the ground station itself: the link timeout (``position_timeout_s`` of silence) and the age
of the data each step acts on, in vehicle seconds: ``(now − arrival) × time_scale`` (the vehicle's
clock has run on for that long since the position was taken; see :attr:`FleetMonitor.ages_s`).

Positions: each control step at plan time ``t`` acts on every vehicle's newest position carried
forward from the time it was taken to ``t`` by the ground velocity measured with it (at most
``carry_s``). Through a radio that delays and drops telemetry, a position is late by the link, and
used as it is it shows the vehicle behind where it is, so that (9)-(10) slow the whole fleet down.

GUIDED setpoints carry the vehicle time of the position they were computed from in their
``time_boot_ms`` field (MAVLink's purpose for it: the transport delay of the setpoint), which
lets a simulator pace itself on its ground station (vehicle-sim ``--paced``).

See :mod:`utm_gcs.io.executor` for the flight as a whole (preparation, AUTO missions, endings).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.conformance import StepChecker
from mission.grid import Grid
from mission.timecritical import ControllerParams, OpStatus, TimeCriticalController
from mission.trajectory import Trajectory, TrajectoryBundle
from utm_gcs.protocol.plan_mission import PlannedMission, WaypointNav

__all__ = ["ABORT_ACTIONS", "AbortVehicle", "ChangeSpeed", "EventKind", "ExecutorEvent", "FleetMonitor",
           "FlightOptions", "FlightReport", "MonitoredFlight", "SetMode", "Setpoint",
           "StartHover"]

_DO_CHANGE_SPEED = 178
_MIN_AUTO_SPEED_M_S = 0.2  # ArduCopter applies no horizontal speed below 0.1 m/s in AUTO (§4); keep moving


class EventKind(str, enum.Enum):
    STARTED = "started"
    COMPLETED = "completed"
    ABORTED = "aborted"


@dataclass(frozen=True)
class ExecutorEvent:
    """What the ground station tells the ANSP: an operation started, completed, or aborted (with why)."""

    kind: EventKind
    op_id: str
    t_s: float
    reason: str = ""


# What an aborted vehicle does (FlightOptions.abort_action; the executor's abort_vehicle carries it out):
# HOLD: GUIDED with a position target at its current point, held with no timeout (the default: it neither
# moves into a neighbour's cells nor descends); RTL; LAND where it is; BRAKE (holds, altitude too).
# LOITER is for a vehicle with a pilot at mid-stick: with its RC throttle at minimum (no pilot, a bare
# SITL) ArduCopter's LOITER descends at PILOT_SPEED_DN and lands where it aborted.
ABORT_ACTIONS = ("HOLD", "RTL", "LAND", "BRAKE", "LOITER")


@dataclass(frozen=True)
class FlightOptions:
    """How to fly (see the module notes of :mod:`utm_gcs.io.executor`)."""

    mode: str = "guided"
    alt_m: float = 30.0
    rate_hz: float = 10.0
    lead_s: float = 2.0
    abort_action: str = "HOLD"  # see ABORT_ACTIONS
    final_action: str = "LAND"
    position_tolerance_m: float = 1.0  # how near its start cell's centre a vehicle hovers before its flight starts
    start_settle_s: float = 2.0  # vehicle seconds that hover must last (StartHover)
    prepare_timeout_s: float = 120.0  # vehicle seconds for each preparation step (boot, arm, take-off, start cell)
    position_timeout_s: float = 5.0  # ground-station seconds without a position: the link is lost
    clock_jump_s: float = 5.0  # vehicle seconds a time_boot may differ from its expected advance (jump/reboot)
    # a position older than the control step is carried forward by its own measured velocity to the step's
    # time, for at most this many vehicle seconds (0: used as it is); see "Positions" in the module notes
    carry_s: float = 0.5
    # link fades (see the executor's module notes, "Links"): the vehicle's own GCS failsafe for the flight
    # (FS_GCS_ENABLE: LAND 5, RTL 1; NONE leaves the user's value), restored afterwards
    link_loss_action: str = "LAND"
    land_timeout_s: float = 180.0  # vehicle seconds to wait after the flight for every vehicle to land and disarm
    link_retry_s: float = 15.0  # wall seconds a silent vehicle is waited for after the flight

    # AUTO only (see the executor's module notes, "AUTO")
    auto_start_lead_s: float = 1.0
    speed_lookahead_s: float = 1.0
    speed_deadband_m_s: float = 0.15
    speed_min_interval_s: float = 0.5
    speed_gain_1_s: float = 1.0
    # set on every vehicle first (both modes), in either naming, e.g. (("WPNAV_ACCEL", 500.0), ("WPNAV_JERK", 5.0))
    wpnav_params: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in ("guided", "auto"):
            raise ValueError(f"mode must be 'guided' or 'auto', got {self.mode!r}")
        for name in ("auto_start_lead_s", "speed_lookahead_s", "speed_deadband_m_s", "speed_min_interval_s",
                     "speed_gain_1_s", "carry_s", "start_settle_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.abort_action.upper() not in ABORT_ACTIONS:
            raise ValueError(f"abort_action must be one of {', '.join(ABORT_ACTIONS)}, got {self.abort_action!r}")
        if self.final_action.upper() not in ("LAND", "RTL", "LOITER"):
            raise ValueError(f"final_action must be LAND, RTL or LOITER, got {self.final_action!r}")
        if not (self.rate_hz >= 5.0 and math.isfinite(self.rate_hz)):
            raise ValueError(
                f"rate_hz must be at least 5 (ArduPilot's GUIDED needs a steady stream), got {self.rate_hz}"
            )
        if not self.alt_m > 0:
            raise ValueError(f"alt_m must be positive, got {self.alt_m}")
        if not self.position_timeout_s > 0:
            raise ValueError(f"position_timeout_s must be positive, got {self.position_timeout_s}")
        if self.link_loss_action.upper() not in ("LAND", "RTL", "NONE"):
            raise ValueError(f"link_loss_action must be LAND, RTL or NONE, got {self.link_loss_action!r}")
        for name in ("land_timeout_s", "link_retry_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not (self.clock_jump_s > 0 and math.isfinite(self.clock_jump_s)):
            raise ValueError(f"clock_jump_s must be a finite number > 0, got {self.clock_jump_s}")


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
    landed: bool | None = None  # seen on the ground and disarmed after the flight (None: not known)
    link_fades: int = 0  # times its link went silent (and was kept trying) during the flight
    command_failures: list[str] = field(default_factory=list)  # abort action, LAND, ... that failed, and why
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
                "speed_commands": self.speed_commands, "speed_rejected": self.speed_rejected,
                "landed": self.landed, "link_fades": self.link_fades, "command_failures": self.command_failures}


@dataclass(frozen=True)
class MonitoredFlight:
    """One operation as the monitor sees it: plan rows ``[step, i, j]``, trajectory, and in AUTO its
    uploaded mission and the vehicle's waypoint navigation parameters."""

    op_id: str
    system_id: int
    cells: np.ndarray
    trajectory: Trajectory
    mission: PlannedMission | None = None
    nav: WaypointNav | None = None


@dataclass(frozen=True)
class Setpoint:
    """GUIDED: SET_POSITION_TARGET_GLOBAL_INT for vehicle ``k`` (position and velocity)."""

    k: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    vn_m_s: float
    ve_m_s: float
    time_boot_ms: int  # the vehicle time of the position it was computed from


@dataclass(frozen=True)
class ChangeSpeed:
    """AUTO: MAV_CMD_DO_CHANGE_SPEED for vehicle ``k``; answer with :meth:`FleetMonitor.speed_done`."""

    k: int
    speed_m_s: float


@dataclass(frozen=True)
class SetMode:
    """A mode change of vehicle ``k`` (final action, the switch to AUTO)."""

    k: int
    mode: str


@dataclass(frozen=True)
class AbortVehicle:
    """Take vehicle ``k`` out of its flight with the abort action (``FlightOptions.abort_action``)."""

    k: int


Output = Setpoint | ChangeSpeed | SetMode | AbortVehicle | ExecutorEvent


@dataclass
class StartHover:
    """Whether a vehicle hovers at its start cell, settled: within ``tolerance_m`` of the cell centre
    horizontally and of the flight altitude vertically, slower than ``speed_m_s`` both ways, for
    ``settle_s`` of its own time without a break (``time_boot_s`` of the positions it is fed).

    One sample is not enough (seen on ArduCopter SITL, issue 19): the last vehicle to arrive was taken
    as ready while it came back from a 0.9 m overshoot at 0.2 m/s (then 1 m/s), or still climbing at
    1.2 m/s 1.3 m below its altitude; AUTO began 1 s later, waypoint 0 completed 2.5 s instead of 0.5 s
    after, and that vehicle missed its first plan step.

    >>> h = StartHover(tolerance_m=1.0, settle_s=2.0)
    >>> h.feed(10.0, 0.2, 0.1, 0.0, 0.1), h.feed(11.0, 0.3, 0.1, 0.0, 0.1), h.feed(12.0, 0.2, 0.0, 0.0, 0.0)
    (False, False, True)
    """

    tolerance_m: float
    settle_s: float
    speed_m_s: float = 0.3
    _since: float | None = None

    def feed(self, time_boot_s: float, distance_m: float, speed_xy_m_s: float, climb_m_s: float,
             alt_error_m: float) -> bool:
        """One position: ``distance_m`` from the cell centre, ``speed_xy_m_s`` and ``climb_m_s`` (either
        sign) its speeds, ``alt_error_m`` its height off the flight altitude. True once settled."""
        still = (distance_m < self.tolerance_m and abs(alt_error_m) < self.tolerance_m
                 and speed_xy_m_s < self.speed_m_s and abs(climb_m_s) < self.speed_m_s)
        if not still:
            self._since = None
            return False
        if self._since is None or time_boot_s < self._since:  # a reboot starts it again
            self._since = time_boot_s
        return time_boot_s - self._since >= self.settle_s


@dataclass
class _AutoSpeed:
    """Per-vehicle state of the AUTO speed loop."""

    nav: WaypointNav
    speed_items: dict[int, float]  # mission seq -> its DO_CHANGE_SPEED m/s
    switched: bool = False  # AUTO requested
    in_force_m_s: float | None = None  # the speed override the vehicle flies (ours or the mission's)
    last_sent_t: float = -math.inf  # plan time of our last DO_CHANGE_SPEED
    busy: bool = False  # one awaiting its ack


class FleetMonitor:
    """The flight loop's decisions for ``flights`` (module notes).

    Parameters
    ----------
    grid : Grid
    flights : sequence of MonitoredFlight
    params : ControllerParams
    adjacency : (n, n) bool array-like
        Neighbour sets N_i (``mission.timecritical.neighbour_matrix``).
    options : FlightOptions
    """

    def __init__(self, grid: Grid, flights: Sequence[MonitoredFlight], params: ControllerParams, adjacency: Any,
                 options: FlightOptions | None = None) -> None:
        if not flights:
            raise ValueError("no flights to monitor")
        self.grid = grid
        self.flights = list(flights)
        self.options = options or FlightOptions()
        n = len(self.flights)
        self.controller = TimeCriticalController(TrajectoryBundle([f.trajectory for f in flights]),
                                                 np.asarray(adjacency, dtype=bool).reshape(n, n), params)
        self.reports = [FlightReport(f.op_id, f.system_id) for f in flights]
        self.ages_s: list[float] = []  # vehicle seconds between each position used by a step and that step
        self._state = self.controller.initial_state()
        self._checkers = [StepChecker(grid, f.cells) for f in flights]
        self._anchor_t = 0.0
        self._anchor_boot: np.ndarray | None = None
        self._boot = np.full(n, np.nan)  # vehicle time of the newest position
        self._rx = np.full(n, np.nan)  # when it arrived (ground-station time)
        self._pending: list[tuple[int, float, float, float, float, float]] = []  # (k, plan t, lat, lon, ve, vn)
        self._enu = np.full((n, 2), np.nan)
        self._enu_t = np.full(n, np.nan)  # plan time of each newest position
        self._vel = np.zeros((n, 2))  # its measured velocity, east and north
        self._carried = self._enu  # the positions the latest control step used (_positions_at)
        self._t_last: float | None = None
        self._started = [False] * n
        self._finished = [False] * n
        self._silent = [False] * n
        self._last_heard = np.full(n, np.nan)
        self._lost: dict[int, str] = {}
        self._clock_bad: dict[int, str] = {}  # k -> why its clock is no longer trusted (a jump, a reboot)
        self._mode_left: dict[int, str] = {}  # k -> why its vehicle is no longer in GUIDED/AUTO
        self._ref = np.full((n, 2), np.nan)  # per vehicle: (time_boot, arrival) of its newest good position
        self._scale = 1.0  # vehicle seconds per ground-station second (the latest tick's)
        self._auto = [None if f.mission is None else
                      _AutoSpeed(f.nav or WaypointNav(),
                                 {seq: float(it.param2) for seq, it in enumerate(f.mission.wire_items())
                                  if it.command == _DO_CHANGE_SPEED})
                      for f in flights]
        self._out: list[Output] = []

    # -- inputs ----------------------------------------------------------------------------------
    def anchor(self, boot_s: Sequence[float], now_s: float, *, time_scale: float = 1.0) -> None:
        """Start the plan clock: at this instant vehicle ``k``'s clock reads ``boot_s[k]`` and the plan
        clock ``min(t_i^0) − lead_s``; ``time_scale`` is the vehicles' seconds per second of ``now_s``."""
        self._anchor_t = float(min(f.trajectory.start_s for f in self.flights)) - self.options.lead_s
        self._anchor_boot = np.asarray(boot_s, dtype=np.float64).reshape(len(self.flights))
        self._last_heard[:] = now_s
        self._ref[:, 0], self._ref[:, 1] = self._anchor_boot, now_s
        self._scale = float(time_scale)

    def plan_time(self, k: int, time_boot_s: float) -> float:
        """The plan clock reading of vehicle ``k``'s time ``time_boot_s``."""
        if self._anchor_boot is None:
            raise RuntimeError("anchor() the plan clock first")
        return self._anchor_t + (float(time_boot_s) - float(self._anchor_boot[k]))

    def observe(self, k: int, time_boot_s: float, lat_deg: float, lon_deg: float, now_s: float, *,
                ve_m_s: float = 0.0, vn_m_s: float = 0.0) -> None:
        """The newest position of vehicle ``k`` (an older unread one is replaced), with the ground velocity
        measured with it (``ve_m_s`` east, ``vn_m_s`` north: GLOBAL_POSITION_INT's vy, vx).

        Each vehicle's clock is its own: a ``time_boot_s`` more than ``clock_jump_s`` behind its newest
        (a reboot) or ahead of where that clock should be by now (its rate × the ground station's
        elapsed time, with 50 % slack, plus ``clock_jump_s``: a jump or a spoof) is not used; that
        vehicle's operation is aborted with the reason and nobody else's clock moves."""
        if k in self._clock_bad:
            return
        ref_boot, ref_rx = self._ref[k]
        ahead = time_boot_s - ref_boot
        jump = self.options.clock_jump_s
        if ahead < -jump or ahead > 1.5 * max(0.0, now_s - ref_rx) * self._scale + jump:
            what = "went back (a reboot?)" if ahead < 0 else "jumped ahead"
            self._clock_bad[k] = (f"system {self.flights[k].system_id}: clock {what} from time_boot "
                                  f"{ref_boot:.3f} s to {time_boot_s:.3f} s")
            return
        if not math.isnan(self._boot[k]) and time_boot_s < self._boot[k]:
            return  # reordered on the link: older than what we have
        self._ref[k] = time_boot_s, now_s
        self._boot[k] = time_boot_s
        self._rx[k] = now_s
        self._last_heard[k] = now_s
        self._pending.append((k, self.plan_time(k, time_boot_s), float(lat_deg), float(lon_deg), float(ve_m_s),
                              float(vn_m_s)))

    def lost(self, k: int, reason: str) -> None:
        """The link to vehicle ``k`` is gone (``reason`` names why); it is aborted at the next tick."""
        self._lost.setdefault(k, reason)

    def mode(self, k: int, mode: str | None, why: str = "") -> None:
        """The flight mode vehicle ``k``'s HEARTBEAT shows. A flight not yet ended whose vehicle left
        GUIDED/AUTO (its own failsafe after a link fade, a pilot) is aborted at the next tick, without
        a mode change of ours: the vehicle (or its pilot) is already acting. ``why``: its explanation."""
        if mode is not None and mode not in ("GUIDED", "AUTO") and not self._finished[k]:
            reason = f"system {self.flights[k].system_id} left GUIDED/AUTO for {mode}"
            self._mode_left.setdefault(k, f"{reason} ({why})" if why else reason)

    def item_reached(self, k: int, seq: int) -> None:
        """AUTO: MISSION_ITEM_REACHED ``seq``: the mission's own speed item, if it is one, is in force."""
        a = self._auto[k]
        if a is not None and seq in a.speed_items:
            a.in_force_m_s = a.speed_items[seq]

    def speed_done(self, k: int, accepted: bool) -> None:
        """AUTO: the answer to the last :class:`ChangeSpeed` of vehicle ``k``."""
        a = self._auto[k]
        if a is None:
            return
        a.busy = False
        if not accepted:
            self.reports[k].speed_rejected += 1
            a.in_force_m_s = None  # unknown: the next tick sends again

    # -- state -----------------------------------------------------------------------------------
    @property
    def plan_now_s(self) -> float | None:
        """The plan time of the newest position of any vehicle (None before the first)."""
        if self._anchor_boot is None or np.all(np.isnan(self._boot)):
            return None
        return float(np.nanmax(self._anchor_t + (self._boot - self._anchor_boot)))

    def _settled(self, k: int) -> bool:  # a completed operation is watched until its last step time has passed
        return self._finished[k] and (self._silent[k] or self.reports[k].status != "completed"
                                      or self._checkers[k].done)

    @property
    def done(self) -> bool:
        """Every flight has ended (and a completed one has had all its steps checked)."""
        return all(self._settled(k) for k in range(len(self.flights)))

    # -- the step --------------------------------------------------------------------------------
    def tick(self, now_s: float, *, time_scale: float = 1.0) -> list[Output]:
        """Check the steps that came due and, when a control period of plan time has passed, step the
        controller; returns what to do, in order."""
        if self._anchor_boot is None:
            raise RuntimeError("anchor() the plan clock first")
        out = self._out = []
        self._scale = float(time_scale)
        self._links(now_s)
        self._clocks()
        t = self.plan_now_s
        period = 1.0 / self.options.rate_hz
        step = t is not None and (self._t_last is None or t - self._t_last >= period - 1e-9)
        if step or any(pt >= self._checkers[k].next_time_s - 1e-9 for k, pt, *_ in self._pending):
            self._convert()
        if not step:
            return out
        if any(not self._finished[k] and not np.all(np.isfinite(self._enu[k])) for k in range(len(self.flights))):
            return out  # a vehicle whose first position has not arrived: wait for it (or for its link timeout)
        assert t is not None
        dt = period if self._t_last is None else t - self._t_last
        self._t_last = t
        self._step(t, dt, now_s, time_scale)
        return out

    def _convert(self) -> None:
        """The pending positions in local ENU (one vectorised conversion), into tracks and step checks."""
        rows, self._pending = self._pending, []
        if not rows:
            return
        lla = np.array([(lat, lon, 0.0) for _, _, lat, lon, _, _ in rows])
        enu = self.grid.geodetic_to_enu(lla)[:, :2]
        for (k, t, _, _, ve, vn), e in zip(rows, enu):
            self._enu[k], self._enu_t[k], self._vel[k] = e, t, (ve, vn)
            self._check(k, t, e)

    def _positions_at(self, t: float) -> NDArray[np.float64]:
        """Every vehicle's newest position carried forward to plan time ``t`` by its measured velocity (at
        most ``carry_s``): a position taken before the step, late by the link, is where the vehicle *was*."""
        age = np.clip(np.nan_to_num(t - self._enu_t, nan=0.0), 0.0, self.options.carry_s)
        return self._enu + self._vel * age[:, None]

    def _links(self, now_s: float) -> None:
        timeout = self.options.position_timeout_s
        for k in range(len(self.flights)):
            if self._silent[k]:
                continue
            reason = self._lost.get(k)
            if reason is None and now_s - self._last_heard[k] > timeout:
                reason = f"system {self.flights[k].system_id}: no position within {timeout:g} s"
            if reason is None:
                continue
            self._silent[k] = True
            if not self._finished[k]:
                self._abort(k, f"link lost: {reason}", act=False)

    def _clocks(self) -> None:
        """Abort the operation of a vehicle whose clock jumped (it is flying and reachable: it takes the
        abort action) or that left GUIDED/AUTO on its own (no mode change of ours); the others fly on."""
        for bad, act in ((self._clock_bad, True), (self._mode_left, False)):
            for k, reason in bad.items():
                if not self._finished[k]:
                    self._abort(k, reason, act=act)

    def _abort(self, k: int, reason: str, *, act: bool, t_s: float | None = None) -> None:
        """End operation ``k`` as aborted for ``reason`` at plan time ``t_s`` (default now), reported as
        an event; with ``act`` the vehicle takes the abort action (:class:`AbortVehicle`)."""
        self._finished[k] = True
        self._state.status[k] = OpStatus.ABORTED
        rep = self.reports[k]
        rep.status, rep.reason = "aborted", reason
        if t_s is None:
            t_s = self._anchor_t if self.plan_now_s is None else self.plan_now_s
        self._out.append(ExecutorEvent(EventKind.ABORTED, self.flights[k].op_id, t_s, reason))
        if act:
            self._out.append(AbortVehicle(k))

    def _check(self, k: int, t: float, enu: np.ndarray) -> None:
        if OpStatus(int(self._state.status[k])) == OpStatus.ABORTED or self._silent[k]:
            return
        rep = self.reports[k]
        rep.track.append((t, float(enu[0]), float(enu[1])))
        c = self._checkers[k]
        if c.feed(t, enu):
            rep.steps_total, rep.steps_in_cell, rep.min_cell_margin_m = c.checked, c.inside, c.min_margin_m

    def _step(self, t: float, dt: float, now_s: float, time_scale: float) -> None:
        n = len(self.flights)
        o = self.options
        self._carried = positions = self._positions_at(t)
        self._state, cmd = self.controller.step(self._state, t_s=t, control_dt_s=dt, positions_m=positions)
        for a in cmd.aborts:  # the controller set their status; the abort action takes them out of AUTO too
            rep = self.reports[a.op]
            rep.max_schedule_error_s = max(rep.max_schedule_error_s, abs(a.zeta_s - a.t_s))
            rep.zeta.append((a.t_s, a.zeta_s))  # where it happened, for the schedule figure
            self._abort(a.op, a.reason, act=True, t_s=t)
        guided: list[int] = []
        for i in range(n):
            if self._finished[i]:
                continue
            status = OpStatus(int(cmd.status[i]))
            rep = self.reports[i]
            if status == OpStatus.ACTIVE and not self._started[i]:
                self._started[i] = True
                rep.status = "flying"
                self._out.append(ExecutorEvent(EventKind.STARTED, self.flights[i].op_id, t))
            if status in (OpStatus.ACTIVE, OpStatus.PENDING):
                if self._auto_command(i, cmd, t):
                    guided.append(i)
                rep.zeta.append((t, float(cmd.zeta_s[i])))
                self.ages_s.append(max(0.0, (now_s - float(self._rx[i])) * time_scale))
                if status == OpStatus.ACTIVE:
                    rep.max_schedule_error_s = max(rep.max_schedule_error_s, abs(float(cmd.zeta_s[i]) - t))
            if OpStatus(int(self._state.status[i])) == OpStatus.DONE:
                self._finished[i] = True
                rep.status = "completed"
                self._out.append(ExecutorEvent(EventKind.COMPLETED, self.flights[i].op_id, t))
                final = o.final_action.upper()
                if self.flights[i].mission is None or final == "LOITER":  # AUTO: the mission ends with LAND/RTL
                    self._out.append(SetMode(i, final))
        if guided:
            idx = np.asarray(guided)
            en = cmd.position_m[idx]
            lla = self.grid.enu_to_geodetic(np.column_stack([en, np.zeros(len(idx))]))
            for row, i in enumerate(guided):
                ve, vn = (float(x) for x in cmd.velocity_m_s[i])
                self._out.append(Setpoint(i, float(lla[row, 0]), float(lla[row, 1]), o.alt_m, vn, ve,
                                          int(round(float(self._boot[i]) * 1e3))))
                self.reports[i].speed_cmd_m_s = math.hypot(ve, vn)

    def _auto_command(self, i: int, cmd: Any, t: float) -> bool:
        """AUTO: GUIDED hold at the start until ``auto_start_lead_s`` before t_i^0, then AUTO and the
        speed loop. True when vehicle ``i`` takes a GUIDED setpoint this step."""
        a = self._auto[i]
        if a is None:
            return True
        if not a.switched and t >= float(self.flights[i].trajectory.start_s) - self.options.auto_start_lead_s:
            a.switched = True
            self._out.append(SetMode(i, "AUTO"))
        if not a.switched:
            return True
        if OpStatus(int(cmd.status[i])) == OpStatus.ACTIVE:
            self._command_speed(i, a, cmd, t)
        return False

    def _command_speed(self, i: int, a: _AutoSpeed, cmd: Any, t: float) -> None:
        """AUTO: DO_CHANGE_SPEED ζ̇·‖p'(ζ + look-ahead)‖ + k·(along-track gap), past a deadband, rate-limited."""
        o = self.options
        traj = self.flights[i].trajectory
        zeta = float(cmd.zeta_s[i])
        ahead = min(zeta + o.speed_lookahead_s, float(traj.end_s))
        want = float(cmd.rate[i]) * float(np.linalg.norm(traj.velocity([ahead])[0]))
        # the gap to the virtual target p(ζ) along the path, positive when the vehicle is behind it
        tangent = traj.velocity([zeta])[0]
        norm = float(np.linalg.norm(tangent))
        here = self._carried[i]
        if norm > 1e-6 and np.all(np.isfinite(here)):
            want += o.speed_gain_1_s * float(tangent @ (cmd.position_m[i] - here)) / norm
        want = min(max(want, _MIN_AUTO_SPEED_M_S), a.nav.speed_m_s)
        if a.busy or t - a.last_sent_t < o.speed_min_interval_s:
            return
        if a.in_force_m_s is not None and abs(want - a.in_force_m_s) <= o.speed_deadband_m_s:
            return
        a.busy, a.last_sent_t, a.in_force_m_s = True, t, want
        self.reports[i].speed_commands += 1
        self.reports[i].speed_cmd_m_s = want
        self._out.append(ChangeSpeed(i, want))
