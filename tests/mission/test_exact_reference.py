"""The pruned, windowed exact planner (6) against the plain full-grid dynamic programme.

plan_exact prunes with a greedy and a fewest-moves upper bound, an admissible lower bound and a
window around the live cells; plan_exact_reference relaxes every move over the whole grid at
every step. Their costs must agree to 1e-12 and their paths be the same or of equal cost (6).
"""

from __future__ import annotations

import numpy as np
import pytest

from mission.airspace import Airspace, Zone
from mission.costmap import CostMap, attraction
from mission.errors import InfeasiblePlan
from mission.grid import Grid
from mission.params import PlannerParams
from mission import planners
from mission.planners import Operation, plan_exact, plan_exact_reference
from mission.scenario import load_scenario


def _cost_6(cm: CostMap, cells: np.ndarray, goal) -> float:
    """Σ_j C(π^j) of (6), summed cell by cell from (5)."""
    att = attraction(cm.airspace.grid.shape[1:], goal, cm.params.k_att)
    return float(sum(att[i, j] + cm.c_rep[k, i, j] for k, i, j in cells))


def _assert_same(cm: CostMap, op: Operation, pp: PlannerParams) -> None:
    try:
        ref = plan_exact_reference(cm, op, pp)
    except InfeasiblePlan as exc:
        with pytest.raises(InfeasiblePlan) as info:
            plan_exact(cm, op, pp)
        assert info.value.cause == exc.cause
        return
    fast = plan_exact(cm, op, pp)
    assert fast.cost == pytest.approx(ref.cost, rel=1e-12)
    if not np.array_equal(fast.cells, ref.cells):  # an equal-cost tie
        assert _cost_6(cm, fast.cells, op.goal) == pytest.approx(ref.cost, rel=1e-12)
    assert _cost_6(cm, ref.cells, op.goal) == pytest.approx(ref.cost, rel=1e-12)


def test_reference_by_hand_on_a_corridor() -> None:
    # 1 × 4 corridor, l = 1: the only path walks 0 → 3 in three steps; its cost (6) is the sum of
    # C_att + C_rep over the four cells it holds, each C_att = k_att · (3 − i)
    cm = CostMap(Airspace(Grid(1, 4, 10), np.zeros((1, 4), np.uint8), rho=1, q_max=2))
    op = Operation("c", 2, (0, 0), (0, 3))
    ref = plan_exact_reference(cm, op, PlannerParams(l=1.0))
    assert ref.cells.tolist() == [[2, 0, 0], [3, 0, 1], [4, 0, 2], [5, 0, 3]]
    expect = sum(cm.params.k_att * (3 - j) + cm.c_rep[2 + j, 0, j] for j in range(4))
    assert ref.cost == pytest.approx(expect, rel=1e-12)
    assert plan_exact(cm, op, PlannerParams(l=1.0)).cost == pytest.approx(expect, rel=1e-12)


def test_fig2_sequence_matches_the_plain_dp(dp_path: str) -> None:
    sc = load_scenario("fig2")
    cm = sc.costmap()
    for op in sc.operations:
        _assert_same(cm, op, sc.planner)
        cm.add_plan(plan_exact(cm, op, sc.planner).cells)  # the map fills as in Section III-C


#: plan_exact's three relaxations: the free-cell DP of small static maps, the window with one
#: gather per step, the window move by move
PATHS = {"free-cells": {}, "window-gather": {"_WHOLE_GRID_CELLS": 0},
         "window-by-move": {"_WHOLE_GRID_CELLS": 0, "_GATHER_CELLS": 0}}


@pytest.fixture(params=sorted(PATHS))
def dp_path(request, monkeypatch) -> str:
    for name, value in PATHS[request.param].items():
        monkeypatch.setattr(planners, name, value)
    return request.param


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("no_corner_cut", [True, False])
def test_random_maps_with_moving_red_match_the_plain_dp(seed: int, no_corner_cut: bool, dp_path: str) -> None:
    rng = np.random.default_rng(500 + seed)
    nx, ny, n_steps = 16, 13, 70
    zones = np.broadcast_to(rng.choice([0, 1, 2], size=(nx, ny), p=[0.6, 0.28, 0.12]).astype(np.uint8),
                            (n_steps, nx, ny)).copy()
    if seed % 2:  # a red block that comes and goes: the time-varying path of the planners
        zones[10:30, 5:9, 3:8] = Zone.RED
    cm = CostMap(Airspace(Grid(nx, ny, n_steps), zones, rho=1, q_max=2))
    free = np.argwhere(zones[0] != Zone.RED)
    pp = PlannerParams(l=2.0, no_corner_cut=no_corner_cut, horizon=40)
    for n in range(6):
        a, b = free[rng.choice(len(free), 2, replace=False)]
        op = Operation(f"r{n}", int(rng.integers(0, 20)), tuple(a), tuple(b))
        _assert_same(cm, op, pp)
        try:
            cm.add_plan(plan_exact(cm, op, pp).cells)
        except InfeasiblePlan:
            pass
