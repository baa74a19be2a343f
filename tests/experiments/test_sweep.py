"""The traffic-density sweep on a tiny configuration: it covers what it says, reproduces the fig2
experiment at the fig2 point, finds the onset of overloads, and draws its figure."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from utm_gcs.cli import Environment, ExitStatus, main
from utm_gcs.experiments.paper import run_paper_experiment
from utm_gcs.experiments.sweep import SweepConfig, markdown_tables, run_sweep

TINY = SweepConfig(n_values=(100, 300), capacities=((5, 10), (1, 2)), planners=("exact",),
                   modes=("rftt", "zones-only", "time-collapsed"), collapsed_max_n=100, seeds=1, m_values=(1, 2),
                   red_repulsion_values=(0.5,))


@pytest.fixture(scope="module")
def swept(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("sweep")
    return out, run_sweep(TINY, out)


def test_the_sweep_runs_every_point_it_names_and_no_other(swept) -> None:
    out, summary = swept
    keys = [(r["n"], r["rho"], r["q_max"], r["planner"], r["mode"], r["seed"]) for r in summary["rows"]]
    assert sorted(keys) == sorted(TINY.runs())
    assert ("time-collapsed" in {k[4] for k in keys if k[0] == 100}) and all(k[4] != "time-collapsed"
                                                                            for k in keys if k[0] == 300)
    assert all(r["planned"] == r["n"] for r in summary["rows"])  # the exact planner plans every operation
    assert {(r["m"], r["red_repulsion"], r["mode"]) for r in summary["sensitivity"]} == {
        (m, 0.5, mode) for m in (1, 2) for mode in ("rftt", "zones-only")}
    assert json.loads((out / "summary.json").read_text())["rows"] == summary["rows"]
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_at_the_fig2_point_the_sweep_equals_the_fig2_experiment(swept, tmp_path: Path) -> None:
    _, summary = swept
    fig2 = run_paper_experiment("fig2", seeds=1, out_dir=tmp_path, planners=("exact",), modes=("rftt", "zones-only"))
    for mode in ("rftt", "zones-only"):
        mine = next(r for r in summary["rows"] if (r["n"], r["rho"], r["mode"]) == (100, 5, mode))
        theirs = next(r for r in fig2.summary["rows"] if r["mode"] == mode)
        assert (mine["overload"], mine["maximum"]) == (theirs["overload"], theirs["maximum"])
        assert mine["cumulative"] == pytest.approx(theirs["cumulative"], rel=1e-12)
    # and the m = 1, red_repulsion = 0.5 sensitivity point is the shipped fig2 setting itself
    sens = next(r for r in summary["sensitivity"] if (r["m"], r["red_repulsion"], r["mode"]) == (1, 0.5, "rftt"))
    rftt = next(r for r in summary["rows"] if (r["n"], r["rho"], r["mode"]) == (100, 5, "rftt"))
    assert sens["cumulative"] == pytest.approx(rftt["cumulative"], rel=1e-12)


def test_more_traffic_in_less_capacity_overloads_and_the_onset_is_reported(swept) -> None:
    _, summary = swept
    rows = summary["rows"]
    zo = {(r["n"], r["rho"]): r for r in rows if r["mode"] == "zones-only"}
    assert zo[(300, 1)]["overload"] > zo[(100, 5)]["overload"] == 0
    assert zo[(300, 1)]["cumulative"] > zo[(100, 1)]["cumulative"]
    low = next(o for o in summary["onset"] if o["rho"] == 1)
    assert low["first_overload"] is not None and low["first_overload"]["n"] in (100, 300)
    table = markdown_tables(summary)
    assert "| 5, 10 | 100 | exact | rftt |" in table and "| 1 | 0.5 |" in table


def test_cli_sweep_refuses_zero_seeds(tmp_path: Path) -> None:
    out, err = io.StringIO(), io.StringIO()
    status = main(["experiment", "sweep", "--seeds", "0", "--out", str(tmp_path)], Environment(stdout=out, stderr=err))
    assert status is ExitStatus.USAGE and "--seeds must be at least 1" in err.getvalue()
