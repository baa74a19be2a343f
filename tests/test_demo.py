"""`utm-gcs demo`, shortened: fig1 end to end on a vehicle-sim fleet in its own process (the city default
flies in about 1.5 min; its figures are in README).

The report is checked against the run's own data: the planned congestion in summary.json is
recomputed from plans.json with (1)-(4), flown overload may not exceed planned, every operation
ends completed or aborted with a reason, and the ANSP saw each accepted and released.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mission.airspace import Zone
from mission.metrics import congestion_metrics
from mission.scenario import load_scenario
from utm_gcs.cli import Environment, ExitStatus, main
from utm_gcs.fly import read_plans

pytestmark = pytest.mark.integration


def _cli(*argv: str) -> tuple[ExitStatus, str, str]:
    out, err = io.StringIO(), io.StringIO()
    return main(list(argv), Environment(stdout=out, stderr=err)), out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> tuple[Path, str, str]:
    # the default speed-up (auto): the simulator paces itself on the ground station, so a busy machine
    # slows the run down instead of costing steps
    out = tmp_path_factory.mktemp("demo")
    status, stdout, stderr = _cli("demo", "--scenario", "fig1", "--vehicles", "3", "--out", str(out))
    assert status is ExitStatus.SUCCESS, stdout + stderr
    return out, stdout, stderr


def test_every_operation_is_planned_flown_and_released(demo) -> None:
    out, stdout, _ = demo
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["id"]: r for r in summary["operations"]}
    assert len(rows) == 3 and "3 operations" in stdout
    for r in rows.values():
        assert r["status"] in ("completed", "aborted"), r
        assert r["status"] == "completed" or r["reason"], r
    total = sum(r["steps"] for r in rows.values())
    inside = sum(r["steps_in_cell"] for r in rows.values())
    assert total > 30 and inside / total >= 0.99, list(rows.values())
    # Algorithm 1 saw each operation accepted and then released: 2 events per operation
    assert summary["stats"]["ansp_seq"] == 2 * len(rows)


def test_the_report_agrees_with_the_plans_it_was_made_from(demo) -> None:
    out, _, _ = demo
    doc, planned = read_plans(out / "plans.json")
    sc = load_scenario(doc["scenario"])
    a = sc.airspace()
    for op in planned:
        a.add_plan(np.asarray(op["cells"]))
    # each plan carries its cost (6) on the replica it was planned on, as utm-gcs plan's do
    for op in planned:
        assert 0 < op["cost"] < float("inf"), op
    m = congestion_metrics(a.d, a.q, a.zones, eps1=a.eps1, eps2=a.eps2)
    summary = json.loads((out / "summary.json").read_text())
    planned_m, flown_m = summary["congestion"]["planned"], summary["congestion"]["flown"]
    assert planned_m["overload"] == m.overload
    assert planned_m["cumulative"] == pytest.approx(m.cumulative, rel=1e-9)
    assert flown_m["overload"] <= planned_m["overload"]
    assert not (sc.zones == Zone.RED)[a.d > 0].any()  # no plan enters red
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 3
    for op in planned:
        assert op["id"] in html


def test_the_outputs_open_in_the_tools_of_the_field(demo) -> None:
    out, _, _ = demo
    from pymavlink import mavutil

    from utm_gcs.protocol.qgc import from_qgc_plan

    tlogs = sorted((out / "tlogs").glob("*.tlog"))
    assert len(tlogs) == 3
    for tlog in tlogs:
        m = mavutil.mavlink_connection(str(tlog))
        kinds = set()
        while (msg := m.recv_match()) is not None:
            kinds.add(msg.get_type())
        m.close()
        assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "SET_POSITION_TARGET_GLOBAL_INT"} <= kinds
    plans = sorted((out / "missions").glob("*.plan"))
    assert len(plans) == 3
    for p in plans:
        home, items = from_qgc_plan(p.read_text())
        assert len(items) >= 3 and abs(home.x / 1e7 - 37.5) < 0.01
    # the simulator's own output, stdout and stderr: its endpoints, ready, and the clean stop on SIGTERM
    log = (out / "vehicle-sim.log").read_text().splitlines()
    assert sum(line.startswith("endpoint ") for line in log) == 3 and any(x.startswith("ready") for x in log)
    assert log[-1] == "stopped", log[-3:]
    for name in ("zones.geojson", "plans.geojson", "tracks.geojson"):
        fc = json.loads((out / name).read_text())
        assert fc["type"] == "FeatureCollection" and fc["features"]


def test_bad_demo_input_is_one_sentence(tmp_path: Path) -> None:
    status, _, err = _cli("demo", "--vehicles", "0", "--out", str(tmp_path))
    assert status is ExitStatus.BAD_INPUT and "--vehicles" in err and "Traceback" not in err
    status, _, err = _cli("demo", "--scenario", "no-such-scenario", "--out", str(tmp_path))
    assert status is ExitStatus.BAD_INPUT and "no-such-scenario" in err


def test_demo_flies_external_vehicles_given_by_connect(tmp_path: Path) -> None:
    """--connect: the vehicles are someone else's (here a vehicle-sim started apart, as SITL would be)."""
    import asyncio

    from utm_gcs.demo import SimFleet

    g = load_scenario("fig1").grid

    async def run() -> tuple[ExitStatus, str, str]:
        async with SimFleet(2, (g.origin_lat_deg, g.origin_lon_deg, 10.0), speedup=25) as fleet:
            argv = ["demo", "--scenario", "fig1", "--vehicles", "2", "--out", str(tmp_path)]
            for _, url in fleet.endpoints:
                argv += ["--connect", url]
            return await asyncio.to_thread(_cli, *argv)

    status, out, err = asyncio.run(run())
    assert status is ExitStatus.SUCCESS, out + err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [r["status"] for r in summary["operations"]] == ["completed", "completed"], [
        (r["status"], r.get("reason")) for r in summary["operations"]]
    assert summary["settings"]["connect"] and (tmp_path / "tlogs" / "link1.tlog").stat().st_size > 10_000


