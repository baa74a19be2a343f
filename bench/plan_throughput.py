"""Planning throughput and memory of the airspace core (issues 2 and 13), printed as JSON.

Every figure is given in CPU time (``time.process_time``) beside wall time, with the machine's
load average: the machine is shared, and wall time there measures the neighbours as much as us.
Each baseline is measured in the same run and its ratio printed.

1. C_rep update after one operation on the 30 × 30 × 500 fig2 grid: incremental stamp vs full
   recompute (target ratio >= 200x, results equal).
2. fig2, 100 operations in sequence: each planner with the incremental cost map beside the naive
   baseline that recomputes C_rep in full after every operation (target < 1 s each); and the
   exact planner (6) per operation against the plain full-grid DP ``plan_exact_reference`` on
   the same maps (target: faster; costs equal to 1e-12).
3. The shipped Berlin street map (mission/data/mapf), 128 × 128 × 2,000 and 256 × 256 × 2,000, l = 2, horizon 190:
   operations per CPU-second of each planner (targets: exact >= 150 at 128², >= 50 at 256²;
   greedy >= 1,000 at 128²), setup time and peak RSS (<= 2 GB at 256²), and, on the first
   operations, plan_exact against plan_exact_reference (ratio and cost agreement). Starts and
   goals are drawn from the main street network; greedy runs raw (its stalls are counted).
4. Raw greedy on 256 × 256 × 500: the RSS after each third of the operations, most of which
   fail (target: flat; a failure used to keep its planner's frames, ~0.5 MB at 256²).

Each grid runs in a child process, so that its peak RSS is its own.

Run: python bench/plan_throughput.py [--n 10000] [--n256 2000] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
BERLIN = ROOT / "mission" / "data" / "mapf" / "Berlin_1_256.map"


class _Clock:
    """CPU and wall seconds of a block."""

    def __enter__(self) -> _Clock:
        self.cpu0, self.wall0 = time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self.cpu = time.process_time() - self.cpu0
        self.wall = time.perf_counter() - self.wall0


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _rss_mb() -> float:
    """Current resident set size (Linux), MB."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _best_of(fn, repeat: int) -> tuple[float, float]:
    """Least CPU and least wall seconds of ``repeat`` calls."""
    cpu = wall = float("inf")
    for _ in range(repeat):
        with _Clock() as c:
            fn()
        cpu, wall = min(cpu, c.cpu), min(wall, c.wall)
    return cpu, wall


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

    inc_cpu, inc_wall = (t / 2 for t in _best_of(incremental, 20))  # one add (or one remove)
    cm.add_plan(plan)
    inc = cm.c_rep.copy()
    full_cpu, full_wall = _best_of(cm.recompute, 5)
    rel = float(np.max(np.abs(inc - cm.c_rep) / np.abs(cm.c_rep)))
    return {"grid": list(sc.grid.shape), "plan_cells": int(len(plan)), "incremental_cpu_s": inc_cpu,
            "incremental_wall_s": inc_wall, "full_cpu_s": full_cpu, "full_wall_s": full_wall,
            "ratio_cpu": full_cpu / inc_cpu, "target_ratio": 200, "max_rel_diff": rel, "equal_1e-9": rel <= 1e-9}


