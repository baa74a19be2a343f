"""The report of real flights (4 simulated copters over UDP, tests/io/test_executor_flight.py): the
flown cells it reads from the tracks are the very cells the executor's conformance monitor checked."""

from __future__ import annotations

import numpy as np
import pytest
from test_executor_flight import _fly

from mission.scenario import load_scenario
from utm_gcs.demo_data import DemoOp, DemoRun
from utm_gcs.report import write_report

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def demo_run_of(reports, plans) -> DemoRun:
    ops = [DemoOp(r.op_id, operator="operator", status=r.status, reason=r.reason, cells=p.cells,
                  system_id=r.system_id, steps_total=r.steps_total, steps_in_cell=r.steps_in_cell,
                  max_schedule_error_s=r.max_schedule_error_s, track=np.asarray(r.track), zeta=np.asarray(r.zeta))
           for r, p in zip(reports, plans)]
    return DemoRun(load_scenario("fig1"), ops, settings={"planner": "exact", "speedup": 8, "theta_s": 8.0})


@pytest.mark.parametrize("kind", ["wind and noise", "one vehicle stuck"])
async def test_the_report_reads_the_cells_the_conformance_monitor_checked(kind, tmp_path) -> None:
    if kind == "wind and noise":
        reports, _, plans = await _fly("guided", wind=3.0, noise=0.3)
    else:
        reports, _, plans = await _fly("guided", wind=0.0, noise=0.0, hold=(2, 60.0), theta_s=8.0)
    s = write_report(demo_run_of(reports, plans), tmp_path)
    for row, rep in zip(s["operations"], reports):
        assert (row["track_steps"], row["track_steps_in_cell"]) == (rep.steps_total, rep.steps_in_cell), rep.op_id
    if kind == "one vehicle stuck":
        stuck = s["operations"][1]
        assert stuck["status"] == "aborted" and stuck["track_steps"] < stuck["planned_steps"]
        assert s["congestion"]["flown"]["cumulative"] < s["congestion"]["planned"]["cumulative"]
    assert s["totals"]["conformance"] == sum(r.steps_in_cell for r in reports) / sum(r.steps_total for r in reports)