def test_a_vehicle_far_from_the_grid_is_refused_with_the_home_to_use(tmp_path: Path) -> None:
    import asyncio

    from utm_gcs.demo import SimFleet

    g = load_scenario("fig1").grid

    async def run() -> tuple[ExitStatus, str, str]:
        async with SimFleet(1, (g.origin_lat_deg + 0.2, g.origin_lon_deg, 10.0), speedup=25) as fleet:
            return await asyncio.to_thread(_cli, "demo", "--scenario", "fig1", "--vehicles", "1", "--out",
                                           str(tmp_path), "--connect", fleet.endpoints[0][1])

    status, _, err = asyncio.run(run())
    assert status is ExitStatus.ERROR and "km outside the scenario's grid" in err and "--home" in err, err


def test_demo_on_an_mqtt_broker(tmp_path: Path) -> None:
    """--mqtt: the ANSP and the operators talk through a real mosquitto (passwords and ACL)."""
    from utm_gcs.io.broker import LocalMosquitto, mosquitto_binary

    if mosquitto_binary() is None:
        pytest.skip("mosquitto is not installed (apt-get install mosquitto mosquitto-clients)")
    (tmp_path / "pw").write_text("demo-password\n")
    with LocalMosquitto(tmp_path / "broker", ["ansp", "operator1", "operator2"], "demo-password") as broker:
        status, out, err = _cli("demo", "--scenario", "fig1", "--vehicles", "2", "--operators", "2", "--speedup", "25",
                                "--mqtt", broker.url, "--password-file", str(tmp_path / "pw"),
                                "--out", str(tmp_path / "out"))
    assert status is ExitStatus.SUCCESS, out + err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert {r["operator"] for r in summary["operations"]} == {"operator1", "operator2"}
    assert summary["stats"]["ansp_seq"] == 4  # two accepted, two released, through the broker


def test_ctrl_c_exits_130_with_the_report_written_and_the_vehicles_landed(tmp_path: Path) -> None:
    """SIGINT to the whole process group, as a terminal's Ctrl-C sends it, mid-flight: the flying vehicles
    take the abort action, then every vehicle is landed before the demo exits (issue 18: nothing armed)."""
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen([sys.executable, "-m", "utm_gcs", "demo", "--scenario", "fig1", "--vehicles", "2",
                             "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=dict(os.environ, PYTHONPATH=str(root)))
    try:
        assert proc.stdout is not None
        seen = []
        for line in proc.stdout:
            seen.append(line)
            if ": started" in line:
                break
        assert seen and ": started" in seen[-1], "".join(seen)
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)
        rest, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, "".join(seen) + rest
    assert "interrupted" in rest and "Traceback" not in rest
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert (tmp_path / "report.html").stat().st_size > 10_000
    ops = summary["operations"]
    assert len(ops) == 2 and all(o["status"] == "aborted" and "interrupted" in o["reason"] for o in ops), ops
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "tlogs" / "vehicle1.tlog"))
    modes, hold = [], None
    while (m := log.recv_match(type=["COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT"])) is not None:
        if m.get_type() == "COMMAND_LONG" and m.command == 176:
            modes.append(int(m.param2))
        elif m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
            hold = m
    log.close()
    assert modes[-1] == 9  # LAND: every vehicle is brought down at the end...
    assert 4 in modes and hold is not None and hold.type_mask & 0b111111 == 0b111000  # ...after the HOLD abort


def test_the_speed_up_is_said_and_an_explicit_one_that_is_not_held_warns_once() -> None:
    from types import SimpleNamespace

    from utm_gcs.demo import DemoOptions, _say_speedup

    def said(speedup, measured):
        lines: list[str] = []
        stats: dict = {}
        routers = [SimpleNamespace(monitor=SimpleNamespace(time_scale=m)) for m in measured]
        _say_speedup(SimpleNamespace(say=lines.append), DemoOptions(speedup=speedup), stats, routers)
        return lines, stats

    lines, stats = said(10.0, [4.6, 4.2])  # the vehicles' clocks ran at 4.6x while they booted
    assert len(lines) == 1 and lines[0].startswith("warning:") and "4.6×" in lines[0] and "--speedup 10" in lines[0]
    assert stats == {"speedup_asked": 10.0, "speedup_boot": 4.6}
    assert said(10.0, [9.5])[0] == []  # held (within 20 %): nothing to say
    lines, stats = said(None, [11.3])  # auto: says what it runs at, never more than its cap
    assert lines == ["speed-up: 10.0× (auto: as fast as this machine holds, at most 10×)"]
    assert stats["speedup_asked"] == "auto"


def test_speedup_is_auto_or_a_positive_number() -> None:
    for bad in ("fast", "0", "-2", "nan"):
        status, _, err = _cli("demo", "--speedup", bad)
        assert status is ExitStatus.USAGE and "expected auto or a positive number" in err, (bad, err)
