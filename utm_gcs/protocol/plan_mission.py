"""From a planned trajectory to what ArduCopter flies: an AUTO mission, or GUIDED setpoints.

Theory of operation
-------------------
**AUTO.** ArduCopter does not follow a curve; it flies straight legs between waypoints with a
jerk-limited S-curve per leg (docs/ardupilot.md §2). So the mission *samples* the Bézier
trajectory ``p(ζ)`` at times where a straight leg is a good stand-in for it:

1. **Waypoints at the trajectory's knots**: the plan's step times, where ``p(t_j)`` is the centre
   of the reserved cell ``x_j`` (half a cell from every edge), and the turns of detours.
2. **Refined where a chord is not good enough.** A leg between two samples is split at its middle
   time (another sample of ``p``) while the chord strays more than ``max_chord_error_m``
   (default ``cell_m / 4``) from the curve, or touches a cell that is red at any step the leg spans
   (touching a corner counts), up to ``max_splits`` halvings; a chord still touching red then is an
   error. On the fig1 plans the chords between cell centres stay within 2.5 m of the curve, so no
   splits happen and every waypoint is a cell centre.
3. **Pass-through waypoints, corners cut inside the cell.** Every waypoint has ``param1`` (delay)
   0, so ArduCopter blends consecutive legs (the next leg is attached because the next NAV item is
   a WAYPOINT). The blended corner lies inside the triangle spanned by the corner and the two
   blend-start points, whose midpoint is within WPNAV_RADIUS of the waypoint: the cut stays
   within ``r = WPNAV_RADIUS`` of the waypoint. We therefore require ``r < cell_m / 2`` (refused
   otherwise, naming the parameter), so a corner at a cell centre is cut inside that cell. A
   waypoint within ``r`` of a cell red around the time it is flown, or of the grid's edge (only
   split samples can be), gets a delay of 1 s instead: a stopping waypoint is not cut. ``param2`` (acceptance
   radius) carries ``r`` for autopilots that read it; Copter ignores it.
   Only the last waypoint stops (LAND/RTL follow, §2), as the trajectory arrives at rest. A plan
   that stays in one cell for several steps becomes one waypoint whose ``param1`` holds the wait
   in whole seconds (a hold forces a stop; ArduPilot counts the delay from arrival).
4. **Speeds.** Leg ``k`` (waypoint ``k`` to ``k+1``) is flown at its planned average speed
   ``|chord| / (t_{k+1} − t_k)`` with DO_CHANGE_SPEED (param1 = 1 ground speed, param2 m/s). DO
   items after NAV item ``m`` run when ``m`` *completes* (AP_Mission; checked on ArduCopter SITL
   4.7-dev: "Reached command #6", "Mission: 7 ChangeSpeed", "Mission: 8 WP"), which is when the
   vehicle begins the leg *out of* ``m``; so the speed of leg ``k`` goes right after waypoint ``k``,
   and the first one also right after the takeoff, for the approach to waypoint 0. A speed item is only written when the
   speed changes (by more than ``speed_tol_m_s``). A leg faster than the vehicle's waypoint speed
   (WPNAV_SPEED cm/s, or WP_SPD m/s on 2026 firmware) is refused with :class:`PlanSpeedError`
   naming the leg: DO_CHANGE_SPEED has no upper clamp in ArduPilot, but the plan was made for
   limits derived from WPNAV_SPEED and the vehicle's tuning is not validated beyond it.
5. **Collinear waypoints and capacity.** The mission is home (item 0, a placeholder the vehicle
   replaces) + TAKEOFF + waypoints + speed items + LAND or RTL. Waypoints on the chord of their
   neighbours (within ``collinear_tol_m``) whose two legs have the same speed are merged: that
   changes neither the path nor, in ArduCopter (collinear pass-through waypoints lose no speed),
   the timing, only the per-step MISSION_ITEM_REACHED reports (``step_seq`` is −1 for them). By
   default all of them are merged (``merge_collinear=True``; the simulator's blend still slows a
   little at a collinear waypoint, so fewer waypoints keep it closer to the schedule); with
   ``merge_collinear=False`` only as many as needed to fit ``capacity_items`` (ArduPilot's count
   includes home; SITL stores about 650). If the mission still does not fit,
   :class:`MissionCapacityError` says how many items it needs.

Open loop the vehicle's timing drifts from the plan (it accelerates from the hover with
WPNAV_JERK, slows at corners), so the outer time-critical loop corrects speed with DO_CHANGE_SPEED
at run time; the path itself is what this module fixes.

**GUIDED.** :func:`guided_setpoint` gives SET_POSITION_TARGET_GLOBAL_INT with position
``p(ζ)`` and velocity ``p'(ζ) ζ̇``: frame 6 (GLOBAL_RELATIVE_ALT_INT, altitude above home),
lat/lon × 1e7, type_mask 3520 (ignore acceleration, yaw and yaw rate: position + velocity, the
PosVelAccel sub-mode), velocity in NED (north = ENU y, east = ENU x, down = −up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mission.trajectory import Trajectory
from utm_gcs.protocol.codec import mavlink
from utm_gcs.protocol.errors import MissionBuildError, MissionCapacityError, PlanSpeedError
from utm_gcs.protocol.mission_items import MissionItem
from utm_gcs.protocol.names import deg_e7
from utm_gcs.protocol.qgc import to_qgc_plan, to_wpl

__all__ = [
    "GUIDED_POS_VEL_MASK",
    "GuidedSetpoint",
    "PlannedMission",
    "WaypointNav",
    "build_mission",
    "guided_setpoint",
]

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
SPEED_TYPE_GROUND = 1.0
# type_mask bits ignore a field: x 1, y 2, z 4, vx 8, vy 16, vz 32, ax 64, ay 128, az 256,
# force 512, yaw 1024, yaw_rate 2048. Position + velocity: ignore accel, yaw and yaw rate.
GUIDED_POS_VEL_MASK = 64 | 128 | 256 | 1024 | 2048  # 3520


# -- the vehicle's waypoint navigation ---------------------------------------------------------
@dataclass(frozen=True)
class WaypointNav:
    """The waypoint navigation parameters a mission depends on, SI units.

    Parameters
    ----------
    speed_m_s : float
        Waypoint speed (WPNAV_SPEED / 100, or WP_SPD).
    radius_m : float
        Waypoint radius (WPNAV_RADIUS / 100, or WP_RADIUS_M): the bound on corner cutting.

    speed_said : str or None
        The speed parameter as the vehicle names it, in its units ("WP_SPD 5 m/s"), for messages;
        None when not read from a vehicle.

    A vehicle's own come from its parameters through the one decoder,
    :attr:`utm_gcs.protocol.vehicle_params.VehicleParams.nav`.
    """

    speed_m_s: float = 10.0
    radius_m: float = 2.0
    speed_said: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "radius_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise MissionBuildError(f"{name} must be a positive finite number, got {value!r}")


# -- the mission --------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PlannedMission:
    """An AUTO mission built from a trajectory, with what the executor needs to follow it.

    Attributes
    ----------
    items : tuple of MissionItem
        The mission after home: TAKEOFF, waypoints with speed items, LAND or RTL. On the wire the
        item at ``seq`` is ``items[seq - 1]``; :meth:`wire_items` prepends home.
    home : MissionItem
        Item 0: the start cell's centre on the ground (frame 0); the vehicle replaces it on upload.
    waypoint_times_s : (n_wp,) float ndarray
        Plan-clock seconds at which the trajectory reaches each waypoint (ζ of the sample; a
        waypoint that holds is left ``param1`` seconds later).
    waypoint_enu_m : (n_wp, 2) float ndarray
        Waypoints, local ENU metres (east, north) from the grid origin.
    waypoint_seq : (n_wp,) int ndarray
        Mission sequence number (wire seq, home = 0) of each waypoint's NAV_WAYPOINT.
    leg_speed_m_s : (n_wp - 1,) float ndarray
        Planned speed of leg ``k`` (waypoint ``k`` to ``k+1``), the value of its DO_CHANGE_SPEED.
    step_seq : (g+1,) int ndarray
        For each plan row, the seq of the waypoint at that step's time; −1 where a collinear
        waypoint was merged away for capacity.
    alt_m : float
        Flight altitude above home, metres.
    radius_m : float
        The waypoint radius the corner-cutting guarantee assumed.
    merged : int
        Number of collinear waypoints merged.
    stops : int
        Waypoints made stopping (delay 1 s) because a corner cut there could reach red or leave the grid.
    """

    items: tuple[MissionItem, ...]
    home: MissionItem
    waypoint_times_s: NDArray[np.float64]
    waypoint_enu_m: NDArray[np.float64]
    waypoint_seq: NDArray[np.int64]
    leg_speed_m_s: NDArray[np.float64]
    step_seq: NDArray[np.int64]
    alt_m: float
    radius_m: float
    merged: int = 0
    stops: int = 0

    @property
    def count(self) -> int:
        """Items on the wire, home included (what MISSION_COUNT carries)."""
        return len(self.items) + 1

    @property
    def first_waypoint_seq(self) -> int:
        """Seq of waypoint 0 (the start cell): the plan clock starts when the vehicle leaves it."""
        return int(self.waypoint_seq[0])

    @property
    def start_seq(self) -> int:
        """Seq to make current before AUTO starts: the DO_CHANGE_SPEED items just before waypoint 0 (leg
        0's speed), else waypoint 0. Entering AUTO puts WPNAV_SPEED back in force (ModeAuto::init), and
        AP_Mission::resume runs a current DO item before its NAV item, so the planned speed is set before
        the first leg starts; made current at waypoint 0, the speed item after it comes too late (it runs
        when waypoint 0 completes, once the S-curve of leg 0 has started at WPNAV_SPEED)."""
        seq = self.first_waypoint_seq
        while seq > 1 and self.items[seq - 2].command == MAV_CMD_DO_CHANGE_SPEED:
            seq -= 1
        return seq

    def wire_items(self) -> list[MissionItem]:
        """``[home, *items]``: the list to upload (MissionUploader's ``items``)."""
        return [self.home, *self.items]

    def to_qgc_plan(self) -> dict[str, Any]:
        """The mission as a QGroundControl ``.plan`` document (``json.dump`` it)."""
        cruise = float(self.leg_speed_m_s.max()) if self.leg_speed_m_s.size else 1.0
        return to_qgc_plan(self.items, self.home, cruise_speed_m_s=cruise, hover_speed_m_s=cruise)

    def to_wpl(self) -> str:
        """The mission as ``QGC WPL 110`` text (MAVProxy ``wp load``), home first."""
        return to_wpl(self.items, self.home)


def _point_segment_distance(
    p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Distances ``(n,)`` from points ``(n, 2)`` to the closed segment a–b."""
    d = b - a
    n2 = float(d @ d)
    s = np.zeros(p.shape[0]) if n2 == 0.0 else np.clip((p - a) @ d / n2, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * d), axis=1)


def _segment_touches_box(a: NDArray[np.float64], b: NDArray[np.float64], lo: NDArray[np.float64],
                         hi: NDArray[np.float64]) -> bool:
    """Whether the closed segment a–b meets the closed box [lo, hi] (Liang–Barsky clipping)."""
    t0, t1 = 0.0, 1.0
    d = b - a
    for axis in range(2):
        if abs(d[axis]) < 1e-12:
            if a[axis] < lo[axis] - 1e-9 or a[axis] > hi[axis] + 1e-9:
                return False
            continue
        ta, tb = (lo[axis] - a[axis]) / d[axis], (hi[axis] - a[axis]) / d[axis]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 > t1 + 1e-12:
            return False
    return True


def _chord_hits(a: NDArray[np.float64], b: NDArray[np.float64], forbidden: NDArray[np.bool_], cell_m: float,
                inflate_m: float = 0.0) -> bool:
    """Whether the segment a–b (or the disc of ``inflate_m`` about it) touches a forbidden cell or leaves the grid."""
    nx, ny = forbidden.shape
    lo_p, hi_p = np.minimum(a, b) - inflate_m, np.maximum(a, b) + inflate_m
    if lo_p[0] < 0 or lo_p[1] < 0 or hi_p[0] > nx * cell_m or hi_p[1] > ny * cell_m:
        return True
    i0, j0 = (np.floor(lo_p / cell_m).astype(int) - 1).clip(0)
    i1, j1 = np.minimum(np.floor(hi_p / cell_m).astype(int) + 1, [nx - 1, ny - 1])
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            if not forbidden[i, j]:
                continue
            lo = np.array([i, j], dtype=float) * cell_m
            if inflate_m == 0.0:
                if _segment_touches_box(a, b, lo, lo + cell_m):
                    return True
            elif _box_distance(a, lo, lo + cell_m) <= inflate_m:
                return True
    return False


def _box_distance(p: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]) -> float:
    return float(np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0)))


def _forbidden_between(red: NDArray[np.bool_] | None, traj: Trajectory, ta: float, tb: float) -> NDArray[np.bool_]:
    grid = traj.grid
    if red is None:
        return np.zeros((grid.nx, grid.ny), dtype=bool)
    k0 = int(np.clip(np.floor(grid.time_to_step(ta) + 1e-9), 0, grid.n_steps - 1))
    k1 = int(np.clip(np.ceil(grid.time_to_step(tb) - 1e-9), 0, grid.n_steps - 1))
    return np.any(red[k0 : k1 + 1], axis=0)


def _sample_times(traj: Trajectory, red: NDArray[np.bool_] | None, tol_m: float, max_splits: int) -> list[float]:
    """Sample times: the knots, with legs halved while their chord strays or touches red."""
    out = [float(traj.knots_s[0])]
    for ta, tb in zip(traj.knots_s[:-1], traj.knots_s[1:]):
        stack = [(float(ta), float(tb), 0)]
        while stack:  # depth-first, left half first, so times come out sorted
            a, b, depth = stack.pop()
            pa, pb = traj.position([a, b])
            curve = traj.position(np.linspace(a, b, 33))
            err = float(_point_segment_distance(curve, pa, pb).max())
            hits = _chord_hits(pa, pb, _forbidden_between(red, traj, a, b), traj.grid.cell_m)
            if (err > tol_m or hits) and depth < max_splits:
                mid = 0.5 * (a + b)
                stack.append((mid, b, depth + 1))
                stack.append((a, mid, depth + 1))
                continue
            if hits:
                raise MissionBuildError(
                    f"the straight leg from {np.round(pa, 2).tolist()} m to {np.round(pb, 2).tolist()} m "
                    f"(plan clock {a:.2f}-{b:.2f} s) touches a red cell even after {max_splits} halvings")
            out.append(b)
    return out


def _speed_item(speed: float) -> MissionItem:
    return MissionItem(MAV_CMD_DO_CHANGE_SPEED, frame=FRAME_MISSION, param1=SPEED_TYPE_GROUND, param2=float(speed),
                       param3=-1.0)


def build_mission(
    traj: Trajectory,
    red: ArrayLike | None = None,
    *,
    alt_m: float,
    nav: WaypointNav | None = None,
    end: str = "land",
    capacity_items: int = 650,
    max_chord_error_m: float | None = None,
    max_splits: int = 4,
    speed_tol_m_s: float = 0.01,
    collinear_tol_m: float = 0.05,
    merge_collinear: bool = True,
) -> PlannedMission:
    """The AUTO mission that flies ``traj``; see the module notes for how it is sampled.

    Parameters
    ----------
    traj : Trajectory
        From :func:`mission.trajectory.build_trajectory`; carries its grid and plan.
    red : (n_steps, nx, ny) bool array-like, optional
        Red (prohibited) cells; legs and corner cuts are checked against them when given.
    alt_m : float
        Flight altitude above home, metres (the scenario's ``alt_m``).
    nav : WaypointNav, optional
        The vehicle's waypoint speed and radius (default ArduPilot's 10 m/s, 2 m); read them with
        ``VehicleParams.nav`` (:mod:`utm_gcs.protocol.vehicle_params`).
    end : {"land", "rtl"}
        Last item: NAV_LAND at the last cell, or NAV_RETURN_TO_LAUNCH.
    capacity_items : int
        Items the vehicle stores, home included (ArduPilot's "Only N items are supported").
    max_chord_error_m : float, optional
        Largest distance a leg's chord may stray from the curve; default ``cell_m / 4``.
    max_splits : int
        How many times a leg may be halved.
    speed_tol_m_s : float
        A speed item is written when the leg speed changes by more than this.
    collinear_tol_m : float
        A waypoint this close to the chord of its neighbours is collinear.
    merge_collinear : bool
        Merge every collinear waypoint (True), or only as many as the capacity requires (False).

    Returns
    -------
    PlannedMission

    Raises
    ------
    MissionBuildError
        Bad arguments, WPNAV_RADIUS too large for the cells, a leg that touches red however it is split.
    PlanSpeedError
        A leg's planned speed is above ``nav.speed_m_s``; names the leg, its plan steps and cells.
    MissionCapacityError
        More items than ``capacity_items`` even after merging collinear waypoints.
    """
    if not isinstance(traj, Trajectory):
        raise MissionBuildError(f"traj must be a mission.trajectory.Trajectory, got {type(traj).__name__}")
    nav = nav or WaypointNav()
    grid = traj.grid
    if not (math.isfinite(alt_m) and alt_m > 0):
        raise MissionBuildError(f"alt_m must be a positive altitude above home, got {alt_m!r}")
    if end not in ("land", "rtl"):
        raise MissionBuildError(f"end must be 'land' or 'rtl', got {end!r}")
    if not (isinstance(capacity_items, int) and capacity_items >= 1):
        raise MissionBuildError(f"capacity_items must be a positive integer, got {capacity_items!r}")
    tol = grid.cell_m / 4 if max_chord_error_m is None else float(max_chord_error_m)
    if not (math.isfinite(tol) and tol > 0):
        raise MissionBuildError(f"max_chord_error_m must be positive, got {max_chord_error_m!r}")
    if nav.radius_m >= grid.cell_m / 2:
        raise MissionBuildError(
            f"the waypoint radius (WPNAV_RADIUS) of {nav.radius_m:g} m lets ArduCopter cut a corner by up to that "
            f"much, beyond the {grid.cell_m / 2:g} m from a cell centre to its edge; set WPNAV_RADIUS below "
            f"{grid.cell_m * 50:g} cm (WP_RADIUS_M below {grid.cell_m / 2:g})")
    mask = None
    if red is not None:
        mask = np.asarray(red)
        if mask.shape != grid.shape or mask.dtype != np.bool_:
            raise MissionBuildError(f"red must be a bool array of the grid's shape {grid.shape}, got "
                                    f"{mask.dtype} {mask.shape}")

    times = np.array(_sample_times(traj, mask, tol, max_splits))
    pts = traj.position(times)
    # a plan that waits in a cell: one waypoint, holding for the wait
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    idx = np.flatnonzero(keep)
    hold_s = np.zeros(idx.size)
    for n, k in enumerate(idx):
        last = idx[n + 1] - 1 if n + 1 < idx.size else times.size - 1
        hold_s[n] = times[last] - times[k]
    wp_t_arrive, wp = times[idx], pts[idx]
    wp_t_leave = wp_t_arrive + hold_s
    if wp.shape[0] < 2:
        raise MissionBuildError("the trajectory never moves: nothing to fly")
    lengths = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    speeds = lengths / (wp_t_arrive[1:] - wp_t_leave[:-1])
    fast = np.flatnonzero(speeds > nav.speed_m_s * (1 + 1e-9))
    if fast.size:
        k = int(fast[0])
        step = grid.time_to_step(np.array([wp_t_leave[k], wp_t_arrive[k + 1]]))
        cells = grid.enu_to_cell(wp[k : k + 2]).tolist()
        raise PlanSpeedError(
            f"leg {k} (plan steps {step[0]:.3g}->{step[1]:.3g}, cells {tuple(cells[0])}->{tuple(cells[1])}) needs "
            f"{speeds[k]:.3g} m/s, above the vehicle's waypoint speed {nav.speed_m_s:.3g} m/s "
            f"({nav.speed_said or f'WPNAV_SPEED {nav.speed_m_s * 100:.0f} cm/s or WP_SPD'}); raise it or replan slower",
            leg=k, speed_m_s=float(speeds[k]), limit_m_s=nav.speed_m_s)
    # A corner cut near red or the grid's edge could enter it: stop there instead (a delay of 1 s is
    # the only way to make ArduCopter stop at a waypoint; a stop does not cut the corner).
    delay_s = np.round(hold_s)
    stops = 0
    for n in range(1, wp.shape[0] - 1):
        forb = _forbidden_between(mask, traj, float(wp_t_arrive[n] - grid.dt_s), float(wp_t_leave[n] + grid.dt_s))
        if delay_s[n] == 0 and _chord_hits(wp[n], wp[n], forb, grid.cell_m, inflate_m=nav.radius_m):
            delay_s[n] = 1.0
            stops += 1

    # a target of 0 items can never be met: merge every collinear waypoint
    live, merged = _merge_collinear(wp, speeds, delay_s, collinear_tol_m, speed_tol_m_s,
                                    0 if merge_collinear else capacity_items)
    needed = _count(speeds, live, speed_tol_m_s)
    if needed > capacity_items:
        raise MissionCapacityError(
            f"the mission needs {needed} items (home included) even with {merged} collinear waypoints merged; "
            f"the vehicle stores {capacity_items}", needed=needed, capacity=capacity_items)

    items, seqs, keep_idx, leg_speed = _layout(traj, wp, speeds, delay_s, live, alt_m, nav, end, speed_tol_m_s)
    lla = grid.enu_to_geodetic(np.append(wp[0], 0.0))
    home = MissionItem.at(MAV_CMD_NAV_WAYPOINT, float(lla[0]), float(lla[1]), grid.origin_alt_m, frame=0)
    # plan rows -> waypoint seq
    seq_of_sample = np.full(times.size, -1, dtype=np.int64)
    wp_of_sample = np.cumsum(keep) - 1
    seq_by_wp = np.full(wp.shape[0], -1, dtype=np.int64)
    seq_by_wp[keep_idx] = seqs
    seq_of_sample[:] = seq_by_wp[wp_of_sample]
    row_t = traj.step_times_s
    at = np.searchsorted(times, row_t - 1e-9)
    step_seq = seq_of_sample[np.clip(at, 0, times.size - 1)]
    return PlannedMission(tuple(items), home, wp_t_arrive[keep_idx], wp[keep_idx], np.asarray(seqs, dtype=np.int64),
                          leg_speed, step_seq, float(alt_m), nav.radius_m, merged, stops)


def _count(speeds: NDArray[np.float64], live: NDArray[np.bool_], tol: float) -> int:
    """Items on the wire for the live waypoints: home, TAKEOFF, leg 0's speed for the approach,
    waypoints, speed items, LAND/RTL."""
    legs = _live_speeds(speeds, live)
    return 1 + 1 + int(len(legs) > 0) + int(live.sum()) + len(_speed_changes(legs, tol)) + 1


def _live_speeds(speeds: NDArray[np.float64], live: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Leg speeds between live waypoints; a merged waypoint's two legs had equal speeds, so the
    first one stands for the merged leg."""
    return speeds[np.flatnonzero(live)[:-1]]


def _speed_changes(leg_speeds: NDArray[np.float64], tol: float) -> list[int]:
    """Legs whose speed must be written: the first, and each that differs from the one in force."""
    out: list[int] = []
    current: float | None = None
    for k, s in enumerate(leg_speeds):
        if current is None or abs(s - current) > tol:
            out.append(k)
            current = float(s)
    return out


def _merge_collinear(wp: NDArray[np.float64], speeds: NDArray[np.float64], delay_s: NDArray[np.float64],
                     tol_m: float, speed_tol: float, capacity: int) -> tuple[NDArray[np.bool_], int]:
    """Drop interior waypoints lying on the chord of their live neighbours, with equal speeds on both
    legs and no hold, one at a time from the start, until the mission fits."""
    live = np.ones(wp.shape[0], dtype=bool)
    merged = 0
    while _count(speeds, live, speed_tol) > capacity:
        idx = np.flatnonzero(live)
        for n in range(1, idx.size - 1):
            a, k, b = idx[n - 1], idx[n], idx[n + 1]
            if (delay_s[k] == 0 and abs(speeds[a] - speeds[k]) <= speed_tol
                    and _point_segment_distance(wp[k][None], wp[a], wp[b])[0] <= tol_m):
                live[k] = False
                merged += 1
                break
        else:
            break  # nothing left to merge
    return live, merged


def _layout(traj, wp, speeds, delay_s, live, alt_m, nav, end, tol):  # type: ignore[no-untyped-def]
    grid = traj.grid
    idx = np.flatnonzero(live)
    leg_speed = _live_speeds(speeds, live)
    writes = set(_speed_changes(leg_speed, tol))
    lla = grid.enu_to_geodetic(np.concatenate([wp[idx], np.zeros((idx.size, 1))], axis=1))
    items: list[MissionItem] = [MissionItem(MAV_CMD_NAV_TAKEOFF, frame=FRAME_GLOBAL_RELATIVE_ALT_INT, z=float(alt_m))]
    seqs = []
    if len(leg_speed):  # the approach to waypoint 0 from the takeoff at leg 0's speed, not WPNAV_SPEED
        items.append(_speed_item(leg_speed[0]))
    for n in range(idx.size):
        delay = float(delay_s[idx[n]])
        items.append(MissionItem.at(MAV_CMD_NAV_WAYPOINT, float(lla[n, 0]), float(lla[n, 1]), float(alt_m),
                                    frame=FRAME_GLOBAL_RELATIVE_ALT_INT, param1=delay, param2=nav.radius_m))
        seqs.append(len(items))  # wire seq: home is 0
        # AP_Mission runs the DO items after NAV n when n completes, i.e. as leg n (n -> n+1) begins
        # (seen on SITL: with them one leg early every leg was flown at its predecessor's speed)
        if n in writes and n < len(leg_speed):
            items.append(_speed_item(leg_speed[n]))
    if end == "land":
        items.append(MissionItem.at(MAV_CMD_NAV_LAND, float(lla[-1, 0]), float(lla[-1, 1]), 0.0,
                                    frame=FRAME_GLOBAL_RELATIVE_ALT_INT))
    else:
        items.append(MissionItem(MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=FRAME_MISSION))
    return items, seqs, idx, leg_speed


# -- GUIDED -------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class GuidedSetpoint:
    """One position + velocity target, decoded units; :meth:`to_message` makes the MAVLink message.

    Attributes
    ----------
    lat_e7, lon_e7 : int
        Latitude and longitude in degrees × 1e7.
    alt_m : float
        Altitude above home (frame 6), metres, positive up.
    vn_m_s, ve_m_s, vd_m_s : float
        Velocity north, east, down (NED).
    """

    lat_e7: int
    lon_e7: int
    alt_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float = 0.0

    def to_message(self, target_system: int, target_component: int = 1, *, time_boot_ms: int = 0) -> Any:
        """SET_POSITION_TARGET_GLOBAL_INT (frame 6, type_mask :data:`GUIDED_POS_VEL_MASK`)."""
        return mavlink.MAVLink_set_position_target_global_int_message(
            int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, FRAME_GLOBAL_RELATIVE_ALT_INT,
            GUIDED_POS_VEL_MASK, self.lat_e7, self.lon_e7, self.alt_m, self.vn_m_s, self.ve_m_s, self.vd_m_s,
            0.0, 0.0, 0.0, 0.0, 0.0)


def guided_setpoint(traj: Trajectory, zeta_s: float, *, rate: float = 1.0, alt_m: float) -> GuidedSetpoint:
    """The GUIDED target at virtual time ``zeta_s``: position ``p(ζ)``, velocity ``p'(ζ)·ζ̇``.

    Parameters
    ----------
    traj : Trajectory
    zeta_s : float
        Virtual time ζ, plan-clock seconds (outside the trajectory: its end point at rest).
    rate : float
        ζ̇, dimensionless (1 on schedule); scales the velocity.
    alt_m : float
        Altitude above home, metres.

    Examples
    --------
    >>> from mission.grid import Grid
    >>> from mission.trajectory import DesignLimits, build_trajectory
    >>> g = Grid(nx=4, ny=4, n_steps=4, cell_m=10.0, dt_s=10.0, origin_lat_deg=0.0, origin_lon_deg=0.0)
    >>> t = build_trajectory([[0, 0, 0], [1, 1, 0]], g, np.zeros(g.shape, bool), limits=DesignLimits(5.0, 1.0))
    >>> sp = guided_setpoint(t, 5.0, alt_m=30.0)  # halfway east: moving east, so NED vy > 0
    >>> round(sp.ve_m_s, 3), round(sp.vn_m_s, 3), sp.vd_m_s
    (1.5, 0.0, 0.0)
    """
    if not isinstance(traj, Trajectory):
        raise MissionBuildError(f"traj must be a mission.trajectory.Trajectory, got {type(traj).__name__}")
    for name, value in (("zeta_s", zeta_s), ("rate", rate), ("alt_m", alt_m)):
        if not math.isfinite(value):
            raise MissionBuildError(f"{name} must be finite, got {value!r}")
    if rate < 0:
        raise MissionBuildError(f"rate must be >= 0 (virtual time does not run backwards), got {rate!r}")
    east, north = traj.position(zeta_s)
    ve, vn = traj.velocity(zeta_s) * rate
    lat, lon, _ = traj.grid.enu_to_geodetic(np.array([east, north, 0.0]))
    return GuidedSetpoint(deg_e7(float(lat)), deg_e7(float(lon)), float(alt_m), float(vn), float(ve), 0.0)
