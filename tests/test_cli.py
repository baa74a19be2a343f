"""The utm-gcs command line: exit statuses, files written, one-sentence errors without tracebacks."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from utm_gcs.cli import Environment, ExitStatus, main


def run(*argv: str) -> tuple[ExitStatus, str, str]:
    out, err = io.StringIO(), io.StringIO()
    status = main(list(argv), Environment(stdout=out, stderr=err))
    return status, out.getvalue(), err.getvalue()


def test_plan_writes_plans_and_maps(tmp_path: Path) -> None:
    status, out, err = run("plan", "fig1", "--planner", "exact", "--out", str(tmp_path / "plans.json"),
                           "--maps", str(tmp_path / "maps.npz"))
    assert status is ExitStatus.SUCCESS, err
    doc = json.loads((tmp_path / "plans.json").read_text())
    assert [op["id"] for op in doc["operations"]] == ["a", "b", "c", "d"]
    for op in doc["operations"]:
        cells = np.array(op["cells"])
        assert op["status"] == "planned" and cells.shape[1] == 3
        assert cells[0].tolist() == [op["t0"], *op["start"]] and cells[-1, 1:].tolist() == op["goal"]
        assert op["cost"] > 0
    maps = np.load(tmp_path / "maps.npz")
    assert maps["d"].shape == maps["q"].shape == maps["kappa"].shape == maps["c_rep"].shape == (500, 30, 30)
    assert maps["d"].sum() == sum(len(op["cells"]) for op in doc["operations"])
    assert "planned 4 of 4" in out


def test_plan_reports_infeasible_operations_but_keeps_the_rest(tmp_path: Path) -> None:
    sc = {"grid": {"nx": 5, "ny": 5, "n_steps": 30, "cell_m": 10, "dt_s": 5},
          "zones": {"rows": ["GGGGG", "RRRRR", "GGGGG", "GGGGG", "GGGGG"]},
          "capacity": {"rho": 1, "q_max": 2},
          "operations": [{"id": "ok", "t0": 0, "start": [0, 0], "goal": [4, 2]},
                         {"id": "walled", "t0": 0, "start": [0, 0], "goal": [2, 4]}]}
    path = tmp_path / "s.json"
    path.write_text(json.dumps(sc))
    status, _, err = run("plan", str(path), "--out", str(tmp_path / "p.json"))
    assert status is ExitStatus.INFEASIBLE
    assert "walled" in err and "unreachable" in err and "Traceback" not in err
    doc = json.loads((tmp_path / "p.json").read_text())
    ops = doc["operations"]
    assert ops[0]["status"] == "planned" and ops[1]["status"] == "failed"
    # a scenario file is named by its path, so `fly` loads this file and not a shipped scenario called "s"
    assert doc["scenario"] == str(path.resolve())


@pytest.mark.parametrize(
    ("argv", "status", "message"),
    [
        (("plan", "nowhere.toml", "--out", "x.json"), ExitStatus.BAD_INPUT, "cannot read scenario"),
        (("plan", "fig1", "--planner", "magic", "--out", "x.json"), ExitStatus.USAGE, "invalid choice"),
        (("experiment", "fig1", "--seeds", "0"), ExitStatus.USAGE, "--seeds must be at least 1"),
        (("frobnicate",), ExitStatus.USAGE, "invalid choice"),
    ],
)
def test_user_errors_are_one_sentence(argv, status, message, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    got, _, err = run(*argv)
    assert got is status
    assert message in err and "Traceback" not in err


def test_bad_scenario_file_names_the_key(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('[grid]\nnx = 3\nny = 3\nn_steps = 10\nwarp = 9\n[zones]\nrows = ["GGG","GGG","GGG"]\n'
                    '[capacity]\nrho = 1\nq_max = 2\n[random]\nn = 2\n')
    status, _, err = run("plan", str(path), "--out", str(tmp_path / "p.json"))
    assert status is ExitStatus.BAD_INPUT
    assert err.strip() == f"utm-gcs: {path}: grid: unknown key 'warp' (allowed: alt_m, cell_m, dt_s, epoch_s, " \
                          "n_steps, nx, ny, origin)"


def test_experiment_fig1_writes_summary_and_figures(tmp_path: Path) -> None:
    status, out, err = run("experiment", "fig1", "--out", str(tmp_path))
    assert status is ExitStatus.SUCCESS, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert {(r["planner"], r["mode"]) for r in summary["rows"]} == {
        (p, m) for p in ("greedy", "exact") for m in ("rftt", "zones-only", "time-collapsed")}
    for row in summary["rows"]:
        assert row["planned"] == 4 and row["failed"] == 0
        assert 0 < row["maximum"] < 1 and row["cumulative"] > 0 and row["overload"] >= 0
    for planner in ("greedy", "exact"):
        for kind in ("paths", "congestion"):
            png = tmp_path / f"fig1_{kind}_{planner}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "rftt" in out


def test_version_and_bare_command_tell_a_new_user_what_there_is() -> None:
    from utm_gcs import __version__

    status, out, _ = run("--version")
    assert status is ExitStatus.SUCCESS and out.strip() == f"utm-gcs {__version__}"
    status, out, err = run()
    assert status is ExitStatus.SUCCESS and err == ""
    for command in ("plan", "demo", "fly", "experiment", "ansp", "operator"):
        assert f"\n    {command}" in out, command
    assert "COMMAND --help" in out


@pytest.mark.parametrize("command", ["plan", "demo", "fly", "experiment", "ansp", "operator"])
def test_help_is_plain_text_and_names_every_shipped_scenario(command: str) -> None:
    from mission.scenario import builtin_scenarios

    status, out, _ = run(command, "--help")
    assert status is ExitStatus.SUCCESS
    assert "``" not in out and ":class:" not in out and ":func:" not in out
    if command != "fly":
        text = " ".join(out.split())
        assert all(name in text for name in builtin_scenarios()), out
    else:
        assert "--mode auto" in out and "utm-gcs demo" in out and "out/flight.jsonl" in out and "out/flight.tlog" in out


def test_a_bogus_connection_string_is_bad_input(tmp_path: Path) -> None:
    plans = tmp_path / "plans.json"
    run("plan", "fig1", "--out", str(plans))
    for argv in (("fly", str(plans), "--connect", "bogus:xyz"),
                 ("demo", "--scenario", "fig1", "--connect", "bogus:xyz", "--out", str(tmp_path / "demo"))):
        status, _, err = run(*argv)
        assert status is ExitStatus.BAD_INPUT and "'bogus:xyz' is not a connection string" in err, err
    assert not (tmp_path / "demo").exists()  # refused before anything started


def test_demo_says_what_it_flies_when_asked_for_more_vehicles_than_operations(tmp_path: Path) -> None:
    # the bad --mqtt URL stops the run right after the scenario is read, before any process starts
    status, _, err = run("demo", "--scenario", "fig1", "--vehicles", "50", "--mqtt", "ftp://x", "--out",
                         str(tmp_path))
    assert "scenario fig1 has 4 operations; flying all 4 on 4 vehicles (--vehicles 50 asks for more)" in err
    assert status is ExitStatus.BAD_INPUT and "--mqtt" in err


def test_fly_writes_its_logs_under_out_by_default() -> None:
    from utm_gcs.cli import build_parser

    args = build_parser().parse_args(["fly", "plans.json", "--connect", "udpout:127.0.0.1:14550"])
    assert args.log == Path("out/flight.jsonl") and args.tlog == Path("out/flight.tlog")


def test_fly_exit_status_says_which_ending_it_was() -> None:
    """docs/architecture.md, "Exit statuses of utm-gcs fly": the most serious ending wins."""
    from utm_gcs.cli import fly_status

    def rep(status: str = "completed", reason: str = "", landed: bool | None = True, fades: int = 0) -> dict:
        return {"status": status, "reason": reason, "landed": landed, "link_fades": fades}

    assert fly_status([rep(), rep()]) is ExitStatus.SUCCESS
    assert fly_status([rep(), rep("aborted", "operation 1: ... (abort rule (9))")]) is ExitStatus.ABORTED
    assert fly_status([rep("aborted", "system 1: clock jumped ahead ..."), rep()]) is ExitStatus.ABORTED
    assert fly_status([rep("aborted", "link lost: system 2: no position within 5 s", fades=1)]) is ExitStatus.LINK_LOST
    assert fly_status([rep("aborted", "system 2 left GUIDED/AUTO for LAND (GCS Failsafe)", fades=1),
                       rep()]) is ExitStatus.LINK_LOST
    assert fly_status([rep(fades=2), rep()]) is ExitStatus.SUCCESS  # a fade that changed nothing
    assert fly_status([rep("aborted", "link lost: ...", landed=False, fades=1), rep()]) is ExitStatus.NOT_LANDED
    assert (ExitStatus.ABORTED, ExitStatus.LINK_LOST, ExitStatus.NOT_LANDED) == (5, 6, 7)
