"""utm-gcs fly through a bad radio (vehicle_sim.relay between it and a vehicle-sim fleet, all separate
processes on loopback UDP): 30 % loss each way with duplication and jitter, and a 10 s blackhole."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from mission.scenario import load_scenario
from utm_gcs.cli import ExitStatus

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
SPEEDUP = 8
pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _port(proc: subprocess.Popen, pattern: str, until: str | None = None) -> int:
    port = None
    for line in proc.stdout:  # type: ignore[union-attr]
        if (m := re.search(pattern, line)) is not None:
            port = int(m.group(1))
        if port is not None and (until is None or line.startswith(until)):
            break
    assert port is not None, f"{proc.args[:4]} printed no port"
    return port


class Radio:
    """A vehicle-sim fleet of ``count`` and a relay in front of it; ``connect`` is the GCS's side."""

    def __init__(self, count: int, *, drop: float, dup: float, jitter_s: float, seed: int) -> None:
        g = load_scenario("fig1").grid
        self.sim = subprocess.Popen(
            [sys.executable, "-m", "vehicle_sim", "--count", str(count), "--udp", "127.0.0.1:0", "--shared",
             "--home", f"{g.origin_lat_deg},{g.origin_lon_deg},10", "--speedup", str(SPEEDUP), "--boot-time", "1",
             "--wind", "2,250", "--noise", "0.2", "--seed", str(seed)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=ENV)
        self.relay: subprocess.Popen | None = None
        try:
            port = _port(self.sim, r"udp:127\.0\.0\.1:(\d+)", until="ready")
            self.relay = subprocess.Popen(
                [sys.executable, "-m", "vehicle_sim.relay", "--to", f"127.0.0.1:{port}", "--drop", str(drop),
                 "--dup", str(dup), "--jitter", str(jitter_s), "--seed", str(seed), "--blackhole-s", "10"],
                stdout=subprocess.PIPE, text=True, env=ENV)
            relay_port = _port(self.relay, r"relay udp:127\.0\.0\.1:(\d+)")
            self.connect = f"udpout:127.0.0.1:{relay_port}"
        except BaseException:
            self.close()
            raise

    def close(self) -> dict:
        counts: dict = {}
        for p in (self.relay, self.sim):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=10)
        if self.relay is not None:
            tail = self.relay.stdout.read().strip().splitlines()  # type: ignore[union-attr]
            counts = json.loads(tail[-1]) if tail and tail[-1].startswith("{") else {}
            self.relay.stdout.close()  # type: ignore[union-attr]
        self.sim.stdout.close()  # type: ignore[union-attr]
        return counts


