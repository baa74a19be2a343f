"""`utm-gcs demo --web` and `utm-gcs replay` in a real headless Chromium (DevTools protocol).

One fig1 demo (2 vehicles, the built-in fleet sped up) is watched live: the vehicle markers move,
the table's ζ − t follows the flight, the slider changes the heat layer, no console errors. Its
output folder is then replayed and scrubbed to the end. Screenshots are kept in the test's
temporary folder (their paths are printed).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import re
import shutil
import struct
import sys
import zlib
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from aiohttp import web

from chromium import CHROMIUM, Chromium  # tests/web is on sys.path (pytest's rootdir-relative import)

from mission.scenario import load_scenario
from utm_gcs.io.connection import MavlinkConnection

pytestmark = [pytest.mark.integration, pytest.mark.slow,
              pytest.mark.skipif(not shutil.which(CHROMIUM), reason="Debian's chromium is not installed (.ci/run)")]

ROOT = Path(__file__).resolve().parents[2]
HANG_GUARD_S = 600  # only against a hang: every wait below is for an event


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(":"))


async def _url_from(stream: asyncio.StreamReader, lines: list[str]) -> str:
    while raw := await stream.readline():
        line = raw.decode()
        lines.append(line)
        m = re.match(r"web: (http://\S+)", line)
        if m:
            return m.group(1)
    raise AssertionError("the command ended without printing its web address:\n" + "".join(lines))


async def _drain(stream: asyncio.StreamReader, lines: list[str]) -> None:
    while raw := await stream.readline():
        lines.append(raw.decode())


async def _race(coro: Any, proc: asyncio.subprocess.Process, lines: list[str]) -> Any:
    """``coro``'s result, unless the process ends first (then the test fails with its output)."""
    task, ended = asyncio.ensure_future(coro), asyncio.ensure_future(proc.wait())
    done, _ = await asyncio.wait({task, ended}, return_when=asyncio.FIRST_COMPLETED)
    if task in done:
        ended.cancel()
        return task.result()
    task.cancel()
    raise AssertionError(f"the process ended (exit {proc.returncode}) before the page showed it:\n" + "".join(lines))


async def _slide(page: Chromium, step: int) -> dict[str, Any]:
    await page.js(f"(() => {{ const s = document.getElementById('slider'); s.value = {step}; "
                  "s.dispatchEvent(new Event('input')); })()")
    return await page.until(f"utm.heat && utm.heat.step === {step} && utm.heat.demand === 'planned'", "utm.heat")


async def _listen(conn: MavlinkConnection, heard: dict[str, set[int]]) -> None:
    async for m in conn.messages():
        heard.setdefault(m.get_type(), set()).add(m.get_srcSystem())


