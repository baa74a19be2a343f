"""The paper's planning experiments (Fig. 1 and Fig. 2): every planner × cost-map mode × seed.

For each run the operations are planned in order on the recursively updated map (Section
III-C) and the congestion metrics of docs/architecture.md are measured on the resulting demand. With the
greedy planner an operation on which rule (7) stalls is planned by the exact planner on the same
map (``fallbacks`` counts them), so that every mode flies the same N operations and their
congestion can be compared; pass ``fallback=None`` for the raw rule.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.costmap import Mode
from mission.metrics import airspace_metrics
from mission.planners import Plan, PlanFailure, plan_sequence
from mission.scenario import Scenario, load_scenario

__all__ = ["PaperExperiment", "run_paper_experiment", "MODES", "PLANNERS"]

MODES = tuple(m.value for m in Mode)
PLANNERS = ("greedy", "exact")


@dataclass
class PaperExperiment:
    """The outcome of :func:`run_paper_experiment`: ``summary`` (what summary.json holds) and figures."""

    summary: dict[str, Any]
    figures: list[Path] = field(default_factory=list)


def _mean(rows: list[dict[str, Any]], key: str) -> float:
    return float(np.mean([r[key] for r in rows]))


def run_paper_experiment(scenario: str | Path, *, seeds: int, out_dir: Path,
                         planners: Sequence[str] = PLANNERS, modes: Sequence[str] = MODES,
                         fallback: str | None = "exact",
                         on_progress: Callable[[str, int, int], None] | None = None) -> PaperExperiment:
    """Run the experiment, write ``out_dir/summary.json`` and PNG figures, and return them.

    ``on_progress(label, done, total)`` is called after every planned operation.
    """
    if seeds < 1:
        raise ValueError("seeds must be >= 1")
    base = load_scenario(scenario)
    seed_list = list(range(seeds)) if base.random is not None else [0]
    out_dir.mkdir(parents=True, exist_ok=True)
    n_ops = len(base.operations)
    total = len(seed_list) * len(planners) * len(modes) * n_ops
    done = 0
    rows: list[dict[str, Any]] = []
    curves: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    paths: dict[tuple[str, str], list[np.ndarray]] = {}
    for seed in seed_list:
        sc: Scenario = base.with_seed(seed)
        ops = sc.operations
        for planner in planners:
            for mode in modes:
                cm = sc.costmap(mode)
                label = f"{sc.name} seed {seed} {planner} {mode}"

                def tick(_: Plan | PlanFailure, label: str = label) -> None:
                    nonlocal done
                    done += 1
                    if on_progress is not None:
                        on_progress(label, done, total)

                t0 = time.perf_counter()
                results = plan_sequence(cm, ops, planner=planner, pp=sc.planner,
                                        fallback=fallback if planner != fallback else None, on_result=tick)
                seconds = time.perf_counter() - t0
                plans = [r for r in results if isinstance(r, Plan)]
                m = airspace_metrics(cm.airspace)
                lengths = [p.n_steps - 1 for p in plans]
                dist = [float(np.hypot(*np.diff(p.cells[:, 1:], axis=0).T).sum()) * sc.grid.cell_m for p in plans]
                rows.append({"planner": planner, "mode": mode, "seed": seed, **m.scalars(),
                             "mean_path_steps": float(np.mean(lengths)) if lengths else 0.0,
                             "mean_path_m": float(np.mean(dist)) if dist else 0.0,
                             "planning_s": seconds, "planned": len(plans), "failed": len(results) - len(plans),
                             "fallbacks": sum(p.planner != planner for p in plans)})
                curves.setdefault((planner, mode), []).append(
                    {"cumulative": m.cumulative_per_step, "maximum": m.maximum_per_step})
                if seed == seed_list[0]:
                    paths[(planner, mode)] = [p.cells for p in plans]

    means = []
    for planner in planners:
        for mode in modes:
            sel = [r for r in rows if r["planner"] == planner and r["mode"] == mode]
            means.append({"planner": planner, "mode": mode, "seeds": len(sel),
                          **{k: _mean(sel, k) for k in ("cumulative", "maximum", "overload", "mean_path_steps",
                                                        "mean_path_m", "planning_s", "planned", "failed",
                                                        "fallbacks")}})
    checks = {}
    for planner in planners:
        on = next((m for m in means if m["planner"] == planner and m["mode"] == "rftt"), None)
        if on is None:
            continue
        for m in means:
            if m["planner"] == planner and m["mode"] != "rftt":
                checks[f"{planner}: rftt vs {m['mode']}"] = {
                    "lower_maximum": on["maximum"] < m["maximum"], "fewer_overloads": on["overload"] < m["overload"],
                    "lower_cumulative": on["cumulative"] < m["cumulative"]}
    summary = {"scenario": base.to_dict(), "seeds": seed_list, "fallback": fallback, "rows": rows, "means": means,
               "checks": checks}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))

    from utm_gcs.figures import plot_congestion_curves, plot_zone_paths

    figures = []
    params = f"N={n_ops}, ρ={base.rho}, q_max={base.q_max}, l={base.planner.l:g}, m={base.cost.m}"
    for planner in planners:
        panels = {f"{mode}": paths[(planner, mode)] for mode in modes}
        figures.append(plot_zone_paths(out_dir / f"{base.name}_paths_{planner}.png", base.zones[0], base.grid.cell_m,
                                       panels, title=f"{base.name}: planned paths, {planner} planner, seed "
                                                     f"{seed_list[0]} ({params})"))
        mean_curves = {mode: {k: np.mean([c[k] for c in curves[(planner, mode)]], axis=0)
                              for k in ("cumulative", "maximum")} for mode in modes}
        figures.append(plot_congestion_curves(out_dir / f"{base.name}_congestion_{planner}.png", base.grid.dt_s,
                                              mean_curves, title=f"{base.name}: congestion over time, {planner} "
                                                                 f"planner, mean of {len(seed_list)} seed(s) "
                                                                 f"({params})"))
    return PaperExperiment(summary=summary, figures=figures)