@pytest.fixture(scope="module")
def plans(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("plans") / "plans.json"
    subprocess.run([sys.executable, "-m", "utm_gcs", "plan", "fig1", "--out", str(path)], check=True,
                   capture_output=True, env=ENV)
    return path


def _fly(plans: Path, connect: str, tmp: Path, mode: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "utm_gcs", "fly", str(plans), "--connect", connect,
                             "--mode", mode, "--log", str(tmp / "flight.jsonl"), "--tlog", str(tmp / "flight.tlog"),
                             "--timeout", "600", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def _log(tmp: Path) -> tuple[list[dict], list[dict]]:
    lines = [json.loads(x) for x in (tmp / "flight.jsonl").read_text().splitlines()]
    return [x for x in lines if "event" in x], [x["report"] for x in lines if "report" in x]


# Issue 18. Both modes fly at once, each through a radio of its own (one test instead of two: the suite's
# time), so each flight also shares the machine with the other. GUIDED measured 88-98 % of the steps in cell
# through this radio until each control step carried the vehicles' late positions forward by their
# velocity (monitor.FlightOptions.carry_s: a position 0.1-0.3 s older than the fleet's freshest showed its
# vehicle behind, and (9)-(10) slowed everyone); since, 100 % in 6 of 7 runs and 98 % in one, two of them
# beside two CPU hogs. AUTO's preparation had failed beside hogs until it was judged on the vehicle's clock,
# and a duplicated TAKEOFF whose refusal overtook its acceptance gave a vehicle up until refusals settle.
def test_fig1_flies_through_30_percent_loss_each_way_with_duplication_and_jitter(plans: Path, tmp_path: Path) -> None:
    """Issue 18: in GUIDED and in AUTO every operation completes, >= 98 % of the run's plan steps in cell,
    every vehicle lands. The jitter is 0-100 ms of vehicle time (0-50 ms of wall time at speed-up 2, as
    measured there)."""
    radios, procs = {}, {}
    try:
        for seed, mode in ((11, "guided"), (12, "auto")):
            radios[mode] = Radio(4, drop=0.3, dup=0.05, jitter_s=0.1 / SPEEDUP, seed=seed)
            (tmp_path / mode).mkdir()
            procs[mode] = _fly(plans, radios[mode].connect, tmp_path / mode, mode)
        outputs = {mode: proc.communicate(timeout=900) for mode, proc in procs.items()}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
        counts = {mode: radio.close() for mode, radio in radios.items()}
    for mode, proc in procs.items():
        assert proc.returncode == ExitStatus.SUCCESS, (mode, *outputs[mode])
        _, reports = _log(tmp_path / mode)
        assert [r["id"] for r in reports] == ["a", "b", "c", "d"], mode
        for r in reports:
            assert r["status"] == "completed" and r["landed"] is True, (mode, r)
        # >= 98 % of the run's plan steps in cell (the measure, per run)
        assert sum(r["steps_in_cell"] for r in reports) >= 0.98 * sum(r["steps"] for r in reports), (mode, reports)
        for way in ("up", "down"):  # the radio really was that bad
            c = counts[mode]
            assert 0.25 < c[f"{way}_dropped"] / c[f"{way}_in"] < 0.35, (mode, c)
            assert c[f"{way}_dup"] > 0, (mode, c)


def test_a_10_s_blackhole_mid_flight_ends_in_landed_vehicles_and_says_so(plans: Path, tmp_path: Path) -> None:
    """Ten seconds of nothing either way while two vehicles fly: the ground station keeps the link,
    the vehicles' own GCS failsafe (FS_GCS_ENABLE, armed for the flight) lands them, the operations are
    aborted with the reason, nothing is left armed, the user's FS_GCS_ENABLE is restored and the exit
    status is LINK_LOST."""
    radio = Radio(2, drop=0.0, dup=0.0, jitter_s=0.0, seed=3)
    try:
        proc = _fly(plans, radio.connect, tmp_path, "guided", "--op", "a", "--op", "b")
        assert proc.stdout is not None
        for line in proc.stdout:  # the events, as they happen: the blackhole once both fly
            if re.search(r"\bb: started", line):
                os.kill(radio.relay.pid, signal.SIGUSR1)  # type: ignore[union-attr]
                break
        else:
            pytest.fail("operation b never started: " + proc.stderr.read())  # type: ignore[union-attr]
        out, err = proc.communicate(timeout=300)
    finally:
        counts = radio.close()
    assert proc.returncode == ExitStatus.LINK_LOST, out + err
    events, reports = _log(tmp_path)
    assert [r["id"] for r in reports] == ["a", "b"]
    for r in reports:
        assert r["landed"] is True, r  # on the ground and disarmed before fly exited
    aborted = [r for r in reports if r["status"] == "aborted"]
    assert aborted and all(r["link_fades"] >= 1 for r in aborted)
    assert all("link lost" in r["reason"] or "left GUIDED/AUTO for LAND" in r["reason"] for r in aborted), aborted
    assert counts["up_dropped"] > 0 and counts["down_dropped"] > 0  # the blackhole happened
    # FS_GCS_ENABLE: armed (5, LAND) for the flight, the user's 0 given back at the end
    from pymavlink import mavutil
    tlog = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    values: dict[int, list[float]] = {}
    while (m := tlog.recv_match(type="PARAM_VALUE")) is not None:
        if m.param_id == "FS_GCS_ENABLE":
            values.setdefault(m.get_srcSystem(), []).append(m.param_value)
    tlog.close()
    assert {s: (5.0 in v, v[-1]) for s, v in values.items()} == {1: (True, 0.0), 2: (True, 0.0)}
