"""Tiles of the grid, each with its own log and sequencer: how many operations cross tiles, and
what that does to throughput and to stale retries. Prints one JSON line per workload and tile size.

The workloads are planned for real, one after another on the recursively updated map with the
exact planner (so paths bend around each other as in operation): fig2-dense (30 × 30 × 500, its
600 operations) and the shipped Berlin street map (128 × 128 × 400, l = 2, ``--berlin-ops``
random operations between cells of its main street network, starts uniform over 0..150), and
the 256 × 256 × 400 Berlin map with *local* trips (each goal 8-24 cells from its start, the
regime an airspace larger than one sequencer is split for).

For each tile size T (square tiles of T × T cells, all time steps) and each operation:

* ``tiles_cells``: the tiles its plan cells lie in;
* ``tiles_reserve``: the tiles its influence region lies in (its cells widened by the kernel
  support of the stale rule, what the ANSP checks a plan against). This is the set a plan must
  reserve in, in tile order: an event in a neighbouring tile can make the plan stale.

Figures per tile size: the fraction of operations whose cells cross a tile border, the fraction
that must reserve in more than one tile, the mean number of tiles reserved, and two modelled
consequences (the model's assumptions are in docs/scaling.md):

* ``speedup``: throughput relative to one sequencer with the same per-sequencer capacity, when
  each reservation costs its tile one decision: ``n_ops / max_t reservations(t)`` (the busiest tile
  bounds the whole);
* ``stale_rate``: the fraction of first attempts that the stale rule rejects when an operation is
  decided ``w × speedup × (1 + (k − 1) / 2)`` events after the state it planned on (``--window``
  w: the events one sequencer commits while an operator plans; more tiles commit more events in
  that time; each extra tile reserved adds half a planning time). The conflicts are computed
  exactly with the ANSP's own influence regions and footprints.

Usage: ``python bench/tile_sim.py [--berlin-ops 300] [--window 10]`` (~1 minute; ``--quick``:
fig2-dense only, 150 operations).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mission.airspace import Zone  # noqa: E402
from mission.costmap import CostMap  # noqa: E402
from mission.planners import Operation, Plan, plan_operation  # noqa: E402
from mission.scenario import Scenario, load_scenario, parse_scenario  # noqa: E402
from mission.zonemaps import zones_from_movingai  # noqa: E402
from utm_gcs.ansp import Ansp  # noqa: E402
from utm_gcs.ansp.messages import OperationAccepted  # noqa: E402
from plan_throughput import street_operations  # noqa: E402  (bench/ is the script's folder)

ROOT = Path(__file__).resolve().parent.parent
BERLIN = ROOT / "mission" / "data" / "mapf" / "Berlin_1_256.map"
MAX_GAP = 10_000  # "no earlier conflict" (farther back than any window)


def berlin(size: int = 128, n_steps: int = 400) -> Scenario:
    zones = zones_from_movingai(BERLIN, window=(0, 0, size, size))
    letters = {int(Zone.GREEN): "G", int(Zone.YELLOW): "Y", int(Zone.RED): "R"}
    rows = ["".join(letters[int(zones[i, j])] for i in range(size)) for j in reversed(range(size))]
    return parse_scenario({"grid": {"nx": size, "ny": size, "n_steps": n_steps, "cell_m": 10.0, "dt_s": 5.0},
                           "zones": {"rows": rows}, "capacity": {"rho": 2, "q_max": 4}, "params": {},
                           "planner": {"l": 2}, "random": {"n": 1, "seed": 0, "t0_max": 10}}, name="berlin128")


def berlin_operations(sc: Scenario, n: int, last_start: int = 150, reach: int | None = None) -> list[Operation]:
    """``n`` operations between random cells of the main street network (plan_throughput's workload);
    with ``reach``, each goal is at most that many cells (Chebyshev) from its start (local trips)."""
    return street_operations(sc.zones if sc.zones.ndim == 2 else sc.zones[0], n, last_start, reach)


def plan_all(sc: Scenario, ops: list[Operation]) -> list[Plan]:
    """The operations planned one after another on the recursively updated map (failures skipped)."""
    cm = CostMap(sc.airspace(), sc.cost)
    plans = []
    for op in ops:
        try:
            plan = plan_operation(cm, op, "exact", sc.planner)
        except Exception:  # noqa: BLE001 - an infeasible operation is simply not part of the workload
            continue
        cm.add_plan(plan.cells)
        plans.append(plan)
    return plans


def conflicts(sc: Scenario, plans: list[Plan]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Per plan, in order: how many events back the latest earlier plan whose footprint meets its
    influence region is (``gap``: stale for any window larger than it), and the (x, y) columns of
    its influence region."""
    ansp = Ansp(sc)
    footprints: list[np.ndarray] = []
    gaps = np.full(len(plans), MAX_GAP, dtype=np.int64)
    regions = []
    shape = sc.grid.shape
    for n, plan in enumerate(plans):
        mask = ansp.influence(plan.cells)
        for back, fp in enumerate(reversed(footprints)):
            if mask[fp].any():
                gaps[n] = back
                break
        k_i_j = np.unravel_index(np.flatnonzero(mask), shape)
        regions.append(np.unique(np.stack(k_i_j[1:], axis=1), axis=0))
        ev = OperationAccepted(n + 1, f"o{n}", "sim", plan.cells)
        footprints.append(ansp.ledger.footprint(ev))
        ansp.apply(ev)
    return gaps, regions


def tile_figures(plans: list[Plan], gaps: np.ndarray, regions: list[np.ndarray], nx: int, ny: int, size: int,
                 window: float) -> dict:
    per_x = -(-nx // size)
    cells_k = np.array([len(np.unique((p.cells[:, 1] // size) * per_x + p.cells[:, 2] // size)) for p in plans])
    reserve = [np.unique((r[:, 0] // size) * per_x + r[:, 1] // size) for r in regions]
    k = np.array([len(t) for t in reserve])
    load = np.bincount(np.concatenate(reserve), minlength=per_x * -(-ny // size))
    speedup = len(plans) / load.max()
    stale = gaps < window * speedup * (1 + (k - 1) / 2)
    return {
        "tile": size,
        "tiles": int(per_x * -(-ny // size)),
        "cross_cells": round(float(np.mean(cells_k > 1)), 3),
        "cross_reserve": round(float(np.mean(k > 1)), 3),
        "mean_tiles_reserved": round(float(k.mean()), 2),
        "speedup": round(float(speedup), 2),
        "stale_rate": round(float(stale.mean()), 3),
        "stale_rate_one_tile_window": round(float(np.mean(gaps < window * (1 + (k - 1) / 2))), 3),
    }


def run(name: str, sc: Scenario, ops: list[Operation], sizes: list[int], window: float) -> list[dict]:
    t0, c0 = time.monotonic(), time.process_time()
    plans = plan_all(sc, ops)
    gaps, regions = conflicts(sc, plans)
    out = []
    for size in sizes:
        row = {"workload": name, "ops": len(plans), **tile_figures(plans, gaps, regions, sc.grid.nx, sc.grid.ny,
                                                                     size, window)}
        out.append(row)
    cpu, wall = time.process_time() - c0, time.monotonic() - t0
    for row in out:
        row.update(cpu_s=round(cpu, 1), wall_s=round(wall, 1), loadavg=[round(x, 2) for x in os.getloadavg()])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--berlin-ops", type=int, default=300)
    p.add_argument("--window", type=float, default=10.0, help="events one sequencer commits while an operator plans")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args()
    dense = load_scenario("fig2-dense")
    ops = list(dense.operations)[:150 if args.quick else None]
    for row in run("fig2-dense", dense, ops, [30, 15, 10, 6, 5], args.window):
        print(json.dumps(row), flush=True)
    if not args.quick:
        sc = berlin()
        for row in run("berlin-128", sc, berlin_operations(sc, args.berlin_ops), [128, 64, 32, 16, 8], args.window):
            print(json.dumps(row), flush=True)
        sc = berlin(256)
        for row in run("berlin-256-local", sc, berlin_operations(sc, args.berlin_ops, reach=24),
                       [256, 128, 64, 32, 16], args.window):
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
