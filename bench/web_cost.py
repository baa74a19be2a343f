"""What the live page (``--web``) costs the flight loop: CPU time, measured, not guessed.

1. **The city demo, 10 vehicles, with a page connected.** ``run_demo`` runs in this process with
   ``--web``; a WebSocket client in another process (so its CPU is not counted) reads every frame
   and asks for κ of the current step once a second (what the page does while it follows the flight).
   The server counts the CPU its own thread spends building, encoding and sending frames and
   answering κ (:attr:`~utm_gcs.web.server.WebServer.cpu_s`); the ratio is that over this
   process's CPU during the flight (ground station, ANSP, operators: ``time.process_time``).
2. **100 vehicles, synthetic.** The executor's reports of N vehicles growing as in flight (track and
   ζ at 10 Hz of plan time, the plan clock at 10×), and :meth:`LiveSource.frame` + JSON five times a
   second: CPU per frame, per wall second, bytes per frame; and κ of one step of the city grid.

    python bench/web_cost.py                 # both
    python bench/web_cost.py --no-demo       # the synthetic part only
    python bench/web_cost.py --write-docs    # and the figures into docs/benchmarks.md
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import numpy as np  # noqa: E402

from mission.scenario import load_scenario  # noqa: E402
from utm_gcs.live import FleetProgress  # noqa: E402
from utm_gcs.monitor import FlightReport  # noqa: E402
from utm_gcs.web.state import LiveSource  # noqa: E402

CLIENT = r"""
import asyncio, json, sys, aiohttp
async def main(url):
    frames = nbytes = kappas = 0
    step = None
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(url + "ws", max_msg_size=0) as ws:
            async for m in ws:
                frames += 1; nbytes += len(m.data)
                t = json.loads(m.data)["totals"]["t_s"]
                if t is not None and int(t // 10) != step:  # the page asks for κ when the step changes
                    step = int(t // 10)
                    async with s.get(f"{url}api/kappa?step={max(step, 0)}") as r:
                        await r.read(); kappas += 1
    print(json.dumps({"frames": frames, "bytes": nbytes, "kappa_requests": kappas}))
asyncio.run(main(sys.argv[1]))
"""


async def _demo(out: Path) -> dict:
    from utm_gcs.demo import DemoOptions, run_demo
    from utm_gcs.web import server as web_server

    servers: list = []
    enter = web_server.WebServer.__aenter__

    async def keep(self):  # the bench's handle on the server the demo starts (to read its counters)
        servers.append(self)
        return await enter(self)

    web_server.WebServer.__aenter__ = keep  # type: ignore[method-assign]
    marks: dict = {}
    client: list = []

    async def watch() -> None:
        while not servers or servers[0].port == 0:
            await asyncio.sleep(0.05)
        srv = servers[0]
        client.append(await asyncio.create_subprocess_exec(sys.executable, "-c", CLIENT, srv.url,
                                                           stdout=subprocess.PIPE))
        while srv.source.p.executor is None or srv.source.p.plan_time() is None:
            await asyncio.sleep(0.05)
        marks["flight"] = (time.process_time(), srv.cpu_s, time.monotonic(), srv.build_cpu_s, srv.kappa_cpu_s)

    load0 = os.getloadavg()
    cpu0, wall0 = time.process_time(), time.monotonic()
    watcher = asyncio.create_task(watch())
    run = await run_demo(DemoOptions(scenario="city", out=out, web="127.0.0.1:0"), err=open(os.devnull, "w"))
    cpu1, wall1 = time.process_time(), time.monotonic()
    watcher.cancel()
    web_server.WebServer.__aenter__ = enter  # type: ignore[method-assign]
    srv = servers[0]
    got = json.loads((await client[0].communicate())[0] or b"{}")
    fcpu0, fweb0, fwall0, fbuild0, fkappa0 = marks["flight"]
    flight_cpu = cpu1 - fcpu0
    flight_web = srv.cpu_s - fweb0
    return {"scenario": "city", "vehicles": len(run.ops),
            "completed": sum(o.status == "completed" for o in run.ops),
            "process_cpu_s": round(cpu1 - cpu0, 2), "wall_s": round(wall1 - wall0, 1),
            "flight_cpu_s": round(flight_cpu, 2), "flight_wall_s": round(wall1 - fwall0, 1),
            "web_cpu_s_in_flight": round(flight_web, 3), "web_cpu_s_total": round(srv.cpu_s, 3),
            "web_build_cpu_s_in_flight": round(srv.build_cpu_s - fbuild0, 3),
            "web_kappa_cpu_s_in_flight": round(srv.kappa_cpu_s - fkappa0, 3),
            "web_build_and_kappa_share": round((srv.build_cpu_s - fbuild0 + srv.kappa_cpu_s - fkappa0)
                                               / max(flight_cpu - flight_web, 1e-9), 4),
            "web_share_of_flight_loop_cpu": round(flight_web / max(flight_cpu - flight_web, 1e-9), 4),
            "target_share": 0.05, "frames": srv.frames, "frame_hz": round(srv.frames / (wall1 - wall0), 2),
            "sent_bytes": srv.sent_bytes, "client": got,
            "load_avg_1min": [round(load0[0], 2), round(os.getloadavg()[0], 2)]}


def _synthetic(n: int, plan_s: float, speedup: float = 10.0, rate_hz: float = 5.0) -> dict:
    sc = load_scenario("city")
    g = sc.grid
    rng = np.random.default_rng(0)
    reports = [FlightReport(f"op{k}", k + 1, status="flying") for k in range(n)]
    p = FleetProgress(total=n, planned=n)
    p.executor = SimpleNamespace(reports=reports)
    p.airspace = sc.airspace()
    for k in range(n):  # a straight plan per vehicle, for the κ and the plan lines
        i0, j0 = rng.integers(0, g.nx), rng.integers(0, g.ny)
        steps = np.arange(0, 30)
        cells = np.column_stack([steps, np.clip(i0 + steps // 3, 0, g.nx - 1), np.full(30, j0)])
        p.plans[f"op{k}"] = cells
        p.airspace.d[cells[:, 0], cells[:, 1], cells[:, 2]] += 1
    src = LiveSource(sc, p)
    pos = rng.uniform(0, g.nx * g.cell_m, size=(n, 2))
    per_frame_plan_s = speedup / rate_hz
    t = 0.0
    cpu = kcpu = 0.0
    frames = kreq = 0
    nbytes = 0
    while t < plan_s:
        for _ in range(int(round(per_frame_plan_s * 10))):  # 10 Hz of plan time between two frames
            t += 0.1
            pos += rng.normal(0, 0.2, size=pos.shape)
            for k, r in enumerate(reports):
                r.track.append((t, float(pos[k, 0]), float(pos[k, 1])))
                r.zeta.append((t, t - 0.3))
                r.steps_total = int(t // g.dt_s)
                r.steps_in_cell = r.steps_total
        c0 = time.process_time()
        text = json.dumps(src.frame())
        cpu += time.process_time() - c0
        frames += 1
        nbytes += len(text)
        if frames % 5 == 0:  # once a second, as a page following the flight asks (flown demand behind)
            c0 = time.process_time()
            json.dumps(src.kappa(max(0, int(t // g.dt_s)), "flown"))
            kcpu += time.process_time() - c0
            kreq += 1
    c0 = time.process_time()
    for s in range(20):
        json.dumps(src.kappa(s, "planned"))
    kappa_ms = (time.process_time() - c0) / 20 * 1e3
    c0 = time.process_time()
    full = json.dumps(src.full())
    full_ms = (time.process_time() - c0) * 1e3
    per_frame_ms = cpu / frames * 1e3
    return {"vehicles": n, "plan_s": plan_s, "frames": frames, "cpu_ms_per_frame": round(per_frame_ms, 3),
            "cpu_share_of_one_core_at_5_hz": round(per_frame_ms * rate_hz / 1e3, 4),
            "bytes_per_frame": nbytes // frames, "kappa_planned_ms": round(kappa_ms, 3),
            "kappa_flown_ms_while_following": round(kcpu / max(kreq, 1) * 1e3, 3),
            "full_ms_after_run": round(full_ms, 1), "full_bytes_after_run": len(full)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-demo", action="store_true")
    ap.add_argument("--plan-s", type=float, default=300.0, help="synthetic flight length, plan seconds")
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    doc: dict = {"cpus": os.cpu_count()}
    if not args.no_demo:
        with tempfile.TemporaryDirectory() as tmp:
            doc["demo"] = asyncio.run(_demo(Path(tmp) / "demo"))
    doc["synthetic"] = [_synthetic(n, args.plan_s) for n in (10, 100)]
    doc["load_avg"] = [round(x, 2) for x in os.getloadavg()]
    text = json.dumps(doc, indent=1)
    print(text)
    if args.write_docs:
        from docs_section import machine_state, replace_section

        replace_section("web_cost", f"{machine_state()}\n\n```json\n{text}\n```\n")


if __name__ == "__main__":
    main()
