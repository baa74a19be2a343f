"""Memory of failed plans: a PlanFailure keeps its reason, not the planner's frames (issue 13)."""

from __future__ import annotations

import gc
import tracemalloc

import numpy as np

from mission.airspace import Airspace, Zone
from mission.costmap import CostMap
from mission.grid import Grid
from mission.params import PlannerParams
from mission.planners import Operation, PlanFailure, plan_sequence


def _pocket_map(n_steps: int = 120) -> CostMap:
    """A 48 × 48 map with a U-shaped wall open to the west: greedy (7) heading east stalls in it."""
    zones = np.zeros((48, 48), np.uint8)
    zones[20:30, 18] = Zone.RED
    zones[20:30, 30] = Zone.RED
    zones[30, 18:31] = Zone.RED
    return CostMap(Airspace(Grid(48, 48, n_steps), zones, rho=1, q_max=2))


def _traced_after(cm: CostMap, ops: list[Operation], planner: str, pp: PlannerParams,
                  keep: list) -> int:
    keep.extend(plan_sequence(cm, ops, planner=planner, pp=pp))
    gc.collect()
    return tracemalloc.get_traced_memory()[0]


def _growth_per_failure(planner: str, pp: PlannerParams, make_op) -> tuple[float, list]:
    cm = _pocket_map()
    keep: list = []
    tracemalloc.start()
    try:
        first = _traced_after(cm, [make_op(k) for k in range(50)], planner, pp, keep)
        last = _traced_after(cm, [make_op(k) for k in range(50, 350)], planner, pp, keep)
    finally:
        tracemalloc.stop()
    assert all(isinstance(r, PlanFailure) for r in keep)
    assert cm.airspace.d.sum() == 0  # failures add no demand
    return (last - first) / 300, keep


def test_raw_greedy_stalls_keep_memory_flat() -> None:
    # each operation starts inside the pocket, east of it lies the goal: (7) walks into the wall
    pp = PlannerParams(stall_steps=12)
    per_failure, results = _growth_per_failure("greedy", pp,
                                               lambda k: Operation(f"g{k}", k % 100, (24, 24), (24, 40)))
    assert {type(r.error).__name__ for r in results} == {"PlannerStalled"}
    assert all(r.error.__traceback__ is None for r in results)
    # the result objects and their messages stay (~0.9 KB each), the planner's frames do not
    # (~5 KB a stall when the traceback was kept)
    assert per_failure < 2_000, per_failure


def test_exact_horizon_failures_keep_memory_flat() -> None:
    # the goal lies 30 cells away and the horizon allows 5 steps: the DP runs, then fails
    pp = PlannerParams(horizon=5)
    per_failure, results = _growth_per_failure("exact", pp,
                                               lambda k: Operation(f"e{k}", k % 100, (5, 5), (5, 35)))
    assert {r.error.cause for r in results} == {"horizon"}
    assert all(r.error.__traceback__ is None and r.error.__context__ is None for r in results)
    # ~0.8 KB each; ~139 KB with the traceback, which held the DP table and its history windows
    assert per_failure < 2_000, per_failure
