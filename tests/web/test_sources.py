"""The page's data without a browser: ``ansp --web`` on a running ANSP (in-process bus), the WebSocket
protocol (one full message, then frames at most 5 a second), κ requests and bad input."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import aiohttp
import pytest

from mission.errors import MissionError
from mission.scenario import load_scenario
from utm_gcs.ansp.machine import AnspConfig
from utm_gcs.io.bus import InProcessBroker
from utm_gcs.io.operator import OperatorClient
from utm_gcs.io.serve import serve_ansp
from utm_gcs.io.topics import Topics, acl_allows
from utm_gcs.web.server import WebServer, parse_address
from utm_gcs.web.state import AnspSource, ReplaySource

GUARD_S = 120.0  # against a hang only


async def _next(ws: aiohttp.ClientWebSocketResponse, pred) -> dict:
    async with asyncio.timeout(GUARD_S):
        while True:
            m = json.loads((await ws.receive()).data)
            if pred(m):
                return m


@pytest.mark.integration
async def test_ansp_page_shows_the_reservations_and_their_congestion(tmp_path: Path) -> None:
    sc = load_scenario("fig1")
    broker = InProcessBroker(acl=acl_allows)
    connect = lambda user: (lambda: broker.client(user))  # noqa: E731
    stop = asyncio.Event()
    service: list = [None]  # the newest
    web = WebServer(AnspSource(sc, lambda: service[0].ansp.ledger if service[0] is not None else None),
                    ("127.0.0.1", 0))
    servers = [await web.__aenter__()]  # before the ANSP has a ledger: the page shows an empty airspace
    ansp = asyncio.create_task(serve_ansp(sc, connect, airspace="t", store_dir=str(tmp_path), config=AnspConfig(),
                                          stop=stop.wait, on_service=lambda s: service.__setitem__(0, s)))
    try:
        url = servers[0].url
        async with aiohttp.ClientSession() as http, http.ws_connect(f"{url}ws") as ws:
            full = await _next(ws, lambda m: True)
            assert full["type"] == "full" and full["plans"] == [] and full["vehicles"] == []
            async with OperatorClient(connect("operator1"), sc, "operator1", Topics("t")) as op:
                await op.wait_synced(0, timeout=GUARD_S)
                ops = sc.operations[:2]
                for o in ops:
                    await op.plan(o.start, o.goal, o.t0, op_id=o.op_id, timeout=GUARD_S)
                events: list = []

                def seen(m: dict) -> dict:  # every frame's events, not only the ones the test stops at
                    events.extend(m.get("events", []))
                    return m

                frame = await _next(ws, lambda m: len(seen(m).get("plans", [])) == 2)
                assert {p["id"] for p in frame["plans"]} == {o.op_id for o in ops}
                await op.release(ops[0].op_id, "completed", timeout=GUARD_S)
                rel = await _next(ws, lambda m: any(e["kind"] == "released" for e in seen(m)["events"]))
                assert [(e["kind"], e["op"]) for e in events if e["kind"] == "released"] == [("released", ops[0].op_id)]
                assert sorted(e["op"] for e in events if e["kind"] == "accepted") == sorted(o.op_id for o in ops)
                remaining = rel["plans"]  # a release changes the seq: the frame carries the plans
                assert [p["id"] for p in remaining] == [ops[1].op_id]
                step = remaining[0]["steps"][len(remaining[0]["steps"]) // 2]
                async with http.get(f"{url}api/kappa?step={step}&demand=planned") as r:
                    k = await r.json()
                assert k["demand"] == "planned" and len(k["cells"]) >= 1
                assert all(0 < c[2] <= 1 for c in k["cells"])
                async with http.get(f"{url}api/kappa?step=99999") as r:
                    assert r.status == 400 and "step must be in" in (await r.json())["error"]
            # frames come at most 5 a second: ten sent after t0 span at least nine of the server's periods,
            # whatever the phase of t0 (a loaded machine only makes them slower)
            n0 = servers[0].frames
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            await _next(ws, lambda m: servers[0].frames >= n0 + 10)
            assert loop.time() - t0 >= 9 / 5.0 * 0.95
    finally:
        stop.set()
        await ansp
        await web.__aexit__(None, None, None)


def test_web_addresses_and_a_folder_without_a_replay(tmp_path: Path) -> None:
    assert parse_address(None) == ("127.0.0.1", 0) and parse_address("") == ("127.0.0.1", 0)
    assert parse_address("8080") == ("127.0.0.1", 8080) and parse_address("0.0.0.0:81") == ("0.0.0.0", 81)
    for bad in ("x", "host:", "1:99999"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_address(bad)
    with pytest.raises(MissionError, match="no replay.json"):
        ReplaySource(tmp_path)
    (tmp_path / "replay.json").write_text("{}")
    with pytest.raises(MissionError, match="not a replay.json"):
        ReplaySource(tmp_path)


def test_bad_web_options_are_usage_errors(tmp_path: Path) -> None:
    import io

    from utm_gcs.cli import Environment, ExitStatus, main

    err = io.StringIO()
    status = main(["demo", "--web", "nope:x", "--out", str(tmp_path)], Environment(stdout=io.StringIO(), stderr=err))
    assert status is ExitStatus.USAGE and "--web" in err.getvalue()
    status = main(["replay", str(tmp_path)], Environment(stdout=io.StringIO(), stderr=(err := io.StringIO())))
    assert status is ExitStatus.BAD_INPUT and "no replay.json" in err.getvalue()
    status = main(["demo", "--forward", "carrier-pigeon:1", "--out", str(tmp_path)],
                  Environment(stdout=io.StringIO(), stderr=(err := io.StringIO())))
    assert status is ExitStatus.BAD_INPUT and "carrier-pigeon" in err.getvalue()
