"""The time-critical controller of Section III-D: virtual time ζ, the law (10), the abort rule (9).

Theory of operation
-------------------
Each operation ``i`` has a virtual time ``ζ_i`` in plan-clock seconds (docs/architecture.md: the schedule is
absolute, ``ζ_μ(t) = t``, so ``ζ̇_μ = 1`` and ``ζ̈_μ = 0``). Its desired position is ``p_i(ζ_i)``
on its trajectory. While the operation is active the controller integrates, with step ``dt``,

    ζ̈_i = − b (ζ̇_i − 1) − c (ζ_i − t) − a Σ_{η ∈ N_i} (ζ_i − ζ_η) − ᾱ_i,            (10)
    ᾱ_i = p_i'(ζ_i)ᵀ (p_i(ζ_i) − y_i) / (‖p_i'(ζ_i)‖ + δ_v),

where ``y_i`` is the vehicle's measured position. The terms, and their signs:

- ``−b(ζ̇ − 1)``: running fast (ζ̇ > 1) decelerates virtual time, slow accelerates it.
- ``−a Σ (ζ_i − ζ_η)``: ahead of one's neighbours slows down, behind speeds up; a delay of one
  operation is shared with its neighbours (the paper's coordination).
- ``−ᾱ``: when the vehicle lags its desired point along the path (``p(ζ) − y`` has a positive
  component along ``p'``) virtual time slows, so the desired point waits for the vehicle.
- ``−c(ζ − t)`` is **our addition** (deliberate, see README): the schedule itself as a virtual
  leader neighbour ``ζ_0(t) = t``. The paper's (10) has no term that returns ζ to the plan clock
  after a disturbance (``−b(ζ̇−1)`` only restores the *rate*), so without it a held vehicle stays
  late for the rest of its operation while the ANSP counts it in cells it no longer occupies.
  ``c = 0`` gives (10) exactly as printed; the default ``c = b²/4`` makes the schedule error
  ``e = ζ − t`` of an isolated operation critically damped (``ë + b ė + c e = 0``).

The rate is kept in ``[rate_min, rate_max]`` and ``|ζ̈| ≤ zeta_accel_max``: the actual speed is
``ζ̇ ‖p'(ζ)‖ ≤ rate_max · v_μ``, so ``rate_max = v_max / v_μ`` keeps the vehicle within its
own limit (the rewritten constraints after (8)). Given the vehicle's limits
(:meth:`ControllerParams.for_vehicles`) the cap follows the path instead:
``ζ̇ ≤ min(v_max / ‖p'(ζ)‖, sqrt(a_max / ‖p''(ζ)‖))``, so a late operation may catch up faster
where the path is gentle; each operation is capped by its own vehicle's limits.

Abort rule (9): an active operation with ``|ζ_i − t| > θ`` is aborted; the controller stops
integrating it, reports an :class:`Abort` with the reason, and drops it from its neighbours'
sums (Algorithm 1 then releases its reservation).

Life cycle of an operation: ``PENDING`` until ``t ≥ t_i^0``, then ``ACTIVE`` with
``ζ_i = t`` (on schedule, ``ζ_i(t_i^0) = t_i^0``) and ``ζ̇_i = 1``; ``DONE`` once ``ζ_i`` reaches the
trajectory's end; or ``ABORTED``. Only active operations count as neighbours. Operations flown
by another ground station are ``REMOTE``: neighbours through the ζ they report, nothing more.

The controller reads no clock: the caller passes the time (the vehicle's time mapped to the
plan clock) and ``dt`` with every step.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from mission._checks import check_count, check_fields
from mission.errors import ControlError
from mission.trajectory import TrajectoryBundle
from mission.vehicle import RATE_MAX, VehicleLimits

__all__ = [
    "Abort",
    "Command",
    "ControllerParams",
    "ControllerState",
    "LawTerms",
    "OpStatus",
    "TimeCriticalController",
    "abort_exceeded",
    "law_terms",
    "neighbour_matrix",
]


class OpStatus(enum.IntEnum):
    """Life-cycle state of an operation in the controller."""

    PENDING = 0
    ACTIVE = 1
    DONE = 2
    ABORTED = 3
    REMOTE = 4  # flown by another ground station; only its reported ζ is used here


@dataclass(frozen=True)
class ControllerParams:
    """Gains and limits of (9)–(10).

    Parameters
    ----------
    a : float
        Consensus gain, 1/s² (Table I: 0).
    b : float
        Rate gain, 1/s (Table I: 1).
    delta_v : float
        ``δ_v`` of ᾱ, m/s (Table I: 0.1).
    c : float
        Schedule gain, 1/s² (our virtual-leader term; 0 = the paper's (10) verbatim).
    theta_s : float
        Abort threshold θ of (9), seconds of plan clock.
    rate_min, rate_max : float
        Bounds on ``ζ̇`` (dimensionless), ``0 <= rate_min < 1 < rate_max``; ``rate_max`` defaults to
        :data:`~mission.vehicle.RATE_MAX` (``1 / DESIGN_FRACTION``).
    zeta_accel_max : float
        Bound on ``|ζ̈|``, 1/s (``inf`` = none).
    speed_max_m_s, accel_max_m_s2 : float, tuple of float, or None
        The vehicles' own limits (:class:`~mission.vehicle.VehicleLimits`): one value for every
        operation, or one per operation (:meth:`for_vehicles`). When given, the rate is also
        capped where the path needs it: ``ζ̇ ≤ speed_max / ‖p'(ζ)‖`` and
        ``ζ̇ ≤ sqrt(accel_max / ‖p''(ζ)‖)``, so a late operation may catch up fast on gentle
        stretches without asking more of its vehicle than it has.

    Examples
    --------
    >>> ControllerParams().c
    0.25
    """

    a: float = 0.0
    b: float = 1.0
    delta_v: float = 0.1
    c: float = 0.25
    theta_s: float = 10.0
    rate_min: float = 0.0
    rate_max: float = RATE_MAX
    zeta_accel_max: float = np.inf
    speed_max_m_s: float | tuple[float, ...] | None = None
    accel_max_m_s2: float | tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        check_fields(self, ("a", "b", "delta_v", "c"), ControlError, positive=False)
        check_fields(self, ("theta_s",), ControlError, positive=True)
        if not (0.0 <= self.rate_min <= 1.0 <= self.rate_max < np.inf):
            raise ControlError(f"need 0 <= rate_min <= 1 <= rate_max < inf, got {self.rate_min!r}, {self.rate_max!r}")
        if not self.zeta_accel_max > 0:
            raise ControlError(f"zeta_accel_max must be positive, got {self.zeta_accel_max!r}")
        for name in ("speed_max_m_s", "accel_max_m_s2"):
            value = getattr(self, name)
            if value is None:
                continue
            values = np.asarray(value, dtype=np.float64)
            if values.ndim > 1 or values.size == 0 or not np.all(np.isfinite(values) & (values > 0)):
                raise ControlError(f"{name} must be None, or one or more positive finite numbers, got {value!r}")

    @classmethod
    def for_vehicle(cls, vehicle: VehicleLimits, **gains: float) -> ControllerParams:
        """Parameters whose path-dependent rate cap uses one vehicle's limits for every operation.

        Examples
        --------
        >>> prm = ControllerParams.for_vehicle(VehicleLimits(speed_m_s=12.0), rate_max=2.0)
        >>> prm.speed_max_m_s, prm.accel_max_m_s2, prm.rate_max
        (12.0, 2.5, 2.0)
        """
        return cls(speed_max_m_s=vehicle.speed_m_s, accel_max_m_s2=vehicle.accel_m_s2, **gains)

    @classmethod
    def for_vehicles(cls, vehicles: Sequence[VehicleLimits], **gains: float) -> ControllerParams:
        """Parameters capping each operation's rate by its own vehicle's limits (operation ``k`` flies
        on ``vehicles[k]``): a fast vehicle is not held to a slow one's speed, nor to the acceleration
        of another.

        Examples
        --------
        >>> prm = ControllerParams.for_vehicles([VehicleLimits(speed_m_s=5.0), VehicleLimits(accel_m_s2=1.0)])
        >>> prm.speed_max_m_s, prm.accel_max_m_s2
        ((5.0, 10.0), (2.5, 1.0))
        """
        if not vehicles:
            raise ControlError("for_vehicles needs at least one vehicle")
        return cls(speed_max_m_s=tuple(float(v.speed_m_s) for v in vehicles),
                   accel_max_m_s2=tuple(float(v.accel_m_s2) for v in vehicles), **gains)

    def select(self, indices: Sequence[int]) -> ControllerParams:
        """These parameters for the operations ``indices`` only (per-operation caps taken with them).

        >>> ControllerParams(speed_max_m_s=(5.0, 6.0, 7.0)).select([2, 0]).speed_max_m_s
        (7.0, 5.0)
        """
        def pick(value: float | tuple[float, ...] | None) -> float | tuple[float, ...] | None:
            return tuple(value[i] for i in indices) if isinstance(value, tuple) else value

        return replace(self, speed_max_m_s=pick(self.speed_max_m_s), accel_max_m_s2=pick(self.accel_max_m_s2))

    def rate_cap(self, dp_dzeta_m_s: NDArray[np.float64], d2p_dzeta2_m_s2: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(n,)`` upper bound on ζ̇ where the paths have derivatives p' and p''.

        Parameters
        ----------
        dp_dzeta_m_s : (n, 2) float ndarray
            ``p'(ζ)``, m/s.
        d2p_dzeta2_m_s2 : (n, 2) float ndarray
            ``p''(ζ)``, m/s².

        Examples
        --------
        >>> prm = ControllerParams(rate_max=3.0, speed_max_m_s=10.0, accel_max_m_s2=4.0)
        >>> prm.rate_cap(np.array([[4.0, 0.0], [0.0, 0.0]]), np.array([[0.0, 0.0], [1.0, 0.0]])).tolist()
        [2.5, 2.0]
        """
        cap = np.full(dp_dzeta_m_s.shape[0], self.rate_max)
        with np.errstate(divide="ignore"):
            if self.speed_max_m_s is not None:
                cap = np.minimum(cap, np.asarray(self.speed_max_m_s) / np.linalg.norm(dp_dzeta_m_s, axis=1))
            if self.accel_max_m_s2 is not None:
                accel = np.asarray(self.accel_max_m_s2)
                cap = np.minimum(cap, np.sqrt(accel / np.linalg.norm(d2p_dzeta2_m_s2, axis=1)))
        return np.maximum(cap, 1.0)  # the plan itself (ζ̇ = 1) is always allowed


@dataclass(frozen=True)
class LawTerms:
    """The four terms of (10), each ``(n_ops,)``; ``total`` is ζ̈ before clipping.

    ``rate`` is ``−b(ζ̇ − 1)``, ``schedule`` ``−c(ζ − t)``, ``consensus`` ``−a Σ (ζ_i − ζ_η)`` and
    ``position`` ``−ᾱ``.
    """

    rate: NDArray[np.float64]
    schedule: NDArray[np.float64]
    consensus: NDArray[np.float64]
    position: NDArray[np.float64]

    @property
    def total(self) -> NDArray[np.float64]:
        return self.rate + self.schedule + self.consensus + self.position


def _as_vector(name: str, value: ArrayLike, n: int | None = None) -> NDArray[np.float64]:
    v = np.asarray(value, dtype=np.float64)
    if v.ndim != 1 or (n is not None and v.shape != (n,)):
        want = f"({n},)" if n is not None else "(n_ops,)"
        raise ControlError(f"{name} must have shape {want}, got {v.shape}")
    return v


def law_terms(
    zeta_s: ArrayLike,
    rate: ArrayLike,
    t_s: float,
    *,
    dp_dzeta_m_s: ArrayLike,
    position_error_m: ArrayLike,
    adjacency: ArrayLike,
    params: ControllerParams,
    active: ArrayLike | None = None,
) -> LawTerms:
    """Evaluate the terms of (10) for a fleet.

    Parameters
    ----------
    zeta_s : (n,) float array-like
        Virtual times ζ_i, plan-clock seconds.
    rate : (n,) float array-like
        ζ̇_i.
    t_s : float
        Plan-clock time t (so ``ζ_μ = t``, ``ζ̇_μ = 1``, ``ζ̈_μ = 0``).
    dp_dzeta_m_s : (n, 2) float array-like
        ``p_i'(ζ_i)``, m/s.
    position_error_m : (n, 2) float array-like
        ``p_i(ζ_i) − y_i``: desired minus measured position, metres.
    adjacency : (n, n) bool array-like
        ``adjacency[i, η]`` is True when η ∈ N_i.
    params : ControllerParams
    active : (n,) bool array-like, optional
        Only active operations enter neighbours' sums; inactive rows get zero terms.

    Returns
    -------
    LawTerms

    Examples
    --------
    One operation two seconds late, on the nominal rate, vehicle exactly on its point:
    the schedule term ``−c(ζ − t) = −0.25 · (−2) = 0.5``.

    >>> terms = law_terms([8.0], [1.0], 10.0, dp_dzeta_m_s=[[3.0, 4.0]], position_error_m=[[0.0, 0.0]],
    ...                   adjacency=[[False]], params=ControllerParams())
    >>> terms.rate.tolist(), terms.schedule.tolist(), terms.position.tolist()
    ([-0.0], [0.5], [-0.0])
    """
    z = _as_vector("zeta_s", zeta_s)
    n = z.size
    r = _as_vector("rate", rate, n)
    v = np.asarray(dp_dzeta_m_s, dtype=np.float64)
    e = np.asarray(position_error_m, dtype=np.float64)
    adj = np.asarray(adjacency, dtype=bool)
    for name, arr, shape in (("dp_dzeta_m_s", v, (n, 2)), ("position_error_m", e, (n, 2)), ("adjacency", adj, (n, n))):
        if arr.shape != shape:
            raise ControlError(f"{name} must have shape {shape}, got {arr.shape}")
    act = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    if act.shape != (n,):
        raise ControlError(f"active must have shape ({n},), got {act.shape}")
    if not (np.all(np.isfinite(z[act])) and np.all(np.isfinite(r[act])) and np.all(np.isfinite(v[act]))):
        raise ControlError("zeta_s, rate and dp_dzeta_m_s must be finite for active operations")
    if not np.all(np.isfinite(e[act])):
        raise ControlError("position_error_m must be finite for active operations (a vehicle without a position fix?)")
    return _law_terms(z, r, float(t_s), v, e, adj, act, params)


def _law_terms(z, r, t, v, e, adj, act, params: ControllerParams, present=None) -> LawTerms:
    """Kernel of (10); ``adj`` is a dense bool array or a scipy.sparse matrix (O(edges) either way).

    ``act`` marks the operations that get terms; ``present`` (default ``act``) those that count as
    neighbours, which also includes operations flown elsewhere that reported their ζ.
    """
    on = np.where(act, 1.0, 0.0)
    za = np.where(act, z, 0.0)
    here = on if present is None else np.where(present, 1.0, 0.0)
    zp = za if present is None else np.where(present, z, 0.0)
    # Σ_{η ∈ N_i, present} (ζ_i − ζ_η) = deg_present(i) ζ_i − Σ_{η present} ζ_η, only for active i
    degree = np.asarray(adj @ here).ravel()
    consensus = -params.a * on * (degree * za - np.asarray(adj @ zp).ravel())
    va = np.where(act[:, None], v, 0.0)
    ea = np.where(act[:, None], e, 0.0)
    alpha = np.einsum("nd,nd->n", va, ea) / (np.linalg.norm(va, axis=1) + params.delta_v)
    return LawTerms(
        rate=-params.b * (np.where(act, r, 1.0) - 1.0) * on,
        schedule=-params.c * (za - t) * on,
        consensus=consensus,
        position=-alpha * on,
    )


def abort_exceeded(zeta_s: ArrayLike, t_s: float, theta_s: float) -> NDArray[np.bool_]:
    """Abort rule (9): ``|ζ_i − ζ_μ(t)| > θ`` with ``ζ_μ(t) = t``.

    Parameters
    ----------
    zeta_s : float array-like
        Virtual times ζ_i, plan seconds.
    t_s : float
        Plan-clock time t.
    theta_s : float
        Threshold θ, seconds.

    Returns
    -------
    bool ndarray, the shape of ``zeta_s``
        True where the rule fires (strictly beyond θ).

    Examples
    --------
    >>> abort_exceeded([95.0, 94.999, 105.0, 105.001], 100.0, 5.0).tolist()
    [False, True, False, True]
    """
    z = np.asarray(zeta_s, dtype=np.float64)
    return np.abs(z - float(t_s)) > float(theta_s)


def neighbour_matrix(plans: Sequence[ArrayLike], *, r_cells: int, m_steps: int) -> NDArray[np.bool_]:
    """Neighbour sets N_i: operations whose reserved cells come within ``r_cells`` and ``m_steps``.

    ``η ∈ N_i`` when some row ``(k, x)`` of plan i and ``(k', x')`` of plan η have
    ``|k − k'| ≤ m_steps`` and ``max(|x − x'|) ≤ r_cells`` (Chebyshev distance in cells).
    The relation is symmetric and irreflexive.

    Parameters
    ----------
    plans : sequence of (g_i+1, 3) int array-like
        Rows ``[step, i, j]``.
    r_cells, m_steps : int, >= 0

    Returns
    -------
    (n_ops, n_ops) bool ndarray

    Examples
    --------
    >>> a = [[0, 0, 0], [1, 1, 0]]
    >>> b = [[3, 2, 0], [4, 3, 0]]
    >>> c = [[0, 9, 9], [1, 9, 8]]
    >>> neighbour_matrix([a, b, c], r_cells=1, m_steps=2).astype(int).tolist()
    [[0, 1, 0], [1, 0, 0], [0, 0, 0]]
    >>> neighbour_matrix([a, b, c], r_cells=1, m_steps=1).astype(int).tolist()
    [[0, 0, 0], [0, 0, 0], [0, 0, 0]]
    """
    check_count("r_cells", r_cells, ControlError)
    check_count("m_steps", m_steps, ControlError)
    rows = []
    for n, plan in enumerate(plans):
        p = np.asarray(plan)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
            raise ControlError(f"plan {n} must have shape (g+1, 3), got {p.shape}")
        rows.append(p.astype(np.int64))
    n_ops = len(rows)
    if n_ops == 0:
        return np.zeros((0, 0), dtype=bool)
    allp = np.concatenate(rows)
    lo = allp.min(axis=0) - np.array([m_steps, r_cells, r_cells])
    size = allp.max(axis=0) - lo + 1 + np.array([m_steps, r_cells, r_cells])

    def key(p: NDArray[np.int64]) -> NDArray[np.int64]:
        q = p - lo
        return (q[..., 0] * size[1] + q[..., 1]) * size[2] + q[..., 2]

    owner = np.concatenate([np.full(len(p), n) for n, p in enumerate(rows)])
    occ = sp.csr_matrix((np.ones(len(allp)), (owner, key(allp))), shape=(n_ops, int(np.prod(size))))
    dk, di, dj = np.meshgrid(
        np.arange(-m_steps, m_steps + 1),
        np.arange(-r_cells, r_cells + 1),
        np.arange(-r_cells, r_cells + 1),
        indexing="ij",
    )
    offsets = np.stack([dk.ravel(), di.ravel(), dj.ravel()], axis=1)
    dil_keys = key(allp[:, None, :] + offsets[None, :, :]).ravel()
    dil_owner = np.repeat(owner, len(offsets))
    dil = sp.csr_matrix((np.ones(len(dil_keys)), (dil_owner, dil_keys)), shape=occ.shape)
    dil.data[:] = 1.0
    touch = (dil @ occ.T).toarray() > 0
    touch |= touch.T
    np.fill_diagonal(touch, False)
    return touch


@dataclass(frozen=True, eq=False)
class ControllerState:
    """Virtual times ``zeta_s`` (plan seconds), rates ``rate`` and :class:`OpStatus` codes ``status``,
    ``(n_ops,)`` each."""

    zeta_s: NDArray[np.float64]
    rate: NDArray[np.float64]
    status: NDArray[np.int8]


@dataclass(frozen=True)
class Abort:
    """An abort decision by (9): operation ``op`` at plan time ``t_s`` with ``ζ = zeta_s``, past ``theta_s``."""

    op: int
    t_s: float
    zeta_s: float
    theta_s: float

    @property
    def lag_s(self) -> float:
        """``t − ζ``: positive when the operation is behind schedule."""
        return self.t_s - self.zeta_s

    @property
    def reason(self) -> str:
        where = "behind" if self.lag_s > 0 else "ahead of"
        return (
            f"operation {self.op}: |ζ − t| = {abs(self.lag_s):.3f} s {where} schedule exceeds θ = {self.theta_s:g} s "
            f"at t = {self.t_s:.3f} s (abort rule (9))"
        )


@dataclass(frozen=True, eq=False)
class Command:
    """The setpoints to fly from the measurement time on, per operation (``(n_ops, ...)`` arrays).

    Attributes
    ----------
    t_s : float
        Plan-clock time of the measurement these setpoints answer (hold them until the next step).
    zeta_s, rate, zeta_accel : (n_ops,) float ndarrays
        ζ(t), the virtual-time rate ζ̇(t) and the ζ̈ applied until the next step (after clipping);
        rate and ζ̈ are 0 for operations that are not active.
    position_m, velocity_m_s, accel_m_s2 : (n_ops, 2) float ndarrays
        Desired ``p(ζ)``, ``p'(ζ) ζ̇`` and ``p''(ζ) ζ̇² + p'(ζ) ζ̈``, local ENU. For pending
        operations the start point, for done or aborted ones the point where ζ stopped, with
        zero velocity and acceleration (hold).
    status : (n_ops,) int8 ndarray of :class:`OpStatus`
    aborts : tuple of Abort
        Operations aborted by this step.
    """

    t_s: float
    zeta_s: NDArray[np.float64]
    rate: NDArray[np.float64]
    zeta_accel: NDArray[np.float64]
    position_m: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    accel_m_s2: NDArray[np.float64]
    status: NDArray[np.int8]
    aborts: tuple[Abort, ...]

    @property
    def speed_m_s(self) -> NDArray[np.float64]:
        """``(n_ops,)`` ground speed of the setpoints, ``ζ̇ ‖p'(ζ)‖``: the value a ground station flying
        AUTO sends as DO_CHANGE_SPEED (param2, m/s), where GUIDED would stream the velocity itself."""
        return np.linalg.norm(self.velocity_m_s, axis=1)


class TimeCriticalController:
    """The fleet's time-critical outer loop: pure, stepped by the caller.

    Parameters
    ----------
    trajectories : TrajectoryBundle
        One trajectory per operation on the absolute plan clock.
    adjacency : (n_ops, n_ops) bool array-like
        Neighbour sets N_i (e.g. from :func:`neighbour_matrix`); must be symmetric.
    params : ControllerParams
    remote : (n_ops,) bool array-like, optional
        Operations flown by other ground stations. They are neighbours like any other, through
        the ζ they report (``remote_zeta_s`` of :meth:`step`), but this controller neither
        integrates, monitors nor commands them; their status is ``REMOTE``.

    Examples
    --------
    A vehicle exactly on schedule gets no correction (the fixed point of (10)):

    >>> import numpy as np
    >>> from mission.grid import Grid
    >>> from mission.trajectory import DesignLimits, TrajectoryBundle, build_trajectory
    >>> g = Grid(nx=5, ny=1, n_steps=6, cell_m=10.0, dt_s=10.0)
    >>> traj = build_trajectory([[0, 0, 0], [1, 1, 0], [2, 2, 0]], g, np.zeros(g.shape, bool),
    ...                         limits=DesignLimits(design_speed_m_s=5.0, design_accel_m_s2=1.0))
    >>> ctl = TimeCriticalController(TrajectoryBundle([traj]), [[False]], ControllerParams())
    >>> state = ctl.initial_state()
    >>> state, cmd = ctl.step(state, t_s=0.0, control_dt_s=0.5, positions_m=traj.position([0.0]))
    >>> state, cmd = ctl.step(state, t_s=0.5, control_dt_s=0.5, positions_m=traj.position([0.5]))
    >>> float(cmd.zeta_s[0]), float(cmd.rate[0]), float(cmd.zeta_accel[0]), float(state.zeta_s[0])
    (0.5, 1.0, 0.0, 1.0)
    >>> bool(np.isclose(cmd.speed_m_s[0], np.linalg.norm(traj.velocity([0.5])[0])))
    True
    """

    def __init__(
        self, trajectories: TrajectoryBundle, adjacency: ArrayLike, params: ControllerParams, *,
        remote: ArrayLike | None = None,
    ) -> None:
        if not isinstance(trajectories, TrajectoryBundle):
            raise ControlError(f"trajectories must be a TrajectoryBundle, got {type(trajectories).__name__}")
        if not isinstance(params, ControllerParams):
            raise ControlError(f"params must be a ControllerParams, got {type(params).__name__}")
        n = len(trajectories)
        for name in ("speed_max_m_s", "accel_max_m_s2"):
            cap = getattr(params, name)
            if isinstance(cap, tuple) and len(cap) != n:
                raise ControlError(f"params.{name} has {len(cap)} per-operation values for {n} operations")
        adj = np.asarray(adjacency, dtype=bool)
        if adj.shape != (n, n):
            raise ControlError(f"adjacency must have shape ({n}, {n}), got {adj.shape}")
        if not np.array_equal(adj, adj.T):
            raise ControlError("adjacency must be symmetric (η ∈ N_i exactly when i ∈ N_η)")
        self.trajectories = trajectories
        self.adjacency = adj & ~np.eye(n, dtype=bool)
        self._links = sp.csr_matrix(self.adjacency, dtype=np.float64)  # the law needs O(edges), not O(n²)
        self.params = params
        self.remote = np.zeros(n, dtype=bool) if remote is None else np.asarray(remote, dtype=bool)
        if self.remote.shape != (n,):
            raise ControlError(f"remote must have shape ({n},), got {self.remote.shape}")

    @property
    def n_ops(self) -> int:
        return len(self.trajectories)

    def initial_state(self) -> ControllerState:
        """Every local operation pending, ``ζ_i = t_i^0``, ``ζ̇_i = 1``; remote ones ``REMOTE``."""
        n = self.n_ops
        status = np.where(self.remote, OpStatus.REMOTE, OpStatus.PENDING).astype(np.int8)
        return ControllerState(self.trajectories.start_s.copy(), np.ones(n), status)

    def step(
        self, state: ControllerState, *, t_s: float, control_dt_s: float, positions_m: ArrayLike,
        remote_zeta_s: ArrayLike | None = None,
    ) -> tuple[ControllerState, Command]:
        """Advance every operation by ``control_dt_s`` from the measurements at plan time ``t_s``.

        Parameters
        ----------
        state : ControllerState
            The state valid at ``t_s``.
        t_s : float
            Plan-clock time of the measurement.
        control_dt_s : float
            Integration step, seconds (> 0).
        positions_m : (n_ops, 2) float array-like
            Measured vehicle positions, local ENU metres; rows of operations that are not
            active (or are remote) may be NaN.
        remote_zeta_s : (n_ops,) float array-like, optional
            The latest ζ reported by each remote operation's own ground station at ``t_s``, NaN
            when it is not flying (not started, done, aborted, or silent); ignored for local rows.

        Returns
        -------
        (ControllerState, Command)
            The state valid at ``t_s + control_dt_s``, and the setpoints for now: ``p(ζ(t))``,
            ``p'(ζ) ζ̇`` and ``p''(ζ) ζ̇² + p'(ζ) ζ̈`` (a zero-order hold over the next ``control_dt_s``).
            Sending the next state's point instead would lead the vehicle, and through ᾱ the
            lead feeds back into ζ (a positive loop), so the setpoint is deliberately the present one.
        """
        n = self.n_ops
        if not (np.isfinite(t_s) and np.isfinite(control_dt_s) and control_dt_s > 0):
            raise ControlError(f"t_s must be finite and control_dt_s positive, got {t_s!r}, {control_dt_s!r}")
        y = np.asarray(positions_m, dtype=np.float64)
        if y.shape != (n, 2):
            raise ControlError(f"positions_m must have shape ({n}, 2), got {y.shape}")
        if state.zeta_s.shape != (n,) or state.rate.shape != (n,) or state.status.shape != (n,):
            raise ControlError(f"state arrays must have shape ({n},)")
        prm = self.params
        zeta, rate, status = state.zeta_s.copy(), state.rate.copy(), state.status.copy()
        present = np.zeros(n, dtype=bool)  # remote operations that reported a ζ
        if remote_zeta_s is not None:
            reported = _as_vector("remote_zeta_s", remote_zeta_s, n)
            present = self.remote & np.isfinite(reported)
            zeta[present] = reported[present]

        starting = (status == OpStatus.PENDING) & (t_s >= self.trajectories.start_s)
        zeta[starting] = t_s
        rate[starting] = 1.0
        status[starting] = OpStatus.ACTIVE

        active = status == OpStatus.ACTIVE
        if not np.all(np.isfinite(y[active])):
            bad = int(np.flatnonzero(active & ~np.all(np.isfinite(y), axis=1))[0])
            raise ControlError(f"operation {bad} is active but its measured position is not finite")
        over = active & abort_exceeded(zeta, t_s, prm.theta_s)
        aborts = tuple(Abort(int(i), float(t_s), float(zeta[i]), prm.theta_s) for i in np.flatnonzero(over))
        status[over] = OpStatus.ABORTED
        active &= ~over

        # Non-active operations sit at their own ζ: the start (pending), the end (done) or where they
        # stopped (aborted); their setpoint is that point with zero velocity.
        pos = self.trajectories.position(zeta)
        dp = self.trajectories.velocity(zeta)
        ddp = self.trajectories.acceleration(zeta)
        err = pos - np.where(active[:, None], y, 0.0)
        u = _law_terms(zeta, rate, float(t_s), dp, err, self._links, active, prm, present=active | present).total
        u = np.clip(u, -prm.zeta_accel_max, prm.zeta_accel_max)
        new_rate = np.clip(rate + u * control_dt_s, prm.rate_min, prm.rate_cap(dp, ddp))
        u = np.where(active, (new_rate - rate) / control_dt_s, 0.0)
        rate_now = np.where(active, rate, 0.0)
        command = Command(
            float(t_s), zeta.copy(), rate_now, u, pos, dp * rate_now[:, None],
            ddp * rate_now[:, None] ** 2 + dp * u[:, None], status.copy(), aborts,
        )
        rate = np.where(active, new_rate, rate)
        zeta = np.where(active, zeta + rate * control_dt_s, zeta)
        done = active & (zeta >= self.trajectories.end_s)
        zeta[done] = self.trajectories.end_s[done]
        status[done] = OpStatus.DONE
        return ControllerState(zeta, rate, status), command
