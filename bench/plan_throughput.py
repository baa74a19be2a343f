"""Planning throughput of the airspace core (issue 2 targets), printed as JSON.

1. C_rep update after one operation on the 30 × 30 × 500 fig2 grid: incremental stamp vs full
   recompute (target ratio >= 200x, results equal).
2. Total time to plan the fig2 scenario (100 operations) with each planner, beside the naive
   baseline that recomputes C_rep in full after every operation (target < 1 s each).
3. Operations per second and peak memory planning N operations (default 10,000) on a
   128 × 128 × 2,000 grid cut from the shipped Berlin street map (mission/data/mapf) (target >= 100 ops/s
   with each planner, <= 2 GB). Each planner runs in its own process so its peak RSS is its own.
   Starts and goals are drawn from the main street network; the greedy rule runs raw here (its
   stalls in the real street map are counted, not re-planned).

Run: python bench/plan_throughput.py [--n 10000] [--quick]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BERLIN = ROOT / "mission" / "data" / "mapf" / "Berlin_1_256.map"


def _best_of(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_update() -> dict:
    from mission.planners import plan_exact
    from mission.scenario import load_scenario

    sc = load_scenario("fig2")
    cm = sc.costmap()
    ops = sc.operations
    for op in ops[:50]:  # a realistic, partly loaded map
        cm.add_plan(plan_exact(cm, op, sc.planner).cells)
    plan = plan_exact(cm, ops[50], sc.planner).cells

    def incremental() -> None:
        cm.add_plan(plan)
        cm.remove_plan(plan)

    t_inc = _best_of(incremental, 20) / 2  # one add (or one remove)
    cm.add_plan(plan)
    inc = cm.c_rep.copy()
    t_full = _best_of(cm.recompute, 5)
    rel = float(np.max(np.abs(inc - cm.c_rep) / np.abs(cm.c_rep)))
    return {"grid": list(sc.grid.shape), "plan_cells": int(len(plan)), "incremental_s": t_inc, "full_s": t_full,
            "ratio": t_full / t_inc, "target_ratio": 200, "max_rel_diff": rel, "equal_1e-9": rel <= 1e-9}


def bench_fig2() -> dict:
    from mission.planners import Plan, plan_sequence
    from mission.scenario import load_scenario

    sc = load_scenario("fig2")
    out = {}
    for planner in ("greedy", "exact"):
        for incremental in (True, False):
            def run():
                cm = sc.costmap(incremental=incremental)
                res = plan_sequence(cm, sc.operations, planner=planner, pp=sc.planner,
                                    fallback="exact" if planner == "greedy" else None)
                return cm, res

            t = time.perf_counter()
            cm, res = run()
            secs = time.perf_counter() - t
            key = f"{planner}_{'incremental' if incremental else 'naive_full_recompute'}_s"
            out[key] = secs
            out[f"{planner}_planned"] = sum(isinstance(r, Plan) for r in res)
        out[f"{planner}_speedup_vs_naive"] = out[f"{planner}_naive_full_recompute_s"] / out[f"{planner}_incremental_s"]
    out["target_s"] = 1.0
    return out


def big_grid(planner: str, n: int) -> dict:
    """One planner on the 128 × 128 × 2000 grid (run in a child process)."""
    from mission.airspace import Airspace, Zone
    from mission.costmap import CostMap
    from mission.grid import Grid
    from mission.params import PlannerParams
    from mission.planners import Operation, Plan, plan_sequence
    from mission.zonemaps import zones_from_movingai

    zones = zones_from_movingai(BERLIN, window=(0, 0, 128, 128))
    grid = Grid(128, 128, 2000, cell_m=10.0, dt_s=5.0)
    t = time.perf_counter()
    cm = CostMap(Airspace(grid, zones, rho=2, q_max=4))
    setup = time.perf_counter() - t
    rng = np.random.default_rng(0)
    # operations start and end in the main street network (its largest 4-connected free region)
    from scipy.ndimage import label

    labels, _ = label(zones != Zone.RED)
    main_region = np.argmax(np.bincount(labels.ravel())[1:]) + 1
    free = np.argwhere(labels == main_region)
    ops = []
    for k in range(n):
        a, b = free[rng.choice(len(free), 2, replace=False)]
        ops.append(Operation(f"b{k}", int(rng.integers(0, 1800)), tuple(a), tuple(b)))
    t = time.perf_counter()
    res = plan_sequence(cm, ops, planner=planner, pp=PlannerParams(l=2.0, horizon=190))
    secs = time.perf_counter() - t
    planned = [r for r in res if isinstance(r, Plan)]
    causes: dict[str, int] = {}
    for r in res:
        if not isinstance(r, Plan):
            cause = getattr(r.error, "cause", None) or type(r.error).__name__
            causes[cause] = causes.get(cause, 0) + 1
    return {"planner": planner, "grid": list(grid.shape), "n": n, "setup_s": setup, "plan_s": secs,
            "ops_per_s": n / secs, "planned": len(planned), "not_planned_by_cause": causes,
            "mean_plan_steps": float(np.mean([p.n_steps for p in planned])) if planned else 0.0,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "target_ops_per_s": 100, "target_peak_mb": 2048}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000, help="operations on the big grid")
    ap.add_argument("--quick", action="store_true", help="1,000 operations on the big grid")
    ap.add_argument("--child", choices=("greedy", "exact"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    n = 1000 if args.quick else args.n
    if args.child:
        print(json.dumps(big_grid(args.child, n)))
        return
    result = {"update_after_one_operation": bench_update(), "fig2_total": bench_fig2(), "big_grid": []}
    for planner in ("greedy", "exact"):
        proc = subprocess.run([sys.executable, __file__, "--child", planner, "--n", str(n)], capture_output=True,
                              text=True, check=True)
        result["big_grid"].append(json.loads(proc.stdout))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