def _png(w: int = 256, h: int = 256, rgb: tuple[int, int, int] = (200, 205, 215)) -> bytes:
    """A plain PNG tile."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    rows = b"".join(b"\0" + bytes(rgb) * w for _ in range(h))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


@contextlib.asynccontextmanager
async def _tile_server(requests: list[str]):
    """A tile server on 127.0.0.1 (what --tiles points at when one is reachable)."""
    tile = _png()

    async def handle(request: web.Request) -> web.Response:
        requests.append(request.path)
        return web.Response(body=tile, content_type="image/png")

    app = web.Application()
    app.router.add_get("/{z}/{x}/{y}.png", handle)
    runner = web.AppRunner(app, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    try:
        yield f"http://127.0.0.1:{site._server.sockets[0].getsockname()[1]}/{{z}}/{{x}}/{{y}}.png"
    finally:
        await runner.cleanup()


async def _watch_demo(out: Path, shots: Path) -> dict[str, Any]:
    seen: dict[str, Any] = {"forwarded": {}, "tiles": []}
    async with (
        MavlinkConnection("udpin:127.0.0.1:0") as qgc,  # where --forward sends (QGroundControl's role)
        _tile_server(seen["tiles"]) as tiles,
    ):
        listen = asyncio.create_task(_listen(qgc, seen["forwarded"]))
        try:
            return await _watch_demo_forwarded(out, shots, seen, qgc.local_address[1], tiles)
        finally:
            listen.cancel()


async def _watch_demo_forwarded(out: Path, shots: Path, seen: dict[str, Any], port: int,
                                tiles: str) -> dict[str, Any]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "utm_gcs", "demo", "--scenario", "fig1", "--vehicles", "2", "--web", "127.0.0.1:0",
        "--forward", f"udpout:127.0.0.1:{port}", "--tiles", tiles, "--out", str(out),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, env=_env(), cwd=ROOT)
    assert proc.stderr is not None and proc.stdout is not None
    lines: list[str] = []
    try:
        url = await _race(_url_from(proc.stderr, lines), proc, lines)
        drain = asyncio.create_task(_drain(proc.stderr, lines))
        async with Chromium() as page:
            await page.goto(url)
            # flying: both markers on the map and the table filled
            t1 = await _race(page.until("utm.frames > 1 && Object.keys(utm.markers()).length === 2 && utm.heat "
                                        "&& utm.totals.t_s !== null", "utm.totals.t_s"), proc, lines)
            seen["markers1"], seen["table1"] = await page.js("utm.markers()"), await page.js("utm.table()")
            seen["shot1"] = await page.screenshot(shots / "live-1.png")
            # 20 s of plan time later (and the table changed): the second picture
            before = json.dumps(json.dumps(seen["table1"]))
            seen["t2"] = await _race(page.until(f"utm.totals.t_s >= {t1} + 20 && "
                                                f"JSON.stringify(utm.table()) !== {before}", "utm.totals.t_s"),
                                     proc, lines)
            seen["t1"] = t1
            seen["markers2"], seen["table2"] = await page.js("utm.markers()"), await page.js("utm.table()")
            seen["pushed"] = await page.js("Object.fromEntries(utm.order.map(id => [id, utm.ops[id].vehicle.zeta_t]))")
            seen["shot2"] = await page.screenshot(shots / "live-2.png")
            # the slider: κ of a step the plans cross, then of the step after the last plan step
            await page.js("(() => { const d = document.getElementById('demand'); d.value = 'planned'; "
                          "d.dispatchEvent(new Event('change')); })()")
            steps = await page.js("utm.ops[utm.order[0]].plan.steps")
            seen["busy_step"], seen["empty_step"] = steps[len(steps) // 2], int(await page.js("slider.max"))
            seen["heat_busy"] = await _race(_slide(page, seen["busy_step"]), proc, lines)
            seen["shot_busy"] = await page.screenshot(shots / "heat-busy.png")
            seen["heat_empty"] = await _race(_slide(page, seen["empty_step"]), proc, lines)
            seen["shot_empty"] = await page.screenshot(shots / "heat-empty.png")
            async with aiohttp.ClientSession() as http:
                async with http.get(f"{url}api/kappa?step={seen['busy_step']}&demand=planned") as r:
                    seen["served_busy"] = await r.json()
            seen["page_errors"] = await page.js("utm.errors")
            seen["console_errors"] = list(page.errors)
        seen["exit"] = await proc.wait()
        await drain
        seen["lines"] = lines
    finally:
        if proc.returncode is None:
            proc.terminate()
            await proc.wait()
    return seen


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("demo-web")
    shots = tmp_path_factory.mktemp("screenshots")

    async def go() -> dict[str, Any]:
        async with asyncio.timeout(HANG_GUARD_S):
            return await _watch_demo(out / "demo", shots)

    seen = asyncio.run(go())
    print(f"\nlive-page screenshots: {shots}")
    seen["out"], seen["shots"] = out / "demo", shots
    return seen


def _moved_m(a: list[float], b: list[float]) -> float:
    dn = (b[0] - a[0]) * 111_320.0
    de = (b[1] - a[1]) * 111_320.0 * math.cos(math.radians(a[0]))
    return math.hypot(dn, de)


def test_the_live_page_follows_the_flight(live: dict[str, Any]) -> None:
    assert live["exit"] == 0, "".join(live["lines"])
    assert sum("web: http://127.0.0.1:" in line for line in live["lines"]) == 1  # the URL said once
    m1, m2 = live["markers1"], live["markers2"]
    assert set(m1) == set(m2) == {"a", "b"}
    for op in m1:  # 20 s of plan time at about 2 m/s: the marker moved by metres, not by rounding
        assert _moved_m(m1[op], m2[op]) > 5.0, (op, m1[op], m2[op])
    assert live["shot1"] != live["shot2"]
    # the table shows what the ground station pushed last, and it changed while they flew
    assert live["table1"] != live["table2"]
    for op, text in live["table2"].items():
        assert float(text) == pytest.approx(live["pushed"][op], abs=0.051), (op, text)


def test_demo_forwards_every_vehicles_mavlink(live: dict[str, Any]) -> None:
    assert any(line.startswith("forwarding the fleet's MAVLink to udpout:127.0.0.1:") for line in live["lines"])
    assert live["forwarded"]["HEARTBEAT"] >= {1, 2} and live["forwarded"]["GLOBAL_POSITION_INT"] >= {1, 2}


def test_the_slider_changes_the_heat_layer(live: dict[str, Any]) -> None:
    busy, empty = live["heat_busy"], live["heat_empty"]
    assert (busy["step"], empty["step"]) == (live["busy_step"], live["empty_step"])
    # the page draws what the server computed for that step, and a step with planned demand is hotter
    served = live["served_busy"]["cells"]
    assert busy["cells"] == len(served) >= 2 and busy["sum"] == pytest.approx(sum(k for *_, k in served), abs=1e-6)
    assert empty["cells"] == 0 and busy["max"] > empty["max"]
    assert live["shot_busy"] != live["shot_empty"]


def test_the_page_has_no_console_errors_and_draws_the_basemap_it_is_given(live: dict[str, Any]) -> None:
    assert live["console_errors"] == [] and live["page_errors"] == []
    assert live["tiles"] and all(re.fullmatch(r"/\d+/\d+/\d+\.png", p) for p in live["tiles"])


def test_replay_scrubbed_to_the_end_shows_every_track_complete(live: dict[str, Any]) -> None:
    out, shots = live["out"], live["shots"]
    doc = json.loads((out / "replay.json").read_text())
    want = {o["id"]: len(o["track"]) for o in doc["operations"] if o["track"]}
    assert set(want) == {"a", "b"} and min(want.values()) > 10
    assert f"utm-gcs replay {out}" in (out / "report.html").read_text()

    async def go() -> dict[str, Any]:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "utm_gcs", "replay", str(out), "--web", "127.0.0.1:0",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, env=_env(), cwd=ROOT)
        assert proc.stdout is not None
        lines: list[str] = []
        seen: dict[str, Any] = {}
        try:
            url = await _race(_url_from(proc.stdout, lines), proc, lines)
            async with Chromium() as page:
                await page.goto(url)
                await _race(page.until("utm.frames === 1 && utm.order.length === 2"), proc, lines)
                seen["start"] = await page.js("utm.tracksShown()")
                # play: the slider moves by itself; pause
                await page.js("document.getElementById('play').click()")
                await _race(page.until("Number(slider.value) > Number(slider.min) + 2"), proc, lines)
                await page.js("document.getElementById('play').click()")
                seen["paused"] = await page.js("slider.value")
                await page.js("(() => { slider.value = slider.max; slider.dispatchEvent(new Event('input')); })()")
                seen["end"] = await _race(page.until(
                    "Object.values(utm.tracksShown()).every(([n, total]) => n === total && total > 0)",
                    "utm.tracksShown()"), proc, lines)
                seen["end_markers"] = await page.js("utm.markers()")
                seen["shot"] = await page.screenshot(shots / "replay-end.png")
                seen["errors"] = list(page.errors) + await page.js("utm.errors")
            proc.terminate()
            seen["exit"] = await proc.wait()
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        return seen

    async def guarded() -> dict[str, Any]:
        async with asyncio.timeout(HANG_GUARD_S):
            return await go()

    seen = asyncio.run(guarded())
    print(f"\nreplay screenshot: {shots / 'replay-end.png'}")
    assert all(n < total for n, total in seen["start"].values())  # not all drawn at the start...
    assert {op: total for op, (_, total) in seen["end"].items()} == want  # ...every point of every track at the end
    g = load_scenario(doc["scenario"]).grid
    for o in doc["operations"]:  # each marker where its track ends
        _, e, n = o["track"][-1]
        assert _moved_m(seen["end_markers"][o["id"]], g.enu_to_geodetic([e, n, 0.0])[:2].tolist()) < 0.5, o["id"]
    assert seen["errors"] == [] and seen["exit"] == 0
