"""utm-gcs fly: plans.json flown on a vehicle-sim fleet in its own process, over real loopback UDP."""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.scenario import load_scenario
from utm_gcs.cli import Environment, ExitStatus, main

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.integration


def _cli(*argv: str) -> tuple[ExitStatus, str, str]:
    out, err = io.StringIO(), io.StringIO()
    return main(list(argv), Environment(stdout=out, stderr=err)), out.getvalue(), err.getvalue()


@pytest.fixture
def fleet():
    g = load_scenario("fig1").grid
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "vehicle_sim", "--count", "4", "--udp", "127.0.0.1:0", "--shared",
                             "--home", f"{g.origin_lat_deg},{g.origin_lon_deg},10", "--speedup", "8",
                             "--boot-time", "1", "--wind", "2,250", "--noise", "0.2", "--seed", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        port = None
        for line in proc.stdout:  # type: ignore[union-attr]
            m = re.search(r"udp:127\.0\.0\.1:(\d+)", line)
            if m:
                port = int(m.group(1))
            if line.startswith("ready"):
                break
        assert port is not None, "vehicle-sim printed no UDP endpoint"
        yield port
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        proc.stdout.close()  # type: ignore[union-attr]


@pytest.mark.parametrize("mode", ["guided", "auto"])
def test_fly_fig1_on_a_simulated_fleet(fleet: int, tmp_path: Path, mode: str) -> None:
    plans = tmp_path / "plans.json"
    status, _, err = _cli("plan", "fig1", "--out", str(plans))
    assert status is ExitStatus.SUCCESS, err
    status, out, err = _cli("fly", str(plans), "--connect", f"udpout:127.0.0.1:{fleet}", "--log",
                            str(tmp_path / "flight.jsonl"), "--tlog", str(tmp_path / "flight.tlog"), "--timeout", "120",
                            "--mode", mode)
    assert status is ExitStatus.SUCCESS, out + err
    lines = [json.loads(x) for x in (tmp_path / "flight.jsonl").read_text().splitlines()]
    reports = [x["report"] for x in lines if "report" in x]
    assert [r["id"] for r in reports] == ["a", "b", "c", "d"]
    for r in reports:
        assert r["status"] == "completed" and r["conformance"] >= 0.99, r
        assert (r["speed_commands"] > 0) == (mode == "auto"), r
    events = [(x["event"], x["op"]) for x in lines if "event" in x]
    assert ("started", "a") in events and ("completed", "d") in events
    assert (tmp_path / "flight.tlog").stat().st_size > 10_000
    assert "100.0 %" in out


def test_fly_refuses_bad_input(tmp_path: Path) -> None:
    status, _, err = _cli("fly", str(tmp_path / "none.json"), "--connect", "udpout:127.0.0.1:9")
    assert status is ExitStatus.BAD_INPUT and "not a plans.json" in err
    plans = tmp_path / "plans.json"
    _cli("plan", "fig1", "--out", str(plans))
    status, _, err = _cli("fly", str(plans), "--connect", "udp://nowhere")
    assert status is not ExitStatus.SUCCESS and "is not a connection string" in err and "Traceback" not in err
    status, _, err = _cli("fly", str(plans), "--connect", "udpout:127.0.0.1:9", "--op", "zz")
    assert status is ExitStatus.BAD_INPUT and "no planned operation zz" in err


def test_a_ground_station_stopped_for_2_s_mid_flight_still_ends_every_operation(fleet: int, tmp_path: Path) -> None:
    """SIGSTOP the ground station process for 2 s of wall time mid-flight, then SIGCONT: every operation
    completes or is aborted by rule (9) with that reason, none is lost to a link timeout, nothing hangs."""
    plans = tmp_path / "plans.json"
    assert _cli("plan", "fig1", "--out", str(plans))[0] is ExitStatus.SUCCESS
    log = tmp_path / "flight.jsonl"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "utm_gcs", "fly", str(plans), "--connect",
                             f"udpout:127.0.0.1:{fleet}", "--log", str(log), "--timeout", "150"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        deadline = time.monotonic() + 120
        started: list[str] = []
        while len(started) < 2:  # mid-flight: two operations in the air
            assert proc.poll() is None and time.monotonic() < deadline, "the flight did not start"
            time.sleep(0.2)
            if log.exists():
                started = [x for x in log.read_text().splitlines() if '"started"' in x]
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(2.0)
        os.kill(proc.pid, signal.SIGCONT)
        out, _ = proc.communicate(timeout=200)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == ExitStatus.SUCCESS, out
    reports = [json.loads(x)["report"] for x in log.read_text().splitlines() if '"report"' in x]
    assert len(reports) == 4
    for r in reports:
        assert r["status"] == "completed" or (r["status"] == "aborted" and "abort rule (9)" in r["reason"]), r
