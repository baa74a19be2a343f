"""From a plan (time steps × cells) to a flyable piecewise-Bézier trajectory (Section III-D).

Theory of operation
-------------------
A plan is an int array ``cells`` of shape ``(g+1, 3)`` with rows ``[step, i, j]`` and consecutive
steps. Row ``j`` is reached at plan-clock time ``t_j = epoch_s + step_j * dt_s`` (docs/architecture.md: the
schedule is absolute, ζ is in seconds of the plan). The trajectory ``p(ζ)`` is a chain of cubic
Bézier pieces on that clock:

1. **Through the cell centres at the steps.** Plan segment ``j`` (row ``j`` to row ``j+1``) is one
   cubic Hermite piece from centre ``c_j`` at ``t_j`` to ``c_{j+1}`` at ``t_{j+1}``, so
   ``p(t_j) = c_j`` exactly: at every step the vehicle is half a cell (``cell_m / 2``) from the
   edge of its reserved cell, the most margin a cell offers. ``tolerance_m`` states the margin a
   caller requires and is verified after construction.
2. **Continuous velocity.** The velocity ``v_j`` at ``c_j`` is shared by the pieces either side
   (control points of a Hermite piece of duration T: ``c_j, c_j + v_j T/3, c_{j+1} − v_{j+1} T/3,
   c_{j+1}``), zero at both ends (take-off from and arrival at a hover). By default the ``v_j``
   minimise the acceleration energy ``∫‖p''‖²``: the clamped C² cubic spline through the centres
   (one tridiagonal solve); ``tangents="catmull-rom"`` takes the local
   ``v_j = (c_{j+1} − c_{j−1}) / (t_{j+1} − t_{j−1})`` instead. ``tension`` scales either.
3. **Certified, not sampled.** Every piece is checked with the convex-hull property:
   speed ≤ max ‖hodograph control point‖ / T (after uniform subdivision, exact in the limit),
   acceleration is linear on a cubic so its maximum norm is at an end (exact), jerk constant
   (exact). Red cells: the bounding box of the control points of the piece, recursively split by
   de Casteljau, must overlap no prohibited cell; a box that still touches one after
   ``certify_depth`` halvings counts as entering it (touching a red corner is entering).
   The prohibited cells of segment ``j`` are those red at step_j *or* step_{j+1}, and
   everything outside the grid.
4. **Repair, or a clear error.** A segment that fails gets zero velocity at both its ends (a
   stop, like an ArduPilot stopping waypoint; the velocities are re-solved and all segments
   re-checked). A straight stop-to-stop segment lies on the line between the two centres, inside
   the convex hull of the plan's points. If that line still cuts red (a plan may jump over a red
   cell when l ≥ 2) the segment is re-routed through the centres of a 4-connected chain of free
   cells (Remark 3: intermediate destinations), within ``max_detour_cells`` of the two cells, with
   stops at the turns; time is shared between the legs to keep speed and acceleration lowest.
   When nothing works, :class:`~mission.errors.InfeasibleTrajectory` names the segment, its
   step, the cause and the certified value against the limit. A returned trajectory therefore
   never breaks a limit or enters red.

Limits (8) are conservative design values ``v_μ < v_max`` and ``a_μ < a_max`` derived from the
vehicle's ArduPilot parameters (:class:`~mission.vehicle.VehicleLimits` → :class:`DesignLimits`). The head-room
between them is what the time-critical controller may spend speeding a mission up
(actual speed is ``ζ̇ ‖p'(ζ)‖``). The spline is C² between stops, but acceleration may jump at
a stop or a detour turn (the chain is only guaranteed C¹), so jerk is only checked within pieces
and only when
``DesignLimits.jerk_m_s3`` is set; ArduPilot's own jerk-limited position controller smooths the
setpoints it receives.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_banded

from mission._checks import check_count, check_fields
from mission.bezier import _de_casteljau, _hodograph, _split
from mission.errors import InfeasibleTrajectory, TrajectoryError
from mission.grid import Grid
from mission.vehicle import DESIGN_FRACTION, VehicleLimits

__all__ = [
    "DesignLimits",
    "Trajectory",
    "TrajectoryBundle",
    "build_trajectory",
    "validate_plan",
]

_REL = 1e-9  # relative slack on limit comparisons (float rounding only)


# -- limits -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class DesignLimits:
    """Conservative design values ``v_μ, a_μ`` of (8) (and optionally a jerk bound), SI units.

    Build them from a vehicle with :meth:`from_vehicle`; (8) demands ``v_μ < v_max`` and
    ``a_μ < a_max`` strictly.

    Parameters
    ----------
    design_speed_m_s : float
        ``v_μ``, m/s (a vehicle's own limit is :attr:`VehicleLimits.speed_m_s`).
    design_accel_m_s2 : float
        ``a_μ``, m/s².
    jerk_m_s3 : float or None
        Jerk bound checked within pieces, m/s³; None leaves jerk unchecked.
    """

    design_speed_m_s: float
    design_accel_m_s2: float
    jerk_m_s3: float | None = None

    def __post_init__(self) -> None:
        check_fields(self, ("design_speed_m_s", "design_accel_m_s2"), TrajectoryError, positive=True)
        if self.jerk_m_s3 is not None and not (np.isfinite(self.jerk_m_s3) and self.jerk_m_s3 > 0):
            raise TrajectoryError(f"jerk_m_s3 must be None or positive finite, got {self.jerk_m_s3!r}")

    @classmethod
    def from_vehicle(
        cls,
        vehicle: VehicleLimits,
        *,
        speed_fraction: float = DESIGN_FRACTION,
        accel_fraction: float = 0.5,
        jerk_fraction: float | None = None,
    ) -> DesignLimits:
        """``v_μ = speed_fraction · v_max``, ``a_μ = accel_fraction · a_max`` of the vehicle's limits.

        The fractions must lie in ``(0, 1)``: (8) is strict. The defaults (``speed_fraction`` is
        :data:`~mission.vehicle.DESIGN_FRACTION`) leave the controller a rate head-room
        ``ζ̇ ≤ RATE_MAX = 1.25`` and keep ``a_μ ζ̇² < a_max`` at that rate.
        ``jerk_fraction=None`` leaves jerk unchecked (see the module notes).

        Examples
        --------
        >>> d = DesignLimits.from_vehicle(VehicleLimits())
        >>> d.design_speed_m_s, d.design_accel_m_s2, d.jerk_m_s3
        (8.0, 1.25, None)
        """
        for name, value in (("speed_fraction", speed_fraction), ("accel_fraction", accel_fraction)):
            if not 0.0 < value < 1.0:
                raise TrajectoryError(f"{name} must lie in (0, 1) so that (8) holds strictly, got {value!r}")
        jerk = None
        if jerk_fraction is not None:
            if not 0.0 < jerk_fraction < 1.0:
                raise TrajectoryError(f"jerk_fraction must lie in (0, 1) or be None, got {jerk_fraction!r}")
            jerk = jerk_fraction * vehicle.jerk_m_s3
        return cls(speed_fraction * vehicle.speed_m_s, accel_fraction * vehicle.accel_m_s2, jerk)


# -- plans ------------------------------------------------------------------------------------
def validate_plan(
    cells: ArrayLike, grid: Grid, red: ArrayLike | None = None, *, l_cells: float | None = None
) -> NDArray[np.int64]:
    """Check a plan against the grid and return it as an ``(g+1, 3)`` int64 array.

    Parameters
    ----------
    cells : (g+1, 3) int array-like
        Rows ``[step, i, j]``, ``g >= 1``, steps consecutive.
    grid : Grid
    red : (n_steps, nx, ny) bool array-like, optional
        Prohibited (step, cell) pairs; no row may sit on one.
    l_cells : float, optional
        Maximum distance in cells between consecutive rows (``l`` of (6)).

    Raises
    ------
    TrajectoryError
        Naming the first offending row.
    """
    raw = np.asarray(cells)
    if raw.ndim != 2 or raw.shape[1] != 3 or raw.shape[0] < 2:
        raise TrajectoryError(f"a plan must have shape (g+1, 3) with g >= 1, got {raw.shape}")
    if not np.issubdtype(raw.dtype, np.integer):
        if not (np.all(np.isfinite(raw)) and np.all(raw == np.round(raw))):
            raise TrajectoryError("plan rows must be integers [step, i, j]")
    c = raw.astype(np.int64)
    bad = np.flatnonzero(np.diff(c[:, 0]) != 1)
    if bad.size:
        raise TrajectoryError(f"plan steps must be consecutive: row {bad[0]} step {c[bad[0], 0]} -> {c[bad[0] + 1, 0]}")
    if c[0, 0] < 0 or c[-1, 0] >= grid.n_steps:
        raise TrajectoryError(f"plan steps {c[0, 0]}..{c[-1, 0]} leave the grid's 0..{grid.n_steps - 1}")
    outside = np.flatnonzero(~grid.contains_cell(c[:, 1], c[:, 2]))
    if outside.size:
        r = outside[0]
        raise TrajectoryError(f"plan row {r} cell {tuple(c[r, 1:])} lies outside the {grid.nx}x{grid.ny} grid")
    if l_cells is not None:
        hop = np.hypot(*np.diff(c[:, 1:], axis=0).T)
        far = np.flatnonzero(hop > l_cells + 1e-9)
        if far.size:
            r = far[0]
            raise TrajectoryError(f"plan rows {r}->{r + 1} move {hop[r]:.3g} cells > l = {l_cells:g}")
    if red is not None:
        mask = _validate_red(red, grid)
        hit = np.flatnonzero(mask[c[:, 0], c[:, 1], c[:, 2]])
        if hit.size:
            r = hit[0]
            raise TrajectoryError(f"plan row {r} (step {c[r, 0]}, cell {tuple(c[r, 1:])}) is a red cell")
    return c


def _validate_red(red: ArrayLike, grid: Grid) -> NDArray[np.bool_]:
    mask = np.asarray(red)
    if mask.shape != grid.shape:
        raise TrajectoryError(f"red must have the grid's shape {grid.shape}, got {mask.shape}")
    if mask.dtype != np.bool_:
        raise TrajectoryError(f"red must be a boolean array, got dtype {mask.dtype}")
    return mask


# -- the trajectory -----------------------------------------------------------------------------
def _locate(
    piece_start: NDArray[np.float64], piece_dur: NDArray[np.float64], idx: NDArray[np.int64], zeta: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Local parameter in [0, 1] and whether ζ lies strictly inside the trajectory's span."""
    s = (zeta - piece_start[idx]) / piece_dur[idx]
    inside = (s >= 0.0) & (s <= 1.0)
    return np.clip(s, 0.0, 1.0), inside


def _evaluate(
    control: NDArray[np.float64],
    piece_dur: NDArray[np.float64],
    idx: NDArray[np.int64],
    s: NDArray[np.float64],
    moving: NDArray[np.bool_],
    order: int,
) -> NDArray[np.float64]:
    c = control[idx]
    for _ in range(order):
        c = _hodograph(c)
    out = _de_casteljau(c, s)
    if order:
        out = out / piece_dur[idx][..., None] ** order * moving[..., None]
    return out


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A C¹ chain of cubic Bézier pieces on the absolute plan clock.

    Attributes
    ----------
    knots_s : (n_pieces+1,) float ndarray
        Plan-clock seconds where pieces start and end; strictly increasing.
    control_m : (n_pieces, 4, 2) float ndarray
        Control points of each piece, local ENU metres (east, north).
    segment : (n_pieces,) int ndarray
        Plan segment (row ``j`` to ``j+1``) each piece belongs to.
    cells : (g+1, 3) int ndarray
        The plan it was built from.
    grid : Grid
    speed_bound_m_s, accel_bound_m_s2, jerk_bound_m_s3 : float
        Certified upper bounds over the whole trajectory (convex-hull bounds).

    Before ``knots_s[0]`` the trajectory holds its first point and after ``knots_s[-1]`` its
    last, with zero velocity and acceleration.
    """

    knots_s: NDArray[np.float64]
    control_m: NDArray[np.float64]
    segment: NDArray[np.int64]
    cells: NDArray[np.int64]
    grid: Grid
    speed_bound_m_s: float
    accel_bound_m_s2: float
    jerk_bound_m_s3: float
    _dur: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        k, c = self.knots_s, self.control_m
        if k.ndim != 1 or c.shape != (k.size - 1, 4, 2) or self.segment.shape != (k.size - 1,):
            raise TrajectoryError(
                f"knots (shape {k.shape}), control (shape {c.shape}) and segment (shape {self.segment.shape}) disagree"
            )
        if not np.all(np.diff(k) > 0):
            raise TrajectoryError("knots_s must be strictly increasing")
        object.__setattr__(self, "_dur", np.diff(k))

    @property
    def start_s(self) -> float:
        return float(self.knots_s[0])

    @property
    def end_s(self) -> float:
        return float(self.knots_s[-1])

    @property
    def step_times_s(self) -> NDArray[np.float64]:
        """``(g+1,)`` plan-clock seconds of the plan's rows."""
        return self.grid.step_time_s(self.cells[:, 0])

    def _sample(self, zeta: ArrayLike, order: int) -> NDArray[np.float64]:
        z = np.asarray(zeta, dtype=np.float64)
        if not np.all(np.isfinite(z)):
            raise TrajectoryError("zeta contains non-finite values")
        idx = np.clip(np.searchsorted(self.knots_s, z, side="right") - 1, 0, self._dur.size - 1)
        s, inside = _locate(self.knots_s[:-1], self._dur, idx, z)
        return _evaluate(self.control_m, self._dur, idx, s, inside, order)

    def position(self, zeta: ArrayLike) -> NDArray[np.float64]:
        """Desired position ``p(ζ)``.

        Parameters
        ----------
        zeta : float array-like, any shape
            Virtual time, plan-clock seconds.

        Returns
        -------
        (*zeta.shape, 2) float ndarray
            East, north in metres from the grid origin.
        """
        return self._sample(zeta, 0)

    def velocity(self, zeta: ArrayLike) -> NDArray[np.float64]:
        """``dp/dζ`` in m/s (per second of plan clock), shape ``(*zeta.shape, 2)``."""
        return self._sample(zeta, 1)

    def acceleration(self, zeta: ArrayLike) -> NDArray[np.float64]:
        """``d²p/dζ²`` in m/s², shape ``(*zeta.shape, 2)``; one-sided (right) at knots."""
        return self._sample(zeta, 2)


class TrajectoryBundle:
    """Many trajectories evaluated together: operation ``n`` at its own virtual time ``ζ_n``.

    Parameters
    ----------
    trajectories : sequence of Trajectory
        One per operation; the order defines the operation index ``n``.

    Attributes
    ----------
    start_s, end_s : (n_ops,) float ndarray
        Plan-clock span of each trajectory.

    Examples
    --------
    >>> g = Grid(nx=5, ny=5, n_steps=10, cell_m=10.0, dt_s=10.0)
    >>> plans = [[[0, 0, 0], [1, 1, 0]], [[2, 0, 4], [3, 0, 3], [4, 0, 2]]]
    >>> red = np.zeros(g.shape, dtype=bool)
    >>> lim = DesignLimits(design_speed_m_s=5.0, design_accel_m_s2=2.0)
    >>> bundle = TrajectoryBundle([build_trajectory(p, g, red, limits=lim) for p in plans])
    >>> bundle.position([10.0, 30.0]).tolist()
    [[15.0, 5.0], [5.0, 35.0]]
    """

    def __init__(self, trajectories: tuple[Trajectory, ...] | list[Trajectory]) -> None:
        trajs = tuple(trajectories)
        if not trajs or not all(isinstance(t, Trajectory) for t in trajs):
            raise TrajectoryError("a bundle needs at least one Trajectory, and only Trajectory objects")
        self.trajectories = trajs
        self.start_s = np.array([t.start_s for t in trajs])
        self.end_s = np.array([t.end_s for t in trajs])
        lo = float(self.start_s.min())
        span = float(self.end_s.max()) - lo + 1.0
        # Operation n's knots are shifted by n·span so that one sorted array serves every operation.
        self._lo, self._span = lo, span
        self._start = np.concatenate([t.knots_s[:-1] for t in trajs])
        self._dur = np.concatenate([np.diff(t.knots_s) for t in trajs])
        self._control = np.concatenate([t.control_m for t in trajs])
        self._keys = np.concatenate([t.knots_s[:-1] - lo + n * span for n, t in enumerate(trajs)])
        self._first = np.cumsum([0] + [t.control_m.shape[0] for t in trajs])

    def __len__(self) -> int:
        return len(self.trajectories)

    def _sample(self, zeta: ArrayLike, order: int) -> NDArray[np.float64]:
        z = np.asarray(zeta, dtype=np.float64)
        if z.shape != (len(self),):
            raise TrajectoryError(f"zeta must have shape ({len(self)},), one per trajectory, got {z.shape}")
        if not np.all(np.isfinite(z)):
            raise TrajectoryError("zeta contains non-finite values")
        zc = np.clip(z, self.start_s, self.end_s)
        n = np.arange(len(self))
        idx = np.searchsorted(self._keys, zc - self._lo + n * self._span, side="right") - 1
        idx = np.clip(idx, self._first[:-1], self._first[1:] - 1)
        s, _ = _locate(self._start, self._dur, idx, zc)
        inside = (z >= self.start_s) & (z <= self.end_s)
        return _evaluate(self._control, self._dur, idx, s, inside, order)

    def position(self, zeta: ArrayLike) -> NDArray[np.float64]:
        """``(n_ops, 2)`` metres: operation ``n`` at ``ζ_n`` (``zeta`` has shape ``(n_ops,)``)."""
        return self._sample(zeta, 0)

    def velocity(self, zeta: ArrayLike) -> NDArray[np.float64]:
        """``(n_ops, 2)`` ``dp/dζ`` in m/s, operation ``n`` at ``zeta[n]``."""
        return self._sample(zeta, 1)

    def acceleration(self, zeta: ArrayLike) -> NDArray[np.float64]:
        """``(n_ops, 2)`` ``d²p/dζ²`` in m/s², operation ``n`` at ``zeta[n]``."""
        return self._sample(zeta, 2)


# -- certificates -------------------------------------------------------------------------------
def _subdivide(c: NDArray[np.float64], parts: int) -> NDArray[np.float64]:
    """``(..., n+1, d)`` → ``(..., parts, n+1, d)``: the curve cut into equal parameter ranges."""
    out = []
    rest = c
    for k in range(parts - 1):
        left, rest = _split(rest, np.asarray(1.0 / (parts - k)))
        out.append(left)
    out.append(rest)
    return np.stack(out, axis=-3)


def _piece_bounds(control: NDArray[np.float64], dur: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(n, 3)`` certified speed, acceleration and jerk bounds of cubic pieces ``(n, 4, 2)``."""
    h1 = _hodograph(control)
    speed = np.linalg.norm(_subdivide(h1, 8), axis=-1).max(axis=(-1, -2)) / dur
    h2 = _hodograph(h1)  # linear: the maximum norm is at an end, so this bound is exact
    accel = np.linalg.norm(h2, axis=-1).max(axis=-1) / dur**2
    jerk = np.linalg.norm(_hodograph(h2)[..., 0, :], axis=-1) / dur**3
    return np.stack([speed, accel, jerk], axis=-1)


def _forbidden_table(forbidden: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Summed-area table of forbidden cells padded by one ring of forbidden (outside the grid)."""
    padded = np.pad(forbidden, 1, constant_values=True).astype(np.int64)
    sat = np.zeros((padded.shape[0] + 1, padded.shape[1] + 1), dtype=np.int64)
    sat[1:, 1:] = padded.cumsum(0).cumsum(1)
    return sat


def _boxes_hit(boxes: NDArray[np.float64], sat: NDArray[np.int64], cell_m: float) -> NDArray[np.bool_]:
    """Whether closed boxes ``(n, 4)`` (xmin, ymin, xmax, ymax) touch a forbidden cell."""
    nxp, nyp = sat.shape[0] - 1, sat.shape[1] - 1  # padded grid size
    # A closed box touches cell i when i*cell <= xmax and (i+1)*cell >= xmin.
    lo = np.ceil(boxes[:, :2] / cell_m).astype(np.int64) - 1 + 1  # +1: padding offset
    hi = np.floor(boxes[:, 2:] / cell_m).astype(np.int64) + 1
    lo = np.clip(lo, 0, [nxp - 1, nyp - 1])
    hi = np.clip(hi, 0, [nxp - 1, nyp - 1])
    x0, y0, x1, y1 = lo[:, 0], lo[:, 1], hi[:, 0] + 1, hi[:, 1] + 1
    count = sat[x1, y1] - sat[x0, y1] - sat[x1, y0] + sat[x0, y0]
    return count > 0


def _clear_of_red(control: NDArray[np.float64], sat: NDArray[np.int64], cell_m: float, depth: int) -> bool:
    """Certify by the convex hull and subdivision that the curves ``(n, 4, 2)`` avoid forbidden cells."""
    pending = control
    for level in range(depth + 1):
        boxes = np.concatenate([pending.min(axis=-2), pending.max(axis=-2)], axis=-1)
        hit = _boxes_hit(boxes, sat, cell_m)
        if not hit.any():
            return True
        if level == depth:
            return False
        left, right = _split(pending[hit], np.asarray(0.5))
        pending = np.concatenate([left, right])
    return False  # pragma: no cover - loop always returns


# -- construction -------------------------------------------------------------------------------
def _hermite(
    p0: NDArray[np.float64], p1: NDArray[np.float64], v0: NDArray[np.float64], v1: NDArray[np.float64], dur: float
) -> NDArray[np.float64]:
    """``(4, 2)`` Bézier control points of the cubic Hermite piece from (p0, v0) to (p1, v1) in ``dur``."""
    return np.array([p0, p0 + v0 * dur / 3.0, p1 - v1 * dur / 3.0, p1], dtype=np.float64)


def _route(
    a: tuple[int, int], b: tuple[int, int], forbidden: NDArray[np.bool_], detour: int
) -> list[tuple[int, int]] | None:
    """Shortest 4-connected chain of free cells from ``a`` to ``b`` inside their bounding box ± ``detour``."""
    nx, ny = forbidden.shape
    i0, i1 = max(min(a[0], b[0]) - detour, 0), min(max(a[0], b[0]) + detour, nx - 1)
    j0, j1 = max(min(a[1], b[1]) - detour, 0), min(max(a[1], b[1]) + detour, ny - 1)
    prev: dict[tuple[int, int], tuple[int, int] | None] = {a: None}
    queue = deque([a])
    while queue:
        cur = queue.popleft()
        if cur == b:
            path = [cur]
            while prev[path[-1]] is not None:
                path.append(prev[path[-1]])  # type: ignore[arg-type]
            path.reverse()
            # keep only the turning points: a straight run of centres stays in its cells
            keep = [path[0]]
            for k in range(1, len(path) - 1):
                d0 = (path[k][0] - path[k - 1][0], path[k][1] - path[k - 1][1])
                d1 = (path[k + 1][0] - path[k][0], path[k + 1][1] - path[k][1])
                if d0 != d1:
                    keep.append(path[k])
            keep.append(path[-1])
            return keep
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nxt = (cur[0] + di, cur[1] + dj)
            if i0 <= nxt[0] <= i1 and j0 <= nxt[1] <= j1 and nxt not in prev and not forbidden[nxt]:
                prev[nxt] = cur
                queue.append(nxt)
    return None


def _stop_to_stop(
    points: NDArray[np.float64], t0: float, t1: float, limits: DesignLimits
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Straight legs between ``points`` (k, 2) stopping at each, over [t0, t1]: knots, controls."""
    lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
    best = None
    for weights in (lengths, np.sqrt(lengths)):  # equal peak speed, or equal peak acceleration
        share = (t1 - t0) * weights / weights.sum()
        worst = max(1.5 * lengths / share / limits.design_speed_m_s) if lengths.size else 0.0
        worst = max(worst, max(6.0 * lengths / share**2 / limits.design_accel_m_s2))
        if best is None or worst < best[0]:
            best = (worst, share)
    assert best is not None
    knots = t0 + np.concatenate([[0.0], np.cumsum(best[1])])
    knots[-1] = t1
    ctrl = np.stack([points[:-1], points[:-1], points[1:], points[1:]], axis=1)
    return knots, ctrl


def _failure(
    knots: NDArray[np.float64], ctrl: NDArray[np.float64], sat: NDArray[np.int64], cap: NDArray[np.float64],
    cell_m: float, depth: int,
) -> tuple[str, float | None, float | None]:
    """First broken guarantee of a segment's pieces: (cause, certified value, limit), or ``("", None, None)``."""
    bounds = _piece_bounds(ctrl, np.diff(knots)).max(axis=0)
    over = np.flatnonzero(bounds > cap * (1 + _REL))
    if over.size:
        k = int(over[0])
        return ("speed", "accel", "jerk")[k], float(bounds[k]), float(cap[k])
    if not _clear_of_red(ctrl, sat, cell_m, depth):
        return "red", None, None
    return "", None, None


def _infeasible(
    plan: NDArray[np.int64],
    j: int,
    cause: str,
    value: float | None,
    limit: float | None,
    *,
    detoured: bool,
    detour: int,
) -> InfeasibleTrajectory:
    a, b = tuple(plan[j, 1:].tolist()), tuple(plan[j + 1, 1:].tolist())
    where = f"segment {j} (rows {j}->{j + 1}, steps {plan[j, 0]}->{plan[j + 1, 0]}, cells {a}->{b})"
    if cause == "red":
        detail = f"crosses a red cell and no free 4-connected route within {detour} cells of detour avoids it"
    else:
        how = "on its detour around red cells" if detoured else "even with stops at both ends"
        detail = f"needs {cause} {value:.4g} > design limit {limit:.4g} (SI units) {how}"
    return InfeasibleTrajectory(f"{where} {detail}", segment=j, step=int(plan[j, 0]), cause=cause, value=value,
                                limit=limit)


def _catmull_rom(t: NDArray[np.float64], c: NDArray[np.float64], stopped: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``v_j = (c_{j+1} − c_{j−1}) / (t_{j+1} − t_{j−1})``, zero where stopped."""
    v = np.zeros_like(c)
    v[1:-1] = (c[2:] - c[:-2]) / (t[2:] - t[:-2])[:, None]
    v[stopped] = 0.0
    return v


def _spline(t: NDArray[np.float64], c: NDArray[np.float64], stopped: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Tangents minimising ``∫‖p''‖²`` over the Hermite chain with zero velocity where stopped.

    Stationarity in a free ``v_j`` is the C² condition at knot j,
    ``v_{j−1}/h_{j−1} + 2 (1/h_{j−1} + 1/h_j) v_j + v_{j+1}/h_j = 3 ((c_j − c_{j−1})/h_{j−1}² + (c_{j+1} − c_j)/h_j²)``,
    so the result is the clamped C² cubic spline between stops: one tridiagonal solve.
    """
    n = c.shape[0]
    h = np.diff(t)
    w = 1.0 / h
    ab = np.zeros((3, n))  # banded: upper, diagonal, lower
    rhs = np.zeros_like(c)
    free = ~stopped
    inner = np.flatnonzero(free[1:-1]) + 1
    ab[1] = 1.0
    ab[1, inner] = 2.0 * (w[inner - 1] + w[inner])
    ab[0, inner + 1] = np.where(free[inner + 1], w[inner], 0.0)
    ab[2, inner - 1] = np.where(free[inner - 1], w[inner - 1], 0.0)
    d = np.diff(c, axis=0) * (w**2)[:, None]
    rhs[inner] = 3.0 * (d[inner - 1] + d[inner])
    return solve_banded((1, 1), ab, rhs)


_TANGENTS = {"spline": _spline, "catmull-rom": _catmull_rom}


def build_trajectory(
    cells: ArrayLike,
    grid: Grid,
    red: ArrayLike,
    *,
    limits: DesignLimits,
    tolerance_m: float = 0.0,
    tension: float = 1.0,
    tangents: str = "spline",
    max_detour_cells: int = 2,
    certify_depth: int = 12,
) -> Trajectory:
    """Build the flyable trajectory of a plan; see the module notes for the construction.

    Parameters
    ----------
    cells : (g+1, 3) int array-like
        The plan: rows ``[step, i, j]``, consecutive steps, ``g >= 1``.
    grid : Grid
    red : (n_steps, nx, ny) bool array-like
        Prohibited (step, cell) pairs (True = red).
    limits : DesignLimits
        ``v_μ, a_μ`` (and optional jerk) of (8), SI units.
    tolerance_m : float
        Required margin, metres, between ``p(t_j)`` and the edge of cell ``x_j``; in
        ``[0, cell_m / 2]``.
    tension : float
        Scale of the velocities at the cells in ``[0, 1]``; 0 stops at every cell (every piece
        is then the straight line between two centres, inside the plan's convex hull).
    tangents : {"spline", "catmull-rom"}
        How the velocities at the cells are chosen: ``"spline"`` minimises ``∫‖p''‖²`` (the
        clamped C² cubic spline between stops, the gentlest acceleration), ``"catmull-rom"``
        uses the local central difference (C¹ only, but a change stays local).
    max_detour_cells : int
        How far beyond the two cells an intermediate route may go.
    certify_depth : int
        Subdivision depth of the red-cell certificate.

    Returns
    -------
    Trajectory

    Raises
    ------
    TrajectoryError
        Malformed plan or parameters.
    InfeasibleTrajectory
        No repair makes a segment satisfy (8) and avoid red; names the segment.

    Examples
    --------
    >>> g = Grid(nx=4, ny=4, n_steps=6, cell_m=10.0, dt_s=10.0)
    >>> red = np.zeros(g.shape, dtype=bool)
    >>> traj = build_trajectory([[0, 0, 0], [1, 1, 0], [2, 2, 1]], g, red,
    ...                         limits=DesignLimits(design_speed_m_s=5.0, design_accel_m_s2=1.0))
    >>> traj.position([0.0, 10.0, 20.0]).tolist()
    [[5.0, 5.0], [15.0, 5.0], [25.0, 15.0]]
    >>> traj.velocity([0.0, 20.0]).tolist()
    [[0.0, 0.0], [0.0, 0.0]]
    """
    plan = validate_plan(cells, grid, red)
    mask = _validate_red(red, grid)
    if not isinstance(limits, DesignLimits):
        raise TrajectoryError(f"limits must be a DesignLimits, got {type(limits).__name__}")
    if not (np.isfinite(tolerance_m) and 0.0 <= tolerance_m <= grid.cell_m / 2):
        raise TrajectoryError(f"tolerance_m must lie in [0, cell_m/2 = {grid.cell_m / 2:g}], got {tolerance_m!r}")
    if not (np.isfinite(tension) and 0.0 <= tension <= 1.0):
        raise TrajectoryError(f"tension must lie in [0, 1], got {tension!r}")
    if tangents not in _TANGENTS:
        raise TrajectoryError(f"tangents must be one of {sorted(_TANGENTS)}, got {tangents!r}")
    check_count("max_detour_cells", max_detour_cells, TrajectoryError)
    check_count("certify_depth", certify_depth, TrajectoryError)

    g = plan.shape[0] - 1
    steps = plan[:, 0]
    centre = grid.cell_center_enu(plan[:, 1:])
    t = grid.step_time_s(steps)
    jerk = np.inf if limits.jerk_m_s3 is None else limits.jerk_m_s3
    cap = np.array([limits.design_speed_m_s, limits.design_accel_m_s2, jerk])
    sats = [_forbidden_table(mask[steps[j]] | mask[steps[j + 1]]) for j in range(g)]
    stopped = np.zeros(g + 1, dtype=bool)
    stopped[[0, -1]] = True  # take off from and arrive at a hover
    detours: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}

    while True:  # each pass only adds stops or detours, so this ends after at most 2 g passes
        vel = tension * _TANGENTS[tangents](t, centre, stopped)
        pieces = [
            detours.get(j)
            or (t[j : j + 2].copy(), _hermite(centre[j], centre[j + 1], vel[j], vel[j + 1], t[j + 1] - t[j])[None])
            for j in range(g)
        ]
        failures = [(j, *_failure(*pieces[j], sats[j], cap, grid.cell_m, certify_depth)) for j in range(g)]
        failures = [f for f in failures if f[1]]
        if not failures:
            break
        for j, cause, value, limit in failures:
            if j not in detours and not (stopped[j] and stopped[j + 1]):
                stopped[j] = stopped[j + 1] = True  # first repair: stop at both ends
                continue
            if cause == "red" and j not in detours:
                blocked = mask[steps[j]] | mask[steps[j + 1]]
                chain = _route(tuple(plan[j, 1:].tolist()), tuple(plan[j + 1, 1:].tolist()), blocked, max_detour_cells)
                if chain is not None:  # second repair: intermediate destinations (Remark 3)
                    detours[j] = _stop_to_stop(grid.cell_center_enu(np.array(chain)), t[j], t[j + 1], limits)
                    continue
            # A stopped or detoured segment no longer depends on its neighbours: this is final.
            raise _infeasible(plan, j, cause, value, limit, detoured=j in detours, detour=max_detour_cells)

    knots_all = np.concatenate([pieces[0][0]] + [p[0][1:] for p in pieces[1:]])
    ctrl_all = np.concatenate([p[1] for p in pieces])
    seg = np.concatenate([np.full(p[1].shape[0], j, dtype=np.int64) for j, p in enumerate(pieces)])
    bounds = _piece_bounds(ctrl_all, np.diff(knots_all)).max(axis=0)
    traj = Trajectory(knots_all, ctrl_all, seg, plan, grid, float(bounds[0]), float(bounds[1]), float(bounds[2]))
    _check_cells_at_steps(traj, plan, grid, tolerance_m)
    return traj


def _check_cells_at_steps(traj: Trajectory, plan: NDArray[np.int64], grid: Grid, tolerance_m: float) -> None:
    at = traj.position(traj.step_times_s)
    lo = plan[:, 1:] * grid.cell_m + tolerance_m
    hi = (plan[:, 1:] + 1) * grid.cell_m - tolerance_m
    bad = np.flatnonzero(~np.all((at >= lo - 1e-9) & (at <= hi + 1e-9), axis=1))
    if bad.size:  # pragma: no cover - guaranteed by construction (p(t_j) is the centre)
        raise TrajectoryError(f"internal: row {bad[0]} position {at[bad[0]]} outside its cell by the tolerance")
