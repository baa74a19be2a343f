"""`utm-gcs fly --web --forward`: the page's WebSocket follows a real flight of the fig1 plans on a
vehicle-sim process, and the forward carries the vehicle's MAVLink to another client meanwhile."""

from __future__ import annotations

import asyncio
import json
import os
import re
import sys
from pathlib import Path

import aiohttp
import pytest

from mission.scenario import load_scenario
from utm_gcs.io.connection import MavlinkConnection

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
GUARD_S = 600  # against a hang only: every wait is for a message


async def _line(stream: asyncio.StreamReader, pattern: str, lines: list[str]) -> re.Match[str]:
    while raw := await stream.readline():
        lines.append(raw.decode())
        if m := re.search(pattern, lines[-1]):
            return m
    raise AssertionError(f"no line matching {pattern!r}:\n" + "".join(lines))


async def _heard(conn: MavlinkConnection, heard: dict[str, set[int]]) -> None:
    async for m in conn.messages():
        heard.setdefault(m.get_type(), set()).add(m.get_srcSystem())


async def _fly(tmp: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(":"))
    plans = tmp / "plans.json"
    p = await asyncio.create_subprocess_exec(sys.executable, "-m", "utm_gcs", "plan", "fig1", "--out", str(plans),
                                             env=env, stdout=asyncio.subprocess.DEVNULL)
    assert await p.wait() == 0
    g = load_scenario("fig1").grid
    sim = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "vehicle_sim", "--count", "1", "--udp", "127.0.0.1:0", "--home",
        f"{g.origin_lat_deg},{g.origin_lon_deg},10", "--speedup", "10", "--boot-time", "1", "--exit-with-parent",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL, env=env)
    lines: list[str] = []
    seen: dict = {"heard": {}, "events": [], "track_points": 0, "frames": 0}
    assert sim.stdout is not None
    try:
        port = (await _line(sim.stdout, r"endpoint udp:127\.0\.0\.1:(\d+)", lines)).group(1)
        async with MavlinkConnection("udpin:127.0.0.1:0") as peer:
            listen = asyncio.create_task(_heard(peer, seen["heard"]))
            fly = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "utm_gcs", "fly", str(plans), "--connect", f"udpout:127.0.0.1:{port}", "--op",
                "a", "--log", str(tmp / "flight.jsonl"), "--tlog", str(tmp / "flight.tlog"), "--web", "127.0.0.1:0",
                "--forward", f"udpout:127.0.0.1:{peer.local_address[1]}",
                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, env=env)
            assert fly.stdout is not None
            url = (await _line(fly.stdout, r"web: (http://\S+)", lines)).group(1)
            drain = asyncio.create_task(_drain(fly.stdout, lines))
            async with aiohttp.ClientSession() as http, http.ws_connect(f"{url}ws", max_msg_size=0) as ws:
                async for msg in ws:  # until the flight ends and the server goes away
                    m = json.loads(msg.data)
                    seen["frames"] += 1
                    seen["events"] += m["events"]
                    seen["track_points"] += len(m["tracks"].get("a", []))
                    if m["vehicles"]:
                        seen["last_state"] = m["vehicles"][0]["state"]
                    t = m["totals"]["t_s"]
                    if m["type"] == "frame" and "kappa" not in seen and t is not None and t >= 2 * g.dt_s:
                        async with http.get(f"{url}api/kappa?step={int(t // g.dt_s) - 1}") as r:
                            seen["kappa"] = await r.json()
            seen["exit"] = await fly.wait()
            await drain
            listen.cancel()
    finally:
        sim.terminate()
        await sim.wait()
    seen["lines"] = lines
    return seen


async def _drain(stream: asyncio.StreamReader, lines: list[str]) -> None:
    while raw := await stream.readline():
        lines.append(raw.decode())


def test_fly_serves_the_page_and_forwards_the_link(tmp_path: Path) -> None:
    async def go() -> dict:
        async with asyncio.timeout(GUARD_S):
            return await _fly(tmp_path)

    seen = asyncio.run(go())
    text = "".join(seen["lines"])
    assert seen["exit"] == 0, text
    assert text.count("web: http://127.0.0.1:") == 1
    assert [(e["kind"], e["op"]) for e in seen["events"]] == [("started", "a"), ("completed", "a")]
    assert seen["last_state"] == "completed" and seen["track_points"] > 100
    # κ of a step already flown: flown demand, the one vehicle in one cell
    assert seen["kappa"]["demand"] == "flown" and len(seen["kappa"]["cells"]) == 1
    assert {1} <= seen["heard"]["HEARTBEAT"] and {1} <= seen["heard"]["GLOBAL_POSITION_INT"]
