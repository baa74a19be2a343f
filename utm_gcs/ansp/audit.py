"""Audit of an event log against the paper's sequential scheme (Section III-C).

Operators plan concurrently, but the stale rule of :mod:`utm_gcs.ansp.machine` promises that the
accepted plans are what a sequential run would have produced in acceptance order. This module
replays that sequential run and says where it differs.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from mission.metrics import airspace_metrics
from mission.planners import Operation, plan_operation
from mission.scenario import Scenario
from utm_gcs.ansp.ledger import Ledger

__all__ = ["ReplayReport", "sequential_replay"]


@dataclass(frozen=True)
class ReplayReport:
    """``order``: the op ids in acceptance order; ``differing``: those whose replayed plan is not the
    accepted one; ``same_demand``: d equal bit for bit; ``overload_replay`` and ``overload_log``: the
    overload counts (non-red (t, x) with d > q) of the replay and of the log."""

    order: tuple[str, ...]
    differing: tuple[str, ...]
    same_demand: bool
    overload_replay: int
    overload_log: int

    @property
    def ok(self) -> bool:
        return not self.differing and self.same_demand and self.overload_replay == self.overload_log


def sequential_replay(scenario: Scenario, ledger: Ledger, operations: Iterable[Operation], *,
                      planner: str = "exact") -> ReplayReport:
    """Plan the live operations of ``ledger`` one after another in acceptance order on a fresh map of
    ``scenario``, with ``planner``; ``operations`` gives their start, goal and t0 by op id."""
    by_id = {op.op_id: op for op in operations}
    order = tuple(sorted(ledger.ops, key=lambda o: ledger.ops[o].seq))
    cm = scenario.costmap("rftt")
    differing = []
    for op_id in order:
        plan = plan_operation(cm, by_id[op_id], planner, scenario.planner)
        if plan.cells.tolist() != ledger.ops[op_id].cells.tolist():
            differing.append(op_id)
        cm.add_plan(plan.cells)
    return ReplayReport(order, tuple(differing), cm.airspace.d.tobytes() == ledger.d.tobytes(),
                        airspace_metrics(cm.airspace).overload, airspace_metrics(ledger.airspace).overload)