def bench_fig2() -> dict:
    from mission.planners import Plan, plan_exact, plan_exact_reference, plan_sequence
    from mission.scenario import load_scenario

    sc = load_scenario("fig2")
    out: dict = {"load": _load()}
    for planner in ("greedy", "exact"):
        for incremental in (True, False):
            with _Clock() as c:
                cm = sc.costmap(incremental=incremental)
                res = plan_sequence(cm, sc.operations, planner=planner, pp=sc.planner,
                                    fallback="exact" if planner == "greedy" else None)
            key = f"{planner}_{'incremental' if incremental else 'naive_full_recompute'}"
            out[f"{key}_cpu_s"], out[f"{key}_wall_s"] = c.cpu, c.wall
            out[f"{planner}_planned"] = sum(isinstance(r, Plan) for r in res)
        out[f"{planner}_speedup_vs_naive_cpu"] = (out[f"{planner}_naive_full_recompute_cpu_s"]
                                                  / out[f"{planner}_incremental_cpu_s"])
    out["target_s"] = 1.0
    # exact (6) against the plain full-grid DP, operation by operation on the filling map
    cm = sc.costmap()
    fast_cpu = fast_wall = ref_cpu = ref_wall = 0.0
    worst = 0.0
    for op in sc.operations:
        with _Clock() as c:
            p = plan_exact(cm, op, sc.planner)
        fast_cpu, fast_wall = fast_cpu + c.cpu, fast_wall + c.wall
        with _Clock() as c:
            q = plan_exact_reference(cm, op, sc.planner)
        ref_cpu, ref_wall = ref_cpu + c.cpu, ref_wall + c.wall
        worst = max(worst, abs(p.cost - q.cost) / q.cost)
        cm.add_plan(p.cells)
    n = len(sc.operations)
    out["exact_vs_plain_dp"] = {
        "ops": n,
        "exact_cpu_ms_per_op": 1e3 * fast_cpu / n,
        "exact_wall_ms_per_op": 1e3 * fast_wall / n,
        "plain_dp_cpu_ms_per_op": 1e3 * ref_cpu / n,
        "plain_dp_wall_ms_per_op": 1e3 * ref_wall / n,
        "ratio_cpu": ref_cpu / fast_cpu,
        "max_rel_cost_diff": worst,
        "target": "ratio > 1",
    }
    return out


def _berlin(size: int, n_steps: int):
    from mission.airspace import Airspace
    from mission.costmap import CostMap
    from mission.grid import Grid
    from mission.zonemaps import zones_from_movingai

    zones = zones_from_movingai(BERLIN, window=(0, 0, size, size))
    grid = Grid(size, size, n_steps, cell_m=10.0, dt_s=5.0)
    with _Clock() as c:
        cm = CostMap(Airspace(grid, zones, rho=2, q_max=4))
    return zones, cm, c


