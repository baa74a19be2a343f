"""Path planners on the RFTT cost map: exact (6) and greedy (7), and sequential planning.

Both planners share the feasible moves: from (t_k, x) to (t_{k+1}, y) with ``|y − x| <= l``
(cells, Euclidean), y not red at t_{k+1}, and, with ``no_corner_cut``, no red cell touched by
the straight segment x → y at t_k or t_{k+1}. Staying in place is a move. The objective is
Σ_{j=0}^{g} C(π^j) of (6), including the start cell.

Exact (6): dynamic programming over the time-expanded graph. ``V_k(y)`` is the least cost of a
feasible path from (t^0, x^0) to (t_k, y); ``V_{k+1}(y) = C(t_{k+1}, y) + min_o V_k(y − o)``.
Arrival time is free, so the answer is ``min_k V_k(x^g)``. Every C > 0 (κ ≥ tanh(ε1/(q_max+ε2)) > 0, and the
cost map keeps a per-step floor of C_rep), which gives an admissible lower bound of the cost still to come
from any (t, x) (at least ⌈|x − x^g| / l⌉ more cells, each costing at least ``c_min`` plus its attraction); cells whose
``V + bound`` exceeds the cost of a known feasible path (greedy's, when it succeeds) or the best
arrival so far are pruned. The search ends, exactly, when no cell is left, and only the bounding
box of the live cells is computed at each step. On a small static map (fig2) the recursion runs
over the free cells instead, without the two upper bounds (see :func:`_exact_free_cells`).
:func:`plan_exact_reference` is the plain full-grid DP that the tests hold both against.

Greedy (7): ``x^{j+1} = argmin_{|x − x^j| <= l} C(t^j + dt, x)`` over feasible moves, until the
goal is reached; when the goal is one feasible move away it is taken (the terminal condition
π^g = (t^g, x^g) of (6) comes first; (7) alone may circle a goal that lies next to red). It can stall in a
local minimum; when the distance to the goal has not reached a new minimum for ``stall_steps`` steps it raises
:class:`PlannerStalled` instead of looping.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mission.airspace import Zone
from mission.costmap import CostMap, attraction
from mission.errors import InfeasiblePlan, PlannerStalled, PlanningError
from mission.params import PlannerParams

__all__ = ["Operation", "Plan", "PlanFailure", "moves", "plan_exact", "plan_exact_reference", "plan_greedy",
           "plan_operation", "plan_sequence", "PLANNERS"]


@dataclass(frozen=True)
class Operation:
    """One operation to plan: starts at step ``t0`` in cell ``start`` and must reach ``goal``."""

    op_id: str
    t0: int
    start: tuple[int, int]
    goal: tuple[int, int]

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", (int(self.start[0]), int(self.start[1])))
        object.__setattr__(self, "goal", (int(self.goal[0]), int(self.goal[1])))
        object.__setattr__(self, "t0", int(self.t0))


@dataclass(frozen=True)
class Plan:
    """A planned path π: ``cells`` rows ``[step, i, j]`` with consecutive steps, and its cost (6)
    on the map it was planned on."""

    op_id: str
    cells: NDArray[np.int64]
    cost: float
    planner: str

    @property
    def n_steps(self) -> int:
        return int(self.cells.shape[0])

    def to_dict(self) -> dict:
        return {"id": self.op_id, "status": "planned", "planner": self.planner, "cost": float(self.cost),
                "cells": self.cells.tolist()}


@dataclass(frozen=True)
class PlanFailure:
    """An operation that could not be planned, with the error that says why."""

    op_id: str
    error: PlanningError = field(compare=False)

    def __post_init__(self) -> None:
        # A raised exception's traceback holds the planner's frames and with them its locals (the
        # DP table, its history windows): ~145 KB a failure at 128², kept as long as the failure
        # is. The message and fields say why; the frames are not needed.
        seen: set[int] = set()
        exc: BaseException | None = self.error
        while exc is not None and id(exc) not in seen:
            seen.add(id(exc))
            exc.__traceback__ = None
            exc = exc.__cause__ or exc.__context__

    @property
    def reason(self) -> str:
        cause = getattr(self.error, "cause", None) or type(self.error).__name__
        return f"{cause}: {self.error}"

    def to_dict(self) -> dict:
        return {"id": self.op_id, "status": "failed", "reason": self.reason}


# -- moves ---------------------------------------------------------------------------------------
def moves(l: float) -> tuple[NDArray[np.int64], list[NDArray[np.int64]]]:
    """Feasible move offsets for max move ``l`` (cells) and the cells each segment touches.

    Returns
    -------
    offsets : (n_moves, 2) int ndarray
        Every ``(dx, dy)`` with ``dx² + dy² <= l²``, (0, 0) first.
    swept : list of (n_k, 2) int ndarrays
        For each offset, the cells other than its two ends that the closed segment from (0, 0)
        to (dx, dy) meets (cells are unit squares centred on integer points), corners included.

    Examples
    --------
    >>> off, swept = moves(2)
    >>> len(off), [s.tolist() for o, s in zip(off.tolist(), swept) if o in ([2, 0], [1, 1])]
    (13, [[[0, 1], [1, 0]], [[1, 0]]])
    """
    r = int(math.floor(l + 1e-12))
    offs = [(dx, dy) for dx in range(-r, r + 1) for dy in range(-r, r + 1) if dx * dx + dy * dy <= l * l + 1e-9]
    offs.sort(key=lambda o: (o != (0, 0), o))
    swept = []
    for dx, dy in offs:
        cells: set[tuple[int, int]] = set()
        for s in np.linspace(0.0, 1.0, 8 * (abs(dx) + abs(dy)) + 1):
            px, py = s * dx, s * dy
            for ex in (-1e-9, 1e-9):
                for ey in (-1e-9, 1e-9):
                    cells.add((int(math.floor(px + 0.5 + ex)), int(math.floor(py + 0.5 + ey))))
        cells.discard((0, 0))
        cells.discard((dx, dy))
        swept.append(np.array(sorted(cells), dtype=np.int64).reshape(-1, 2))
    return np.array(offs, dtype=np.int64), swept


def _allowed(blocked: NDArray[np.bool_], offsets: NDArray[np.int64], swept: list[NDArray[np.int64]],
             no_corner_cut: bool) -> NDArray[np.bool_]:
    """(n_moves, nx, ny): True where the move ``offsets[o]`` may *arrive* at cell y.

    ``blocked`` (nx, ny) holds the red cells at the two steps of the move (their union).
    """
    nx, ny = blocked.shape
    r = int(np.abs(offsets).max()) if offsets.size else 0
    pad = np.pad(blocked, r, constant_values=True)
    out = np.empty((len(offsets), nx, ny), dtype=bool)
    for o, (dx, dy) in enumerate(offsets):
        ok = ~blocked & ~pad[r - dx:r - dx + nx, r - dy:r - dy + ny]  # destination and source
        if no_corner_cut:
            for sx, sy in swept[o]:
                # a swept cell of the segment from y − o to y is at y − o + s
                ok &= ~pad[r - dx + sx:r - dx + sx + nx, r - dy + sy:r - dy + sy + ny]
        out[o] = ok
    return out


#: The cells one allowed move from a cell (rows, columns) and the offsets of those moves.
_Near = tuple[NDArray[np.intp], NDArray[np.intp], list[int]]


def _bfs_depth(order: NDArray[np.int32], pred: NDArray[np.int32], n_nodes: int) -> NDArray[np.float64]:
    """Depth of every node of a breadth-first search (inf where it did not reach).

    In BFS order the parents' positions never decrease (the queue pops parents in order and
    appends their children), so level L + 1 starts after the root and every node whose parent
    lies before the start of level L: a running count of the parents' positions, read once a
    level (a scalar look-up; 150-250 levels at 256², where a ``searchsorted`` a level cost 1 ms).
    """
    m = order.size
    pos = np.empty(n_nodes, dtype=np.intp)
    pos[order] = np.arange(m)
    parent_pos = pos[pred[order[1:]]]  # order[0] is the root
    # before[s]: the nodes (root excluded) whose parent sits at a position < s
    before = np.zeros(m + 1, dtype=np.intp)
    np.cumsum(np.bincount(parent_pos, minlength=m), out=before[1:])
    starts = [0, 1]
    s = 1
    while s < m:
        s = 1 + int(before[s])
        starts.append(s)
    depth = np.full(n_nodes, np.inf)
    depth[order] = np.repeat(np.arange(len(starts) - 1, dtype=np.float64), np.diff(starts))
    return depth


class _Moves:
    """Allowed-move masks for one cost map, cached while the zone map does not change."""

    def __init__(self, cm: CostMap, pp: PlannerParams) -> None:
        self.cm = cm
        self.pp = pp
        self.offsets, self.swept = moves(pp.l)
        self.r = int(np.abs(self.offsets).max())
        self.offset_list = [(int(dx), int(dy)) for dx, dy in self.offsets.tolist()]  # the same, as Python ints
        self.offset_index = {d: o for o, d in enumerate(self.offset_list)}
        self._zones: NDArray[np.uint8] | None = None
        self._static: NDArray[np.bool_] | None = None
        self._penalty: NDArray[np.float64] | None = None
        self._dest_penalty: NDArray[np.float64] | None = None
        self._penalty_by_cell: NDArray[np.float64] | None = None
        self._free: tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]] | None = None
        # moves whose only conditions are their two ends (no swept cell to check)
        self.plain = [o for o in range(len(self.offsets)) if not (pp.no_corner_cut and len(self.swept[o]))]
        self._labels: NDArray[np.int32] | None = None
        self._graph = None
        self._near: dict[int, _Near] = {}
        self._arrivals: dict[int, list[tuple[int, int]]] = {}
        self.floor_dist: dict[float, NDArray[np.float64]] = {}  # ⌊|offset| / l⌋ tables (see _floor_dist_view)
        self._hypot: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
        self.last_predecessors: NDArray[np.int32] | None = None

    def _refresh(self) -> None:
        a = self.cm.airspace
        if self._zones is not a.zones:
            self._zones = a.zones
            self._static = self._penalty = self._dest_penalty = self._labels = self._graph = None
            self._penalty_by_cell = self._free = None
            self._near = {}
            self._arrivals = {}
            if a.static_zones:
                self._static = _allowed(a.zones[0] == Zone.RED, self.offsets, self.swept, self.pp.no_corner_cut)
                self._penalty = np.where(self._static, 0.0, np.inf)
                self._dest_penalty = np.where(a.zones[0] == Zone.RED, np.inf, 0.0)

    @property
    def static(self) -> bool:
        """Whether the masks are the same at every step (a static zone map)."""
        self._refresh()
        return self._static is not None

    def at(self, k: int) -> NDArray[np.bool_]:
        """Masks for moves from step k − 1 to step k."""
        self._refresh()
        if self._static is not None:
            return self._static
        a = self.cm.airspace
        blocked = (a.zones[k] == Zone.RED) | (a.zones[k - 1] == Zone.RED)
        return _allowed(blocked, self.offsets, self.swept, self.pp.no_corner_cut)

    def penalty(self, k: int) -> NDArray[np.float64]:
        """0 where a move may arrive at step k, +inf where it may not (same layout as :meth:`at`)."""
        self._refresh()
        if self._penalty is not None:
            return self._penalty
        return np.where(self.at(k), 0.0, np.inf)

    def penalty_by_cell(self, k: int) -> NDArray[np.float64]:
        """:meth:`penalty` laid out (nx, ny, n_moves): a cell's moves side by side."""
        self._refresh()
        if self._static is not None:
            if self._penalty_by_cell is None:
                self._penalty_by_cell = np.ascontiguousarray(self.penalty(k).transpose(1, 2, 0))
            return self._penalty_by_cell
        return np.ascontiguousarray(self.penalty(k).transpose(1, 2, 0))

    def free_cells(self) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """On a static map: the free cells (rows, columns), each cell's index among them (the
        sentinel ``n_free`` on red cells), and the (n_moves, n_free) table of each move's source
        (the sentinel where the move may not arrive)."""
        self._refresh()
        assert self._static is not None
        if self._free is None:
            red = self.cm.airspace.zones[0] == Zone.RED
            nx, ny = red.shape
            free_i, free_j = np.nonzero(~red)
            n_free = free_i.size
            pos = np.full((nx, ny), n_free, dtype=np.intp)
            pos[free_i, free_j] = np.arange(n_free)
            nbr = np.full((len(self.offsets), n_free), n_free, dtype=np.intp)
            for o, (dx, dy) in enumerate(self.offsets.tolist()):
                si, sj = free_i - dx, free_j - dy
                ok = self._static[o, free_i, free_j]  # allowed: the source is inside and free
                nbr[o, ok] = pos[si[ok], sj[ok]]
            self._free = (free_i, free_j, pos, nbr)
        return self._free

    def dest_penalty(self) -> NDArray[np.float64] | None:
        """On a static map, (nx, ny): inf on red cells, 0 elsewhere (None when zones change)."""
        self._refresh()
        return self._dest_penalty

    def hops_to(self, goal: tuple[int, int]) -> NDArray[np.float64] | None:
        """(nx, ny) fewest feasible moves from each cell to ``goal`` (inf where unreachable), on a
        static map; None when the zones change in time. Moves are symmetric, so this is a
        breadth-first search from the goal; ``self.last_predecessors`` keeps its tree."""
        self._refresh()
        if self._static is None:
            return None
        from scipy.sparse.csgraph import breadth_first_order

        a = self.cm.airspace
        nx, ny = a.grid.nx, a.grid.ny
        if self._graph is None:
            from scipy.sparse import csr_matrix

            rows, cols = [], []
            for o, (dx, dy) in enumerate(self.offsets.tolist()):
                if dx == 0 and dy == 0:
                    continue
                yi, yj = np.nonzero(self._static[o])
                xi, xj = yi - dx, yj - dy
                rows.append(xi * ny + xj)
                cols.append(yi * ny + yj)
            r, c = np.concatenate(rows), np.concatenate(cols)
            self._graph = csr_matrix((np.ones(r.size), (r, c)), shape=(nx * ny, nx * ny))
        goal_node = goal[0] * ny + goal[1]
        # breadth_first_order is ~7x cheaper than shortest_path(unweighted=True) here (no CSR
        # conversion or validation of the result); the hop count of each node is its depth in the
        # BFS tree, read off the search's order level by level.
        order, pred = breadth_first_order(self._graph, goal_node, directed=True, return_predecessors=True)
        self.last_predecessors = pred
        return _bfs_depth(order, pred, nx * ny).reshape(nx, ny)

    def hypot_tables(self, k_att: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(2nx − 1, 2ny − 1) tables of |x − x^g| and k_att·|x − x^g| over every offset: the
        attraction of any goal is a view into them (the same values as :func:`attraction`)."""
        if self._hypot is None or self._hypot[0] != k_att:
            g = self.cm.airspace.grid
            i, j = np.meshgrid(np.arange(2 * g.nx - 1), np.arange(2 * g.ny - 1), indexing="ij")
            dist = np.hypot(i - (g.nx - 1), j - (g.ny - 1))
            self._hypot = (k_att, dist, k_att * dist)
        return self._hypot[1], self._hypot[2]

    def near(self, cell: tuple[int, int]) -> _Near:
        """On a static map, the cells one allowed move from ``cell`` (in offset order) and the
        offsets (indices into :attr:`offsets`) of those moves."""
        ny = self.cm.airspace.grid.ny
        key = cell[0] * ny + cell[1]
        hit = self._near.get(key)
        if hit is None:
            assert self._static is not None
            nx = self.cm.airspace.grid.nx
            ci = cell[0] + self.offsets[:, 0]
            cj = cell[1] + self.offsets[:, 1]
            ok = np.flatnonzero((ci >= 0) & (ci < nx) & (cj >= 0) & (cj < ny))
            ok = ok[self._static[ok, ci[ok], cj[ok]]]
            hit = self._near[key] = (ci[ok], cj[ok], ok.tolist())
        return hit

    def arrivals(self, cell: tuple[int, int], k: int) -> list[tuple[int, int]]:
        """The moves that may arrive at ``cell`` at step k, as offsets (dx, dy) in offset
        order (cached per cell on a static map: backtracking asks once a step of every plan)."""
        self._refresh()
        key = cell[0] * self.cm.airspace.grid.ny + cell[1]
        hit = self._arrivals.get(key) if self._static is not None else None
        if hit is None:
            ok = self.at(k)[:, cell[0], cell[1]].tolist()
            hit = [d for d, allowed in zip(self.offset_list, ok) if allowed]
            if self._static is not None:
                self._arrivals[key] = hit
        return hit

    def same_component(self, a_cell: tuple[int, int], b_cell: tuple[int, int]) -> bool | None:
        """Whether two cells are connected by feasible moves on a static map (None: not known).

        With ``no_corner_cut`` every feasible move decomposes into 4-connected steps through
        free cells and vice versa, so the components are the 4-connected free regions.
        """
        self._refresh()
        a = self.cm.airspace
        if not (a.static_zones and self.pp.no_corner_cut):
            return None
        if self._labels is None:
            from scipy.ndimage import label

            self._labels = label(a.zones[0] != Zone.RED)[0]
        la, lb = self._labels[a_cell], self._labels[b_cell]
        return bool(la != 0 and la == lb)


def _moves_for(cm: CostMap, pp: PlannerParams) -> _Moves:
    """The move masks and per-map caches (graph, free regions, neighbours) of ``cm`` under
    ``pp``, kept while the cost map lives: one planner call no longer rebuilds them (they
    follow zone changes themselves)."""
    mv = cm.planner_cache.get(pp)
    if mv is None:
        mv = cm.planner_cache[pp] = _Moves(cm, pp)
    return mv


# -- checks and diagnosis ------------------------------------------------------------------------
def _check(cm: CostMap, op: Operation) -> None:
    g = cm.airspace.grid
    if not 0 <= op.t0 < g.n_steps:
        raise InfeasiblePlan(f"{op.op_id}: start step {op.t0} lies outside the grid's steps [0, {g.n_steps})",
                             cause="start-time")
    for name, c in (("start", op.start), ("goal", op.goal)):
        if not bool(g.contains_cell(c[0], c[1])):
            raise InfeasiblePlan(f"{op.op_id}: {name} cell {c} lies outside the {g.nx}×{g.ny} grid",
                                 cause=f"{name}-outside")
    z = cm.airspace.zones
    if z[op.t0, op.start[0], op.start[1]] == Zone.RED:
        raise InfeasiblePlan(f"{op.op_id}: start cell {op.start} is red at step {op.t0}", cause="start-red")
    # on a static map one step answers (the column over 2000 steps touches 2000 pages)
    goal_column = z[op.t0:op.t0 + 1] if cm.airspace.static_zones else z[op.t0:]
    if np.all(goal_column[:, op.goal[0], op.goal[1]] == Zone.RED):
        raise InfeasiblePlan(f"{op.op_id}: goal cell {op.goal} is red from step {op.t0} on", cause="goal-red")


def _unreachable(op: Operation) -> InfeasiblePlan:
    return InfeasiblePlan(f"{op.op_id}: goal {op.goal} cannot be reached from {op.start}: "
                          "red cells box one of them in", cause="unreachable")


def _check_reachable(op: Operation, mv: _Moves) -> None:
    if mv.same_component(op.start, op.goal) is False:
        raise _unreachable(op)


def _diagnose(cm: CostMap, op: Operation, mv: _Moves, kmax: int) -> InfeasiblePlan:
    """Name why no path was found: boxed in by red (no path at any time), or the horizon."""
    known = mv.same_component(op.start, op.goal)  # static maps: the free regions answer at once
    if known is False:
        return _unreachable(op)
    if known is None:
        return _diagnose_in_time(cm, op, mv, kmax)
    return _horizon(op, kmax)


def _horizon(op: Operation, kmax: int) -> InfeasiblePlan:
    return InfeasiblePlan(f"{op.op_id}: goal {op.goal} is not reachable from {op.start} by step {kmax} "
                          f"(horizon or end of grid)", cause="horizon")


def _diagnose_in_time(cm: CostMap, op: Operation, mv: _Moves, kmax: int) -> InfeasiblePlan:
    """:func:`_diagnose` where zones change in time: a flood fill over the never-free cells."""
    a = cm.airspace
    never_free = np.all(a.zones[op.t0:] == Zone.RED, axis=0)
    allowed = _allowed(never_free, mv.offsets, mv.swept, mv.pp.no_corner_cut)
    nx, ny = never_free.shape
    r = mv.r
    reach = np.zeros((nx, ny), dtype=bool)
    reach[op.start] = True
    while True:
        pad = np.pad(reach, r)
        new = reach.copy()
        for o, (dx, dy) in enumerate(mv.offsets):
            new |= allowed[o] & pad[r - dx:r - dx + nx, r - dy:r - dy + ny]
        if np.array_equal(new, reach):
            break
        reach = new
    if not reach[op.goal]:
        return _unreachable(op)
    return _horizon(op, kmax)


def _kmax(cm: CostMap, op: Operation, pp: PlannerParams) -> int:
    last = cm.airspace.grid.n_steps - 1
    return last if pp.horizon is None else min(last, op.t0 + int(pp.horizon))


def _c_min(cm: CostMap, k0: int, kmax: int) -> float:
    """A positive lower bound of C_rep over steps k0..kmax (the cost map's per-step floor)."""
    return float(cm.floor[k0:kmax + 1].min())


def _hop_path_cost(cm: CostMap, op: Operation, mv: _Moves, att: NDArray[np.float64], kmax: int) -> float:
    """Cost (6) of flying the fewest-moves path (the tree of :meth:`_Moves.hops_to`) without
    waiting: a feasible path, hence an upper bound of the optimum (inf if it ends past kmax)."""
    pred = mv.last_predecessors
    assert pred is not None
    ny = cm.airspace.grid.ny
    node = op.start[0] * ny + op.start[1]
    goal = op.goal[0] * ny + op.goal[1]
    nodes = [node]
    while node != goal:
        node = int(pred[node])
        if node < 0:
            return math.inf
        nodes.append(node)
    if op.t0 + len(nodes) - 1 > kmax:
        return math.inf
    idx = np.array(nodes)
    i, j = idx // ny, idx % ny
    k = op.t0 + np.arange(len(nodes))
    return float((att[i, j] + cm.c_rep[k, i, j]).sum())


# -- greedy (7) ----------------------------------------------------------------------------------
def _attraction_view(mv: _Moves, cm: CostMap,
                     goal: tuple[int, int]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """|x − x^g| and C_att(x) = k_att·|x − x^g| over the (nx, ny) cells, as views (no new array)."""
    nx, ny = cm.airspace.grid.nx, cm.airspace.grid.ny
    dist_t, att_t = mv.hypot_tables(cm.params.k_att)
    a, b = nx - 1 - goal[0], ny - 1 - goal[1]
    return dist_t[a:a + nx, b:b + ny], att_t[a:a + nx, b:b + ny]


def _floor_dist_view(mv: _Moves, cm: CostMap, goal: tuple[int, int], l: float) -> NDArray[np.float64]:
    """⌊|x − x^g| / l⌋ over the (nx, ny) cells, a view into one table per map and l."""
    nx, ny = cm.airspace.grid.nx, cm.airspace.grid.ny
    table = mv.floor_dist.get(l)
    if table is None:
        table = mv.floor_dist[l] = np.floor(mv.hypot_tables(cm.params.k_att)[0] / l)
    a, b = nx - 1 - goal[0], ny - 1 - goal[1]
    return table[a:a + nx, b:b + ny]


def plan_greedy(cm: CostMap, op: Operation, pp: PlannerParams | None = None, *, _mv: _Moves | None = None) -> Plan:
    """Plan ``op`` with the greedy rule (7). Raises :class:`InfeasiblePlan` or :class:`PlannerStalled`."""
    pp = pp or PlannerParams()
    _check(cm, op)
    mv = _mv or _moves_for(cm, pp)
    _check_reachable(op, mv)
    _, att = _attraction_view(mv, cm, op.goal)
    cells, cost = _greedy(cm, op, pp, mv, att, _kmax(cm, op, pp), diagnose=True)
    return Plan(op.op_id, np.array(cells, dtype=np.int64), cost, "greedy")


class _NoGreedyPath(Exception):
    """Greedy (7) found no path (when its upper bound is all the exact planner wants)."""


def _greedy(cm: CostMap, op: Operation, pp: PlannerParams, mv: _Moves, att: NDArray[np.float64], kmax: int, *,
            diagnose: bool) -> tuple[list[tuple[int, int, int]], float]:
    """The rule (7) from ``op.start``: its cells and cost. With ``diagnose`` False a failure
    raises :class:`_NoGreedyPath` at once instead of naming its cause."""
    nx, ny = cm.airspace.grid.nx, cm.airspace.grid.ny
    c_rep = cm.c_rep
    static = mv.static
    x = op.start
    k = op.t0
    cells = [(k, x[0], x[1])]
    cost = float(att[x] + c_rep[k][x])
    gi, gj = op.goal
    best_d = math.hypot(x[0] - gi, x[1] - gj)
    since = 0
    off = mv.offsets
    while x != op.goal:
        if k + 1 > kmax:
            if not diagnose:
                raise _NoGreedyPath
            raise _diagnose(cm, op, mv, kmax)
        if static:
            # the cells one allowed move away, cached per cell while the zones stay
            ci, cj, moves_ok = mv.near(x)
            o_goal = mv.offset_index.get((gi - x[0], gj - x[1]))
            at_goal = moves_ok.index(o_goal) if o_goal is not None and o_goal in moves_ok else None
        else:
            ci = x[0] + off[:, 0]
            cj = x[1] + off[:, 1]
            inside = (ci >= 0) & (ci < nx) & (cj >= 0) & (cj < ny)
            ok = np.flatnonzero(inside)
            ok = ok[mv.at(k + 1)[ok, ci[ok], cj[ok]]]
            ci, cj = ci[ok], cj[ok]
            hit = np.flatnonzero((ci == gi) & (cj == gj))
            at_goal = int(hit[0]) if hit.size else None
        if ci.size == 0:
            if not diagnose:
                raise _NoGreedyPath
            raise InfeasiblePlan(f"{op.op_id}: boxed in at cell {x} at step {k}: every move leads into red",
                                 cause="unreachable")
        c = att[ci, cj] + c_rep[k + 1][ci, cj]
        b = at_goal if at_goal is not None else int(c.argmin())
        x = (int(ci[b]), int(cj[b]))
        k += 1
        cost += float(c[b])
        cells.append((k, x[0], x[1]))
        d = math.hypot(x[0] - gi, x[1] - gj)
        if d < best_d - 1e-9:
            best_d, since = d, 0
        else:
            since += 1
            if since >= pp.stall_steps:
                if not diagnose:
                    raise _NoGreedyPath
                if mv.same_component(op.start, op.goal) is None:  # not known in advance: find out
                    cause = _diagnose(cm, op, mv, kmax)
                    if cause.cause == "unreachable":
                        raise cause
                raise PlannerStalled(f"{op.op_id}: greedy rule (7) made no progress towards {op.goal} for "
                                     f"{since} steps (stuck near cell {x} at step {k}); use the exact planner",
                                     steps=since, cell=x, step=k)
    return cells, cost


# -- exact (6) -----------------------------------------------------------------------------------
def plan_exact(cm: CostMap, op: Operation, pp: PlannerParams | None = None, *, _mv: _Moves | None = None) -> Plan:
    """Plan ``op`` by the exact minimum of (6) over the time-expanded graph. Raises :class:`InfeasiblePlan`."""
    pp = pp or PlannerParams()
    _check(cm, op)
    mv = _mv or _moves_for(cm, pp)
    _check_reachable(op, mv)
    g = cm.airspace.grid
    nx, ny = g.nx, g.ny
    dist, att = _attraction_view(mv, cm, op.goal)
    kmax = _kmax(cm, op, pp)
    start_cost = float(att[op.start] + cm.c_rep[op.t0][op.start])
    if op.start == op.goal:
        return Plan(op.op_id, np.array([[op.t0, *op.start]], dtype=np.int64), start_cost, "exact")

    # On a small static map the whole-grid DP over the free cells stops about as early without
    # the upper bounds (measured on fig2: 957 vs 967 steps for 100 operations), and their greedy
    # run and breadth-first search would cost more than they save.
    small = mv.static and nx * ny <= _WHOLE_GRID_CELLS
    # Upper bound from the greedy path, when it exists (it is feasible for (6) too).
    ub = math.inf
    if not small:
        try:
            ub = _greedy(cm, op, pp, mv, att, kmax, diagnose=False)[1]
        except (_NoGreedyPath, PlanningError):
            pass
    # Admissible lower bound of the cost still to come from each cell: at least n_more more
    # cells (the fewest moves to the goal), each costing c_min plus its attraction, which is at
    # least k_att · max(0, |x − x^g| − s·l) at the s-th of them.
    hops = None if small else mv.hops_to(op.goal)
    if hops is None:
        n_more = np.ceil(dist / pp.l - 1e-12)
    else:
        n_more = hops
        ub = min(ub, _hop_path_cost(cm, op, mv, att, kmax))
    c_min = _c_min(cm, op.t0, kmax)
    # lb = n·c_min + k_att·s·(|x − x^g| − l·(s + 1)/2), s = min(n, ⌊|x − x^g|/l⌋); inf where n is
    # (unreachable). In place: n_more is this call's own array.
    s_star = np.minimum(n_more, _floor_dist_view(mv, cm, op.goal, pp.l))
    lb = n_more
    lb *= c_min
    part = s_star + 1.0
    part *= -pp.l / 2
    part += dist
    part *= s_star
    part *= cm.params.k_att
    lb += part
    tol = 1e-9
    if small:
        return _exact_free_cells(cm, op, mv, att, lb, ub, start_cost, kmax, tol)

    r = mv.r
    off = mv.offsets
    shifts = [(r - int(dx), r - int(dy)) for dx, dy in off.tolist()]  # V[y − o] in the padded table
    n_off = len(shifts)
    dest_pen = mv.dest_penalty()
    plain = mv.plain
    swept = [o for o in range(n_off) if o not in plain]
    V = np.full((nx + 2 * r, ny + 2 * r), np.inf)
    V[op.start[0] + r, op.start[1] + r] = start_cost
    box = (op.start[0], op.start[0] + 1, op.start[1], op.start[1] + 1)
    prev = box
    # V_k over its window, per step, for backtracking (predecessors are re-derived from V_{k-1})
    history: list[tuple[int, int, NDArray[np.float64]]] = [(op.start[0], op.start[1],
                                                           np.array([[start_cost]]))]
    best, best_k = math.inf, -1
    c_rep = cm.c_rep
    # C_att, +inf on red cells on a static map (the destination's penalty of the plain moves;
    # the other paths' penalties have it already): 0 or inf added to att, exactly as before
    att_step = att if dest_pen is None else att + dest_pen
    lim, lim_for = lb, math.nan  # bound·(1 + tol) + tol − lb, for the bound lim_for
    # V[y − o] for every cell y and move o: windows[y][src_i[o], src_j[o]] (a view, no copy)
    windows = np.lib.stride_tricks.sliding_window_view(V, (2 * r + 1, 2 * r + 1))
    src_i, src_j = r - off[:, 0], r - off[:, 1]
    for k in range(op.t0 + 1, kmax + 1):
        i0, i1 = max(0, box[0] - r), min(nx, box[1] + r)
        j0, j1 = max(0, box[2] - r), min(ny, box[3] + r)
        h, w = i1 - i0, j1 - j0
        if h * w <= _GATHER_CELLS:
            # small window: every move's source in one gather from the sliding-window view of V,
            # one addition, one reduction (numpy's per-call cost dominates at this size; min is
            # exact, so the order of the moves does not matter)
            gathered = windows[i0:i1, j0:j1, src_i, src_j]
            gathered += mv.penalty_by_cell(k)[i0:i1, j0:j1]
            vnew = gathered.min(axis=2)
        else:
            pen = mv.penalty(k)
            if dest_pen is not None:
                # static map: V is inf on red cells, so a plain move (no swept cell) is allowed
                # wherever its source is finite and its destination free: one pass a move, and
                # the destination's penalty once, with the attraction (att_step)
                a, b = shifts[0]
                vnew = V[i0 + a:i1 + a, j0 + b:j1 + b].copy()
                for o in plain[1:]:
                    a, b = shifts[o]
                    np.minimum(vnew, V[i0 + a:i1 + a, j0 + b:j1 + b], out=vnew)
                rest = swept
            else:
                vnew = V[i0 + r:i1 + r, j0 + r:j1 + r] + pen[0, i0:i1, j0:j1]  # offset (0, 0): stay
                rest = range(1, n_off)
            tmp = np.empty_like(vnew)
            for o in rest:
                a, b = shifts[o]
                np.add(V[i0 + a:i1 + a, j0 + b:j1 + b], pen[o, i0:i1, j0:j1], out=tmp)
                np.minimum(vnew, tmp, out=vnew)
        vnew += att_step[i0:i1, j0:j1]
        vnew += c_rep[k, i0:i1, j0:j1]
        bound = min(best, ub)
        if bound < math.inf:
            if bound != lim_for:  # the first bound and each cheaper arrival: a few times a plan
                lim, lim_for = (bound * (1 + tol) + tol) - lb, bound
            dead = vnew > lim[i0:i1, j0:j1]  # V + lb above the bound, or unreached (V inf; lim -inf where lb is)
        else:
            dead = np.isinf(vnew)
        np.copyto(vnew, np.inf, where=dead)
        gi, gj = op.goal[0] - i0, op.goal[1] - j0
        goal_in = 0 <= gi < h and 0 <= gj < w
        if goal_in:
            if vnew[gi, gj] < best:
                best, best_k = float(vnew[gi, gj]), k
            dead[gi, gj] = True  # a path through the goal only arrives later, dearer
        history.append((i0, j0, vnew))
        V[prev[0] + r:prev[1] + r, prev[2] + r:prev[3] + r] = np.inf
        win = V[i0 + r:i1 + r, j0 + r:j1 + r]
        win[...] = vnew
        if goal_in:
            win[gi, gj] = np.inf
        prev = (i0, i1, j0, j1)
        # the live cells' bounding box: first and last row and column with a live cell
        live_rows = ~dead.all(axis=1)
        a = int(live_rows.argmax())
        if not live_rows[a]:
            break
        live_cols = ~dead.all(axis=0)
        c = int(live_cols.argmax())
        box = (i0 + a, i1 - int(live_rows[::-1].argmax()), j0 + c, j1 - int(live_cols[::-1].argmax()))
    if best_k < 0:
        raise _diagnose(cm, op, mv, kmax)

    # Backtrack from the goal at best_k: the predecessor is an allowed source of least V_{k-1}
    # (ties: the first offset, as min over (value, offset) would take).
    path = [(best_k, op.goal[0], op.goal[1])]
    x = op.goal
    for k in range(best_k, op.t0, -1):
        i0, j0, win = history[k - 1 - op.t0]
        h, w = win.shape
        # plain Python: a dozen scalar look-ups cost less than the numpy calls that would vectorise them
        value, o = math.inf, None
        for dx, dy in mv.arrivals(x, k):
            a, b = x[0] - dx - i0, x[1] - dy - j0
            if 0 <= a < h and 0 <= b < w:
                v = win.item(a, b)
                if v < value:
                    value, o = v, (dx, dy)
        if o is None:
            raise PlanningError(f"{op.op_id}: internal error: no predecessor of {path[-1]} in the DP table")
        x = (x[0] - o[0], x[1] - o[1])
        path.append((k - 1, x[0], x[1]))
    path.reverse()
    if (path[0][1], path[0][2]) != op.start:
        raise PlanningError(f"{op.op_id}: internal error: backtracking ended at {path[0]} instead of the start")
    return Plan(op.op_id, np.array(path, dtype=np.int64), best, "exact")


def _exact_free_cells(cm: CostMap, op: Operation, mv: _Moves, att: NDArray[np.float64], lb: NDArray[np.float64],
                      ub: float, start_cost: float, kmax: int, tol: float) -> Plan:
    """:func:`plan_exact`'s DP on a small static map: V over the free cells only, every move's
    source gathered through the map's neighbour table (a disallowed move points at an inf
    sentinel), no window to follow. Same recursion, bounds and tie rule as the windowed DP."""
    free_i, free_j, pos, nbr = mv.free_cells()
    n_free = free_i.size
    att_f = att[free_i, free_j]
    lb_f = lb[free_i, free_j]
    goal = int(pos[op.goal])
    V = np.full(n_free + 1, np.inf)  # [n_free] is the sentinel
    V[pos[op.start]] = start_cost
    history = [V.copy()]
    best, best_k = math.inf, -1
    c_rep = cm.c_rep
    for k in range(op.t0 + 1, kmax + 1):
        vnew = np.empty(n_free + 1)
        body = vnew[:n_free]
        np.min(V[nbr], axis=0, out=body)
        body += att_f
        body += c_rep[k][free_i, free_j]
        body[body + lb_f > min(best, ub) * (1 + tol) + tol] = np.inf
        vnew[n_free] = np.inf
        if vnew[goal] < best:
            best, best_k = float(vnew[goal]), k
        history.append(vnew)
        V = vnew.copy()
        V[goal] = np.inf  # a path through the goal only arrives later, dearer
        if not V.min() < np.inf:
            break
    if best_k < 0:
        raise _diagnose(cm, op, mv, kmax)
    off = mv.offsets.tolist()
    path = [(best_k, op.goal[0], op.goal[1])]
    x = op.goal
    for k in range(best_k, op.t0, -1):
        o = int(np.argmin(history[k - 1 - op.t0][nbr[:, pos[x]]]))  # the first of equal values
        x = (x[0] - off[o][0], x[1] - off[o][1])
        path.append((k - 1, x[0], x[1]))
    path.reverse()
    if (path[0][1], path[0][2]) != op.start:
        raise PlanningError(f"{op.op_id}: internal error: backtracking ended at {path[0]} instead of the start")
    return Plan(op.op_id, np.array(path, dtype=np.int64), best, "exact")


def plan_exact_reference(cm: CostMap, op: Operation, pp: PlannerParams | None = None) -> Plan:
    """(6) by the plain dynamic programme: every move relaxed over the whole grid at every step,
    no bound, no window, no greedy path. The reference that :func:`plan_exact`'s pruning must
    agree with (tests and ``bench/plan_throughput.py``); not a planner of the ground station.

    It stops when every ``V_k`` is at least the best arrival so far: every C > 0, so no later
    arrival can be cheaper. Ties between predecessors go to the first offset, as in
    :func:`plan_exact`.
    """
    pp = pp or PlannerParams()
    _check(cm, op)
    mv = _moves_for(cm, pp)
    nx, ny = cm.airspace.grid.nx, cm.airspace.grid.ny
    att = attraction((nx, ny), op.goal, cm.params.k_att)
    kmax = _kmax(cm, op, pp)
    r, off = mv.r, mv.offsets
    V = np.full((nx + 2 * r, ny + 2 * r), np.inf)
    inner = V[r:r + nx, r:r + ny]
    inner[op.start] = float(att[op.start] + cm.c_rep[op.t0][op.start])
    tables = [inner.copy()]
    best, best_k = (float(inner[op.start]), op.t0) if op.start == op.goal else (math.inf, -1)
    for k in range(op.t0 + 1, kmax + 1):
        if best_k >= 0 and inner.min() >= best:
            break
        pen = mv.penalty(k)
        vnew = np.full((nx, ny), np.inf)
        for o, (dx, dy) in enumerate(off.tolist()):
            np.minimum(vnew, V[r - dx:r - dx + nx, r - dy:r - dy + ny] + pen[o], out=vnew)
        vnew += att
        vnew += cm.c_rep[k]
        tables.append(vnew)
        if vnew[op.goal] < best:
            best, best_k = float(vnew[op.goal]), k
        inner[...] = vnew
        if not np.isfinite(vnew).any():
            break
    if best_k < 0:
        raise _diagnose(cm, op, mv, kmax)
    path = [(best_k, op.goal[0], op.goal[1])]
    x = op.goal
    for k in range(best_k, op.t0, -1):
        allowed = mv.at(k)
        cand = [(float(tables[k - 1 - op.t0][x[0] - dx, x[1] - dy]), o)
                for o, (dx, dy) in enumerate(off.tolist())
                if 0 <= x[0] - dx < nx and 0 <= x[1] - dy < ny and allowed[o, x[0], x[1]]]
        _, o = min(cand)
        x = (x[0] - int(off[o, 0]), x[1] - int(off[o, 1]))
        path.append((k - 1, x[0], x[1]))
    path.reverse()
    return Plan(op.op_id, np.array(path, dtype=np.int64), best, "exact")


#: Windows of at most this many cells relax all moves in one gather (fewer numpy calls); larger
#: ones move by move (less memory traffic). Measured on the Berlin and fig2 grids.
_GATHER_CELLS = 1000
#: Static grids of at most this many cells run :func:`_exact_free_cells`: following the live
#: cells' bounding box and computing the upper bounds cost more than they save there (fig2's 30 × 30).
_WHOLE_GRID_CELLS = 1600


PLANNERS: dict[str, Callable[..., Plan]] = {"exact": plan_exact, "greedy": plan_greedy}


def _planner(name: str) -> Callable[..., Plan]:
    try:
        return PLANNERS[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r}; choose from {sorted(PLANNERS)}") from None


def plan_operation(cm: CostMap, op: Operation, planner: str = "exact", pp: PlannerParams | None = None) -> Plan:
    """Plan one operation with the named planner (``"exact"`` or ``"greedy"``)."""
    return _planner(planner)(cm, op, pp)


def plan_sequence(cm: CostMap, ops: Iterable[Operation], *, planner: str = "exact",
                  pp: PlannerParams | None = None, fallback: str | None = None,
                  on_result: Callable[[Plan | PlanFailure], None] | None = None) -> list[Plan | PlanFailure]:
    """Plan operations one after another on the recursively updated map (Section III-C).

    Each plan is added to the demand (and C_rep) before the next is planned. When ``planner``
    stalls and ``fallback`` names another planner, that one plans the operation on the same map
    (the plan's ``planner`` field says which did). An operation that cannot be planned is
    recorded as a :class:`PlanFailure` and adds no demand.
    """
    pp = pp or PlannerParams()
    first = _planner(planner)
    second = None if fallback is None else _planner(fallback)
    mv = _moves_for(cm, pp)
    out: list[Plan | PlanFailure] = []
    for op in ops:
        result: Plan | PlanFailure
        try:
            try:
                result = first(cm, op, pp, _mv=mv)
            except PlannerStalled:
                if second is None:
                    raise
                result = second(cm, op, pp, _mv=mv)
            cm.add_plan(result.cells)
        except PlanningError as exc:
            result = PlanFailure(op.op_id, exc)
        out.append(result)
        if on_result is not None:
            on_result(result)
    return out
