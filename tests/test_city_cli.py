"""`utm-gcs plan city` / `utm-gcs experiment city.toml`, and a bad ED-269 file as one sentence."""

from __future__ import annotations

import io
import json
import shutil
from importlib import resources
from pathlib import Path

from utm_gcs.cli import Environment, ExitStatus, main


def run(*argv: str) -> tuple[ExitStatus, str, str]:
    out, err = io.StringIO(), io.StringIO()
    status = main(list(argv), Environment(stdout=out, stderr=err))
    return status, out.getvalue(), err.getvalue()


def test_plan_city_plans_all_ten(tmp_path: Path) -> None:
    status, out, err = run("plan", "city", "--planner", "exact", "--out", str(tmp_path / "p.json"))
    assert status is ExitStatus.SUCCESS, err
    ops = json.loads((tmp_path / "p.json").read_text())["operations"]
    assert len(ops) == 10 and all(op["status"] == "planned" for op in ops)


def test_experiment_on_the_city_file(tmp_path: Path) -> None:
    src = resources.files("mission") / "scenarios"
    for name in ("city.toml", "city.geojson"):  # the file and the GeoJSON it names, side by side
        shutil.copy(Path(str(src / name)), tmp_path / name)
    status, _, err = run("experiment", str(tmp_path / "city.toml"), "--planner", "exact", "--out", str(tmp_path / "x"))
    assert status is ExitStatus.SUCCESS, err
    summary = json.loads((tmp_path / "x" / "summary.json").read_text())
    assert summary["rows"] and all(r["failed"] == 0 for r in summary["rows"])
    assert (tmp_path / "x" / "city_paths_exact.png").stat().st_size > 10_000


def test_bad_ed269_file_is_one_sentence_naming_feature_and_key(tmp_path: Path) -> None:
    zones = {"title": "t", "description": "d", "features": [
        {"identifier": "Z1", "name": "hospital", "restriction": "FORBIDDEN", "geometry": []}]}
    (tmp_path / "zones.json").write_text(json.dumps(zones))
    (tmp_path / "s.toml").write_text('[grid]\nnx = 4\nny = 4\nn_steps = 10\n[zones]\ned269 = "zones.json"\n'
                                     '[capacity]\nrho = 1\nq_max = 2\n[random]\nn = 1\n')
    status, _, err = run("plan", str(tmp_path / "s.toml"), "--out", str(tmp_path / "p.json"))
    assert status is ExitStatus.BAD_INPUT
    assert "zones.json: feature 0 (Z1: hospital): key 'restriction': unknown restriction 'FORBIDDEN'" in err
    assert "Traceback" not in err and err.count("\n") == 1
