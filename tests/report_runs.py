"""DemoRuns built from real plans without flying, for the report tests (no mocks).

Each "track" samples the planned cells' centres at the step times and, between them, the straight
line from one centre to the next, so the first sample at or after t_j is exactly the centre of x_j
and the flown cells equal the planned ones.
"""

from __future__ import annotations

import numpy as np

from mission.planners import Plan, plan_sequence
from mission.scenario import load_scenario
from utm_gcs.demo_data import DemoOp, DemoRun

SAMPLES_PER_STEP = 4


def centre_track(grid, cells: np.ndarray, *, n_steps: int | None = None) -> np.ndarray:
    """(n, 3) rows (t s, east m, north m) along the plan's cell centres, optionally only its first steps."""
    c = cells[:n_steps]
    xy = grid.cell_center_enu(c[:, 1:])
    t = grid.step_time_s(c[:, 0])
    f = np.arange(SAMPLES_PER_STEP) / SAMPLES_PER_STEP
    seg_t = (t[:-1, None] + f * grid.dt_s).reshape(-1)
    seg_xy = (xy[:-1, None, :] + f[None, :, None] * (xy[1:] - xy[:-1])[:, None, :]).reshape(-1, 2)
    return np.column_stack([np.r_[seg_t, t[-1]], np.vstack([seg_xy, xy[-1:]])])


def demo_run(name: str = "fig1", *, abort: dict[str, int] | None = None, reject: dict[str, str] | None = None,
             baselines: bool = True) -> DemoRun:
    """Plan ``name`` (exact planner, RFTT) and "fly" every plan along its cell centres.

    ``abort`` maps op id → how many of its plan steps its track reaches (it is then "aborted"); ``reject`` maps op
    id → reason (the op is "rejected", its plan dropped, as if the ANSP had refused it).
    """
    abort, reject = abort or {}, reject or {}
    sc = load_scenario(name)
    g = sc.grid
    results = plan_sequence(sc.costmap(), sc.operations, planner="exact")
    ops = []
    for n, r in enumerate(results):
        if r.op_id in reject or not isinstance(r, Plan):
            ops.append(DemoOp(r.op_id, operator=f"operator-{n % 3}", status="rejected",
                              reason=reject.get(r.op_id) or getattr(r, "reason", "")))
            continue
        until = abort.get(r.op_id)
        track = centre_track(g, r.cells, n_steps=until)
        checked = r.cells[:until]
        t = track[:, 0]
        zeta = np.column_stack([t, t + 0.3 * np.sin(t / (7.0 * g.dt_s) + n) + 0.05 * n])
        ops.append(DemoOp(r.op_id, operator=f"operator-{n % 3}", system_id=n + 1, cells=r.cells,
                          status="completed" if until is None else "aborted",
                          reason="" if until is None else f"off schedule by more than θ after {until} steps",
                          steps_total=len(checked), steps_in_cell=len(checked),
                          max_schedule_error_s=float(np.abs(zeta[:, 1] - t).max()), track=track, zeta=zeta))
    base = {}
    if baselines:
        for mode in ("zones-only", "time-collapsed"):
            res = plan_sequence(sc.costmap(mode), sc.operations, planner="exact")
            base[mode] = [p.cells for p in res if isinstance(p, Plan)]
    return DemoRun(
        sc,
        ops,
        settings={"scenario": name, "planner": "exact", "speedup": 10.0, "seed": 0, "theta_s": 10.0},
        baseline=base,
        stats={"wall_s": 1.5, "ansp_seq": len(ops)},
    )
