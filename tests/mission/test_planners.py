"""Planners: exact (6) against brute-force enumeration, exact ≤ greedy (7), and every failure cause."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from mission.airspace import Airspace, Zone
from mission.costmap import CostMap, attraction
from mission.errors import InfeasiblePlan, PlannerStalled
from mission.grid import Grid
from mission.params import CostParams, PlannerParams
from mission.planners import Operation, Plan, PlanFailure, moves, plan_exact, plan_greedy, plan_sequence

R = Zone.RED


def _costmap(zones, n_steps=30, rho=1, q_max=2, params=None, mode="rftt") -> CostMap:
    zones = np.asarray(zones, dtype=np.uint8)
    g = Grid(zones.shape[-2], zones.shape[-1], n_steps)
    return CostMap(Airspace(g, zones, rho=rho, q_max=q_max), params, mode=mode)


def _random_costmap(rng, nx, ny, n_steps, n_plans, red_p=0.15) -> CostMap:
    zones = rng.choice([0, 1, 2], size=(nx, ny), p=[0.55, 0.45 - red_p, red_p]).astype(np.uint8)
    cm = _costmap(zones, n_steps)
    free = np.argwhere(zones != R)
    for _ in range(n_plans):
        k0 = int(rng.integers(0, n_steps - 6))
        n = int(rng.integers(2, 6))
        idx = free[rng.integers(0, len(free), n)]
        cm.add_plan(np.column_stack([np.arange(k0, k0 + n), idx]))
    return cm


def _path_cost(cm: CostMap, cells: np.ndarray, goal) -> float:
    att = attraction(cm.airspace.grid.shape[1:], goal, cm.params.k_att)
    return float(sum(att[i, j] + cm.c_rep[k, i, j] for k, i, j in cells))


def _brute_force(cm: CostMap, op: Operation, l: float, max_len: int) -> float:
    """min over every feasible path of (6), by enumeration of all move sequences up to max_len steps."""
    off, swept = moves(l)
    red = cm.airspace.zones[0] == R
    nx, ny = red.shape
    best = math.inf

    def ok(x, o):
        y = (x[0] + off[o][0], x[1] + off[o][1])
        if not (0 <= y[0] < nx and 0 <= y[1] < ny) or red[y]:
            return None
        for s in swept[o]:
            c = (x[0] + s[0], x[1] + s[1])
            if not (0 <= c[0] < nx and 0 <= c[1] < ny) or red[c]:
                return None
        return y

    for n in range(0, max_len + 1):
        for seq in itertools.product(range(len(off)), repeat=n):
            x = op.start
            cells = [(op.t0, *x)]
            for s, o in enumerate(seq):
                x = ok(x, o)
                if x is None:
                    break
                cells.append((op.t0 + s + 1, *x))
            else:
                if x == op.goal and (n == 0 or cells[-2][1:] != op.goal):
                    best = min(best, _path_cost(cm, np.array(cells), op.goal))
    return best


@pytest.mark.parametrize("seed", range(4))
def test_exact_equals_brute_force_enumeration_on_tiny_grids(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cm = _random_costmap(rng, 3, 3, 12, n_plans=5, red_p=0.1)
    free = np.argwhere(cm.airspace.zones[0] != R)
    a, b = free[rng.choice(len(free), 2, replace=False)]
    op = Operation("t", int(rng.integers(0, 3)), tuple(a), tuple(b))
    pp = PlannerParams(l=1.0)
    try:
        plan = plan_exact(cm, op, pp)
    except InfeasiblePlan:
        assert _brute_force(cm, op, 1.0, 6) == math.inf
        return
    assert plan.cost == pytest.approx(_brute_force(cm, op, 1.0, 6), rel=1e-12)
    assert plan.cost == pytest.approx(_path_cost(cm, plan.cells, op.goal), rel=1e-12)


@pytest.mark.parametrize("seed", range(30))
def test_exact_never_costs_more_than_greedy(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    cm = _random_costmap(rng, 14, 12, 60, n_plans=30)
    free = np.argwhere(cm.airspace.zones[0] != R)
    for n in range(5):
        a, b = free[rng.choice(len(free), 2, replace=False)]
        op = Operation(f"o{n}", int(rng.integers(0, 10)), tuple(a), tuple(b))
        try:
            greedy = plan_greedy(cm, op)
        except (InfeasiblePlan, PlannerStalled):
            continue
        exact = plan_exact(cm, op)
        assert exact.cost <= greedy.cost * (1 + 1e-12)
        assert exact.cost == pytest.approx(_path_cost(cm, exact.cells, op.goal), rel=1e-12)
        _assert_feasible(cm, exact, op, 2.0)
        _assert_feasible(cm, greedy, op, 2.0)


def _assert_feasible(cm: CostMap, plan: Plan, op: Operation, l: float) -> None:
    c = plan.cells
    assert tuple(c[0]) == (op.t0, *op.start) and tuple(c[-1, 1:]) == op.goal
    assert np.all(np.diff(c[:, 0]) == 1)
    assert np.all(np.hypot(*np.diff(c[:, 1:], axis=0).T) <= l + 1e-12)
    assert not np.any(cm.airspace.zones[c[:, 0], c[:, 1], c[:, 2]] == R)
    off, swept = moves(l)
    lookup = {tuple(o): s for o, s in zip(off.tolist(), swept)}
    for (k, i, j), (_, i2, j2) in zip(c[:-1], c[1:]):
        for sx, sy in lookup[(i2 - i, j2 - j)]:
            assert cm.airspace.zones[k, i + sx, j + sy] != R, f"segment {(i, j)}->{(i2, j2)} touches red"


def test_greedy_follows_rule_7_step_by_step() -> None:
    cm = _costmap(np.zeros((10, 10)), 40)
    cm.add_plan(np.array([[k, 5, 5] for k in range(0, 40)]))  # a hovering vehicle in the middle
    op = Operation("g", 0, (1, 5), (9, 5))
    plan = plan_greedy(cm, op)
    off, _ = moves(2)
    for (_k, i, j), (k2, i2, j2) in zip(plan.cells[:-1], plan.cells[1:]):
        c = cm.cost_slice(k2, op.goal)
        cand = [(i + dx, j + dy) for dx, dy in off if 0 <= i + dx < 10 and 0 <= j + dy < 10]
        assert c[i2, j2] == min(c[x] for x in cand)


def test_plans_avoid_red_and_corner_cuts() -> None:
    zones = np.zeros((7, 7), np.uint8)
    zones[3, 0:6] = R  # a wall with one gap at the top
    cm = _costmap(zones, 40)
    op = Operation("w", 0, (1, 1), (5, 1))
    for fn in (plan_exact,):  # greedy stalls at this wall (a local minimum of (7))
        plan = fn(cm, op)
        _assert_feasible(cm, plan, op, 2.0)
        # with l = 2 a jump over the one-cell wall is not allowed: the path goes through the gap
        assert plan.cells[:, 2].max() >= 5
    loose = plan_exact(cm, op, PlannerParams(no_corner_cut=False))
    assert loose.n_steps < plan_exact(cm, op).n_steps  # jumping the wall is shorter


@pytest.mark.parametrize(
    ("op", "cause"),
    [
        (Operation("a", 0, (-1, 0), (4, 4)), "start-outside"),
        (Operation("b", 0, (0, 0), (4, 9)), "goal-outside"),
        (Operation("c", 0, (2, 2), (4, 4)), "start-red"),
        (Operation("d", 0, (0, 0), (2, 2)), "goal-red"),
        (Operation("e", 99, (0, 0), (4, 4)), "start-time"),
        (Operation("f", 0, (0, 0), (4, 0)), "unreachable"),
    ],
)
@pytest.mark.parametrize("planner", [plan_exact, plan_greedy])
def test_infeasible_operations_name_their_cause(op: Operation, cause: str, planner) -> None:
    zones = np.zeros((5, 5), np.uint8)
    zones[2, 2] = R
    zones[3:5, 0:2] = R
    zones[4, 0] = 0  # a free cell boxed in by red
    zones[4, 1] = R
    zones[3, 0] = R
    zones[3, 1] = R
    cm = _costmap(zones, 20)
    with pytest.raises(InfeasiblePlan) as info:
        planner(cm, op)
    assert info.value.cause == cause
    assert op.op_id in str(info.value)


def test_horizon_too_short_is_reported_as_horizon() -> None:
    cm = _costmap(np.zeros((20, 3)), 50)
    op = Operation("h", 0, (0, 1), (19, 1))
    for planner in (plan_exact, plan_greedy):
        with pytest.raises(InfeasiblePlan) as info:
            planner(cm, op, PlannerParams(horizon=5))
        assert info.value.cause == "horizon"
    late = Operation("late", 45, (0, 1), (19, 1))  # the grid ends before it can arrive
    with pytest.raises(InfeasiblePlan, match="by step 49") as info:
        plan_exact(cm, late)
    assert info.value.cause == "horizon"


def _u_pocket() -> tuple[CostMap, Operation]:
    """A U-shaped red pocket facing the start: rule (7) walks into it and can go no closer."""
    zones = np.zeros((15, 15), np.uint8)
    zones[9, 3:12] = R
    zones[5:10, 3] = R
    zones[5:10, 11] = R
    return _costmap(zones, 200), Operation("u", 0, (6, 7), (13, 7))


def test_greedy_stall_is_reported_not_looped() -> None:
    cm, op = _u_pocket()
    with pytest.raises(PlannerStalled) as info:
        plan_greedy(cm, op, PlannerParams(stall_steps=8))
    assert info.value.steps == 8
    plan = plan_exact(cm, op)  # the exact planner finds the way around
    _assert_feasible(cm, plan, op, 2.0)


def test_sequential_planning_adds_each_plan_before_the_next() -> None:
    cm = _costmap(np.zeros((12, 12)), 60, rho=1, q_max=1)
    ops = [Operation(f"s{n}", 0, (0, 6), (11, 6)) for n in range(3)] + [Operation("bad", 0, (0, 0), (0, 99))]
    results = plan_sequence(cm, ops, planner="exact")
    assert isinstance(results[-1], PlanFailure) and "goal-outside" in results[-1].reason
    plans = [r for r in results if isinstance(r, Plan)]
    assert len(plans) == 3
    assert cm.airspace.d.sum() == sum(p.n_steps for p in plans)
    # the later operations see the earlier ones: identical requests get different paths or times
    assert not np.array_equal(plans[0].cells, plans[1].cells)
    assert plans[1].cost > plans[0].cost


def test_time_varying_red_zone_is_waited_out() -> None:
    g = Grid(9, 3, 40)
    zones = np.zeros(g.shape, np.uint8)
    zones[0:12, 4, :] = R  # the whole column is red for the first 12 steps
    cm = CostMap(Airspace(g, zones, rho=1, q_max=2), CostParams())
    op = Operation("tv", 0, (0, 1), (8, 1))
    plan = plan_exact(cm, op)
    on_red_column = plan.cells[plan.cells[:, 1] == 4]
    assert np.all(on_red_column[:, 0] >= 12)
    beyond = plan.cells[plan.cells[:, 1] >= 5]
    assert beyond[0, 0] >= 13  # a jump over column 4 must start at step 12 or later
    assert plan.cells[11, 1] <= 3  # it waited before the column opened


def test_sequence_falls_back_to_exact_when_greedy_stalls() -> None:
    cm, op = _u_pocket()
    raw = plan_sequence(cm, [op], planner="greedy", pp=PlannerParams(stall_steps=8))
    assert isinstance(raw[0], PlanFailure) and "PlannerStalled" in raw[0].reason
    assert cm.airspace.d.sum() == 0  # a failure adds no demand
    rescued = plan_sequence(cm, [op], planner="greedy", pp=PlannerParams(stall_steps=8), fallback="exact")
    assert isinstance(rescued[0], Plan) and rescued[0].planner == "exact"
    assert cm.airspace.d.sum() == rescued[0].n_steps


def test_unreachable_goal_is_known_before_planning() -> None:
    zones = np.zeros((12, 12), np.uint8)
    zones[6, :] = R  # two halves
    cm = _costmap(zones, 100)
    op = Operation("x", 0, (2, 2), (10, 2))
    for planner in (plan_exact, plan_greedy):
        with pytest.raises(InfeasiblePlan) as info:
            planner(cm, op)
        assert info.value.cause == "unreachable"
