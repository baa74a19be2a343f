"""The traffic-density sweep: at which density does the time dimension of the cost map (RFTT) matter?

At fig2's paper settings (N = 100, ρ = 5, q_max = 10) RFTT ties with the zones-only baseline: no
mode overloads any cell. This experiment plans the fig2 map with N from 100 to 1,000 random
operations (Section IV's generator), at the paper's capacity and at a lower one, with both planners
and the cost-map modes, over a few seeds, and records overloads, maximum and cumulative congestion.
A second part varies, at the fig2 point itself, the two parameters the paper leaves open: m (the
temporal half-width of the kernel of (5)) and ``red_repulsion`` (the finite source a red cell is in
(5)).

Bounded to a few minutes on 2 cores: the time-collapsed baseline recomputes its whole repulsion
field after every plan (its demand is summed over all steps), about 40 s per run at N = 1,000, so
it is swept only up to ``collapsed_max_n`` operations.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mission.metrics import airspace_metrics
from mission.planners import Plan, plan_sequence
from mission.scenario import Scenario, load_scenario

__all__ = ["SweepConfig", "run_sweep", "markdown_tables"]


@dataclass(frozen=True)
class SweepConfig:
    """What the sweep covers (defaults: the documented run, a few minutes on 2 cores)."""

    scenario: str = "fig2"
    n_values: tuple[int, ...] = (100, 200, 400, 700, 1000)
    capacities: tuple[tuple[int, int], ...] = ((5, 10), (2, 4))     # (ρ, q_max): the paper's, and lower
    planners: tuple[str, ...] = ("greedy", "exact")
    modes: tuple[str, ...] = ("rftt", "zones-only", "time-collapsed")
    collapsed_max_n: int = 200
    seeds: int = 2
    m_values: tuple[int, ...] = (1, 2, 3)                              # sensitivity, at the scenario's own N, ρ, q_max
    red_repulsion_values: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0)

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ValueError("seeds must be at least 1")
        if not self.n_values or min(self.n_values) < 1:
            raise ValueError(f"n_values must be positive operation counts, got {self.n_values}")
        if "rftt" not in self.modes:
            raise ValueError("the sweep compares against rftt: modes must include it")

    def runs(self) -> list[tuple[int, int, int, str, str, int]]:
        """Every (N, ρ, q_max, planner, mode, seed) of the density part."""
        return [(n, rho, q, planner, mode, seed) for (rho, q) in self.capacities for n in self.n_values
                for planner in self.planners for mode in self.modes for seed in range(self.seeds)
                if mode != "time-collapsed" or n <= self.collapsed_max_n]


def _plan(sc: Scenario, planner: str, mode: str) -> dict[str, Any]:
    cm = sc.costmap(mode)
    t0 = time.perf_counter()
    results = plan_sequence(cm, sc.operations, planner=planner, pp=sc.planner,
                            fallback="exact" if planner == "greedy" else None)
    m = airspace_metrics(cm.airspace)
    return {**m.scalars(), "planned": sum(isinstance(r, Plan) for r in results), "n": len(results),
            "planning_s": time.perf_counter() - t0}


def run_sweep(cfg: SweepConfig, out_dir: Path,
              on_progress: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """Run the sweep; write ``out_dir/summary.json`` and ``out_dir/sweep.png``; return the summary."""
    base = load_scenario(cfg.scenario)
    if base.random is None:
        raise ValueError(f"scenario {base.name} has no random operations to sweep over")
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = cfg.runs()
    sens = [(m, r, mode, seed) for m in cfg.m_values for r in cfg.red_repulsion_values
            for mode in ("rftt", "zones-only") for seed in range(cfg.seeds)]
    total, done = len(runs) + len(sens), 0

    def tick(label: str) -> None:
        nonlocal done
        done += 1
        if on_progress is not None:
            on_progress(label, done, total)

    rows = []
    for n, rho, q, planner, mode, seed in runs:
        sc = replace(base, rho=rho, q_max=q, random=replace(base.random, n=n, seed=seed))
        rows.append({"n": n, "rho": rho, "q_max": q, "planner": planner, "mode": mode, "seed": seed,
                     **_plan(sc, planner, mode)})
        tick(f"sweep N={n} ρ={rho} q_max={q} {planner} {mode} seed {seed}")
    sensitivity = []
    for m, red, mode, seed in sens:
        sc = replace(base, cost=replace(base.cost, m=m, red_repulsion=red), random=replace(base.random, seed=seed))
        sensitivity.append({"m": m, "red_repulsion": red, "mode": mode, "seed": seed, **_plan(sc, "exact", mode)})
        tick(f"sensitivity m={m} red_repulsion={red:g} {mode} seed {seed}")
    summary = {"config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}, "scenario": base.to_dict(),
               "rows": rows, "sensitivity": sensitivity, "onset": onset(rows)}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    plot_sweep(out_dir / "sweep.png", rows, cfg, title=f"{base.name} map ({base.grid.nx} × {base.grid.ny} cells, "
                                                       f"{base.grid.n_steps} steps): congestion against traffic "
                                                       f"density, mean of {cfg.seeds} seed(s), band = min to max")
    return summary


def _group(rows: Sequence[dict[str, Any]], **match: Any) -> list[dict[str, Any]]:
    return [r for r in rows if all(r[k] == v for k, v in match.items())]


def onset(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per capacity and planner: the smallest N at which zones-only overloads any cell (in the mean over
    seeds), and RFTT's overloads there."""
    out = []
    for rho, q in sorted({(r["rho"], r["q_max"]) for r in rows}, reverse=True):
        for planner in sorted({r["planner"] for r in rows}):
            first = None
            for n in sorted({r["n"] for r in rows}):
                zo = _group(rows, rho=rho, q_max=q, planner=planner, mode="zones-only", n=n)
                on = _group(rows, rho=rho, q_max=q, planner=planner, mode="rftt", n=n)
                if zo and on and np.mean([r["overload"] for r in zo]) > 0:
                    first = {"n": n, "zones_only_overload": float(np.mean([r["overload"] for r in zo])),
                             "rftt_overload": float(np.mean([r["overload"] for r in on]))}
                    break
            out.append({"rho": rho, "q_max": q, "planner": planner, "first_overload": first})
    return out