def street_operations(zones, n: int, last_start: int, reach: int | None = None) -> list:
    """``n`` operations (seed 0) between random cells of the main street network (the largest
    4-connected free region of ``zones``), starting before step ``last_start``; with ``reach``, each
    goal is at most that many cells (Chebyshev, and at least a third of it) from its start."""
    from scipy.ndimage import label

    from mission.airspace import Zone
    from mission.planners import Operation

    rng = np.random.default_rng(0)
    labels, _ = label(zones != Zone.RED)
    main_region = np.argmax(np.bincount(labels.ravel())[1:]) + 1
    free = np.argwhere(labels == main_region)
    ops = []
    for k in range(n):
        a, b = free[rng.choice(len(free), 2, replace=False)]
        if reach is not None:
            d = np.abs(free - a).max(axis=1)
            near = free[(d <= reach) & (d >= reach // 3)]
            b = near[rng.integers(len(near))]
        ops.append(Operation(f"b{k}", int(rng.integers(0, last_start)), (int(a[0]), int(a[1])),
                             (int(b[0]), int(b[1]))))
    return ops


def _causes(res) -> dict[str, int]:
    from mission.planners import PlanFailure

    causes: dict[str, int] = {}
    for r in res:
        if isinstance(r, PlanFailure):
            cause = getattr(r.error, "cause", None) or type(r.error).__name__
            causes[cause] = causes.get(cause, 0) + 1
    return causes


def big_grid(planner: str, n: int, size: int, n_ref: int) -> dict:
    """One planner on the Berlin size² × 2000 grid (run in a child process)."""
    from mission.params import PlannerParams
    from mission.planners import Plan, plan_exact, plan_exact_reference, plan_sequence

    zones, cm, setup = _berlin(size, 2000)
    setup_peak = _peak_mb()
    ops = street_operations(zones, n, 1800)
    pp = PlannerParams(l=2.0, horizon=190)
    out = {"planner": planner, "grid": list(cm.airspace.grid.shape), "n": n, "load_before": _load(),
           "setup_cpu_s": setup.cpu, "setup_wall_s": setup.wall, "setup_peak_rss_mb": setup_peak}
    if planner == "exact" and n_ref:
        # baseline in the same run: the plain full-grid DP on the first n_ref operations
        fast = ref = 0.0
        worst = 0.0
        for op in ops[:n_ref]:
            with _Clock() as c:
                p = plan_exact(cm, op, pp)
            fast += c.cpu
            with _Clock() as c:
                q = plan_exact_reference(cm, op, pp)
            ref += c.cpu
            worst = max(worst, abs(p.cost - q.cost) / q.cost)
            cm.add_plan(p.cells)
        ops = ops[n_ref:]
        out["vs_plain_dp"] = {"ops": n_ref, "exact_cpu_ms_per_op": 1e3 * fast / n_ref,
                              "plain_dp_cpu_ms_per_op": 1e3 * ref / n_ref, "ratio_cpu": ref / fast,
                              "max_rel_cost_diff": worst}
    with _Clock() as c:
        res = plan_sequence(cm, ops, planner=planner, pp=pp)
    planned = [r for r in res if isinstance(r, Plan)]
    out.update({"ops_timed": len(ops), "plan_cpu_s": c.cpu, "plan_wall_s": c.wall,
                "ops_per_cpu_s": len(ops) / c.cpu, "ops_per_wall_s": len(ops) / c.wall, "planned": len(planned),
                "not_planned_by_cause": _causes(res),
                "mean_plan_steps": float(np.mean([p.n_steps for p in planned])) if planned else 0.0,
                "peak_rss_mb": _peak_mb(), "load_after": _load(),
                "target_ops_per_cpu_s": {("exact", 128): 150, ("exact", 256): 50}.get((planner, size), 1000),
                "target_peak_mb": 2048})
    return out


def greedy_failures(n: int) -> dict:
    """Raw greedy on Berlin 256² × 500: RSS after each third of the operations (child process)."""
    from mission.params import PlannerParams
    from mission.planners import Plan, plan_sequence

    zones, cm, setup = _berlin(256, 500)
    ops = street_operations(zones, n, 300)
    pp = PlannerParams(l=2.0, horizon=190)
    rss = [_rss_mb()]
    kept: list = []
    failures = [0]
    with _Clock() as c:
        for part in np.array_split(np.arange(n), 3):
            kept.extend(plan_sequence(cm, [ops[i] for i in part], planner="greedy", pp=pp))
            rss.append(_rss_mb())
            failures.append(sum(not isinstance(r, Plan) for r in kept))
    return {"grid": list(cm.airspace.grid.shape), "n": n, "load": _load(), "setup_cpu_s": setup.cpu,
            "plan_cpu_s": c.cpu, "plan_wall_s": c.wall, "ops_per_cpu_s": n / c.cpu,
            "failures_after_each_third": failures[1:], "rss_mb_before_and_after_each_third": rss,
            "rss_growth_kb_per_failure": 1024 * (rss[-1] - rss[1]) / max(1, failures[-1] - failures[1]),
            "not_planned_by_cause": _causes(kept), "target": "flat RSS"}


def _child(*args: str) -> dict:
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, check=True)
    return json.loads(proc.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000, help="operations on the 128² grid")
    ap.add_argument("--n256", type=int, default=2_000, help="operations on the 256² grid")
    ap.add_argument("--n-fail", type=int, default=3_000, help="raw greedy operations on 256² × 500")
    ap.add_argument("--quick", action="store_true", help="1,000 / 300 / 900 operations")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--size", type=int, default=128, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.quick:
        args.n, args.n256, args.n_fail = 1000, 300, 900
    if args.child == "failures":
        print(json.dumps(greedy_failures(args.n_fail)))
        return
    if args.child:
        n = args.n if args.size == 128 else args.n256
        print(json.dumps(big_grid(args.child, n, args.size, n_ref=20 if args.child == "exact" else 0)))
        return
    result = {"machine": {"cpus": os.cpu_count(), "load_at_start": _load()},
              "update_after_one_operation": bench_update(), "fig2": bench_fig2(), "berlin": []}
    for planner, size in (("greedy", 128), ("exact", 128), ("exact", 256)):
        result["berlin"].append(_child("--child", planner, "--size", str(size), "--n", str(args.n),
                                       "--n256", str(args.n256)))
    result["raw_greedy_failures_256x256x500"] = _child("--child", "failures", "--n-fail", str(args.n_fail))
    result["machine"]["load_at_end"] = _load()
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