_COLORS = {"rftt": "C0", "zones-only": "C3", "time-collapsed": "C1"}
_STYLES = {"exact": "-", "greedy": "--"}


def plot_sweep(path: Path, rows: Sequence[dict[str, Any]], cfg: SweepConfig, *, title: str) -> Path:
    """Overloads, maximum and cumulative congestion against N: one column per capacity, one line per
    mode × planner (mean over seeds), a band from the lowest to the highest seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [("overload", "overloaded (t, x)\n(d > q)"), ("maximum", "maximum κ"),
               ("cumulative", "cumulative\nΣ κ(d,q) − κ(0,q)")]
    caps = list(cfg.capacities)
    fig, axes = plt.subplots(len(metrics), len(caps), figsize=(5.0 * len(caps) + 1.0, 8.4), squeeze=False,
                             sharex=True)
    for col, (rho, q) in enumerate(caps):
        for row, (key, label) in enumerate(metrics):
            ax = axes[row, col]
            for planner in cfg.planners:
                for mode in cfg.modes:
                    ns = sorted({r["n"] for r in _group(rows, rho=rho, q_max=q, planner=planner, mode=mode)})
                    if not ns:
                        continue
                    vals = [[r[key] for r in _group(rows, rho=rho, q_max=q, planner=planner, mode=mode, n=n)]
                            for n in ns]
                    mean = np.array([np.mean(v) for v in vals])
                    ax.plot(ns, mean, _STYLES.get(planner, "-"), marker="o", ms=3, color=_COLORS.get(mode),
                            label=f"{mode}, {planner}")
                    ax.fill_between(ns, [min(v) for v in vals], [max(v) for v in vals], color=_COLORS.get(mode),
                                    alpha=0.12, lw=0)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(label)
            if row == 0:
                ax.set_title(f"ρ = {rho}, q_max = {q}" + ("  (the paper's)" if (rho, q) == (5, 10) else ""),
                             fontsize=10)
            if row == len(metrics) - 1:
                ax.set_xlabel("operations N")
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(len(names), 3), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.035 * (1 + (len(names) - 1) // 3), 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def markdown_tables(summary: dict[str, Any]) -> str:
    """The density table (means over seeds) and the sensitivity table, as docs/experiments.md shows them."""
    rows, lines = summary["rows"], []
    lines += [
        "| ρ, q_max | N | planner | mode | overload | maximum κ | cumulative |",
        "|---|---:|---|---|---:|---:|---:|",
    ]
    keys = sorted({(r["rho"], r["q_max"], r["n"], r["planner"], r["mode"]) for r in rows},
                  key=lambda k: (-k[0], k[2], k[3], ("rftt", "zones-only", "time-collapsed").index(k[4])))
    for rho, q, n, planner, mode in keys:
        g = _group(rows, rho=rho, q_max=q, n=n, planner=planner, mode=mode)
        lines.append(f"| {rho}, {q} | {n} | {planner} | {mode} | {np.mean([r['overload'] for r in g]):.1f} | "
                     f"{np.mean([r['maximum'] for r in g]):.3f} | {np.mean([r['cumulative'] for r in g]):.1f} |")
    lines += [
        "",
        "| m | red_repulsion | RFTT overload / max κ / cumulative | zones-only overload / max κ / cumulative |",
        "|---:|---:|---|---|",
    ]
    sens = summary["sensitivity"]
    for m in sorted({r["m"] for r in sens}):
        for red in sorted({r["red_repulsion"] for r in sens}):
            cells = []
            for mode in ("rftt", "zones-only"):
                g = _group(sens, m=m, red_repulsion=red, mode=mode)
                cells.append(f"{np.mean([r['overload'] for r in g]):.1f} / {np.mean([r['maximum'] for r in g]):.3f}"
                             f" / {np.mean([r['cumulative'] for r in g]):.1f}")
            lines.append(f"| {m} | {red:g} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)
