"""Load on the ANSP service: accepted operations per second, decision latency, stale rate.

Starts its own mosquitto on a free loopback port (the documented ACL configuration) and, per
level, a fresh ``utm-gcs ansp`` process (its own store), then runs N operator clients for
``--duration`` seconds each on the scenario (fig2 by default), with releases.

The clients are *load* clients, not planners: each sends a plan request for a random valid
path (a random walk of 8-30 steps over non-red cells, moves within l, no corner cut, checked
with the ANSP machine's own ``validate``), naming as ``based_on`` the latest seq seen on the
events topic (one watcher connection, as an up-to-date replica would have), and waits for the
decision. After an acceptance the client releases one of its live operations with probability
``--release-p`` and always when it holds more than ``--max-live``. A stale rejection is
followed by a new plan (a replan). So the figures are the ANSP's (and the broker's): what a
planner costs on the operator side is measured by ``bench/plan_throughput.py``.

Per level it prints one JSON line: accepted/s, decisions/s (plan and release answers), stale
rate, p50/p99 request->decision latency, failures by reason, the ANSP's RSS and CPU (from
/proc), this process's CPU, wall time and the machine load (os.getloadavg()).

With ``--store postgresql`` the ANSP keeps its log in a PostgreSQL server the bench starts in a
temporary folder (``utm_gcs.io.pgserver``, fsync on like sqlite's ``synchronous=FULL``; one fresh
database per level) instead of sqlite; ``--store both`` runs every level on each, sqlite first,
and prints the ratio of accepted/s. The PostgreSQL server's CPU is reported beside the ANSP's.

Usage: ``python bench/ansp_load.py [--levels 10,20,50,100] [--duration 60] [--scenario fig2]
[--store sqlite|postgresql|both]``.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import itertools
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mission.airspace import Zone  # noqa: E402
from mission.scenario import load_scenario  # noqa: E402
from utm_gcs.ansp import Ansp, PlanRequest, ReleaseRequest, decode_reply, encode  # noqa: E402
from utm_gcs.io.broker import LocalMosquitto  # noqa: E402
from utm_gcs.io.mqtt import MqttSettings, MqttTransport  # noqa: E402
from utm_gcs.io.topics import Topics  # noqa: E402

PASSWORD = "ansp-load-password"
MAX_CLIENTS = 200


class Paths:
    """Random valid plans on the scenario ``sc`` (checked by the ANSP machine's own rules)."""

    def __init__(self, sc, rng: random.Random) -> None:
        self.sc, self.rng = sc, rng
        self.check = Ansp(sc)
        zones = np.broadcast_to(sc.airspace().zones, sc.grid.shape)
        self.free = np.argwhere(zones[0] != Zone.RED)
        self.moves = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]

    def plan(self) -> np.ndarray:
        g = self.sc.grid
        while True:
            n = self.rng.randint(8, 30)
            k0 = self.rng.randint(0, g.n_steps - n - 1)
            i, j = (int(v) for v in self.free[self.rng.randrange(len(self.free))])
            cells = [[k0, i, j]]
            for k in range(1, n):
                dx, dy = self.rng.choice(self.moves)
                i, j = min(max(i + dx, 0), g.nx - 1), min(max(j + dy, 0), g.ny - 1)
                cells.append([k0 + k, i, j])
            arr = np.array(cells, dtype=np.int64)
            if self.check.validate(arr) is None:
                return arr


class Stats:
    def __init__(self) -> None:
        self.accepted = self.released = self.stale = self.decisions = 0
        self.latency_s: list[float] = []
        self.failures: collections.Counter[str] = collections.Counter()


async def watch_seq(url_settings: MqttSettings, topics: Topics, state: dict) -> None:
    async with MqttTransport(url_settings, client_id=f"load-watch-{os.getpid()}") as bus:
        await bus.subscribe(topics.events)
        state["ready"].set()
        async for _, payload in bus.messages():
            seq = json.loads(payload)["seq"]
            state["seq"] = max(state["seq"], seq)


async def client(name: str, settings: MqttSettings, topics: Topics, sc, state: dict, stats: Stats, end: float,
                 args, rng: random.Random) -> None:
    paths = Paths(sc, rng)
    ids = itertools.count(1)
    pending: dict[str, asyncio.Future] = {}
    live: list[str] = []
    async with MqttTransport(settings, client_id=f"{name}-{os.getpid()}") as bus:
        await bus.subscribe(topics.replies(name))

        async def read() -> None:
            async for _, payload in bus.messages():
                reply = decode_reply(payload)
                fut = pending.pop(getattr(reply, "req_id", "") or "", None)
                if fut is not None and not fut.done():
                    fut.set_result(reply)

        reader = asyncio.create_task(read())

        async def ask(req) -> object | None:
            fut = asyncio.get_running_loop().create_future()
            pending[req.req_id] = fut
            payload, t0 = encode(req), time.perf_counter()
            deadline = t0 + args.deadline_s
            while True:  # one deadline per request, the same request id on every re-send
                await bus.publish(topics.requests(name), payload)
                try:
                    reply = await asyncio.wait_for(
                        asyncio.shield(fut), min(args.nudge_s, deadline - time.perf_counter())
                    )
                except TimeoutError:
                    if time.perf_counter() >= deadline:
                        pending.pop(req.req_id, None)
                        stats.failures["timeout"] += 1
                        return None
                    continue
                stats.latency_s.append(time.perf_counter() - t0)
                stats.decisions += 1
                return reply

        try:
            while time.monotonic() < end:
                op = f"{name}.op{next(ids)}"
                reply = await ask(PlanRequest(f"{name}.{next(ids)}", op, state["seq"], paths.plan()))
                kind = type(reply).__name__
                if kind == "Accepted":
                    stats.accepted += 1
                    live.append(op)
                    while live and (len(live) > args.max_live or rng.random() < args.release_p):
                        gone = live.pop(rng.randrange(len(live)) if len(live) <= args.max_live else 0)
                        rel = await ask(ReleaseRequest(f"{name}.{next(ids)}", gone, "completed"))
                        if type(rel).__name__ == "Released":
                            stats.released += 1
                        elif rel is not None:
                            stats.failures[f"release-{getattr(rel, 'reason', type(rel).__name__)}"] += 1
                        if len(live) <= args.max_live:
                            break
                elif kind == "Rejected" and reply.reason == "stale":
                    stats.stale += 1
                elif reply is not None:
                    stats.failures[getattr(reply, "reason", None) or getattr(reply, "code", kind)] += 1
        finally:
            reader.cancel()


def proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def proc_mem_mb(pid: int) -> dict:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = round(int(value.split()[0]) / 1024, 1)
    return out


def server_cpu_s(pg) -> float:
    """CPU seconds of the PostgreSQL server: the postmaster, its live children (the backends, the
    WAL writer...) and the children it already reaped."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(stat.parent.name) == pg.proc.pid:
            total += sum(int(f) for f in fields[11:15]) / tick
        elif int(fields[1]) == pg.proc.pid:
            total += (int(fields[11]) + int(fields[12])) / tick
    return total


async def run_level(broker: LocalMosquitto, sc, n_clients: int, args, folder: Path, pg=None) -> dict:
    airspace = f"load{n_clients}"
    store = pg.create_database(f"{airspace}_{time.monotonic_ns()}") if pg else str(folder / f"store-{n_clients}")
    topics = Topics(airspace)
    pw = folder / "pw"
    pw.write_text(PASSWORD + "\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    log = open(folder / f"ansp-{n_clients}.log", "w")
    ansp = subprocess.Popen([sys.executable, "-m", "utm_gcs", "ansp", "--mqtt", f"mqtt://ansp@127.0.0.1:{broker.port}",
                             "--password-file", str(pw), "--airspace", airspace, "--scenario", args.scenario,
                             "--store", store], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=log, text=True)
    try:
        line = await asyncio.wait_for(asyncio.to_thread(ansp.stdout.readline), 60)
        while line.startswith(("ansp standby", "ansp leading")):  # a shared store: it leads, being alone
            line = await asyncio.wait_for(asyncio.to_thread(ansp.stdout.readline), 60)
        if not line.startswith("ansp ready"):
            raise RuntimeError(f"the ANSP did not start: {line!r}")
        state = {"seq": 0, "ready": asyncio.Event()}
        settings = lambda user: MqttSettings("127.0.0.1", broker.port, user, PASSWORD)  # noqa: E731
        watcher = asyncio.create_task(watch_seq(settings("ansp"), topics, state))
        await asyncio.wait_for(state["ready"].wait(), 30)
        stats = Stats()
        cpu0, wall0, own0 = proc_cpu_s(ansp.pid), time.monotonic(), time.process_time()
        db0 = server_cpu_s(pg) if pg else 0.0
        end = time.monotonic() + args.duration
        await asyncio.gather(*(client(f"load-{n}", settings(f"load-{n}"), topics, sc, state, stats, end, args,
                                      random.Random(args.seed * 1000 + n)) for n in range(n_clients)))
        wall = time.monotonic() - wall0
        cpu = proc_cpu_s(ansp.pid) - cpu0
        db_cpu = server_cpu_s(pg) - db0 if pg else None
        mem = proc_mem_mb(ansp.pid)
        watcher.cancel()
        await asyncio.gather(watcher, return_exceptions=True)
    finally:
        ansp.terminate()
        try:
            ansp.wait(20)
        except subprocess.TimeoutExpired:
            ansp.kill()
        log.close()
    lat = np.array(stats.latency_s) if stats.latency_s else np.zeros(1)
    plans = stats.accepted + stats.stale + sum(v for k, v in stats.failures.items() if not k.startswith("release"))
    return {
        "clients": n_clients,
        "store": "postgresql" if pg else "sqlite",
        "scenario": args.scenario,
        "wall_s": round(wall, 2),
        "accepted_per_s": round(stats.accepted / wall, 1),
        "decisions_per_s": round(stats.decisions / wall, 1),
        "accepted": stats.accepted,
        "released": stats.released,
        "stale": stats.stale,
        "stale_rate": round(stats.stale / max(plans, 1), 3),
        "p50_ms": round(float(np.percentile(lat, 50)) * 1e3, 1),
        "p99_ms": round(float(np.percentile(lat, 99)) * 1e3, 1),
        "failures": dict(stats.failures),
        "ansp": {
            "cpu_s": round(cpu, 2),
            "cpu_of_one_core": round(cpu / wall, 3),
            "rss_mb": mem.get("VmRSS"),
            "peak_rss_mb": mem.get("VmHWM"),
        },
        "postgres_cpu_s": None if db_cpu is None else round(db_cpu, 2),
        "bench_process_cpu_s": round(time.process_time() - own0, 2),
        "loadavg": [round(x, 2) for x in os.getloadavg()],
    }


async def main_async(args) -> None:
    sc = load_scenario(args.scenario)
    levels = [int(x) for x in args.levels.split(",")]
    if max(levels) > MAX_CLIENTS or min(levels) < 1:
        raise SystemExit(f"ansp_load: levels must be 1..{MAX_CLIENTS}")
    stores = ["sqlite", "postgresql"] if args.store == "both" else [args.store]
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        users = ["ansp"] + [f"load-{n}" for n in range(max(levels))]
        pg = None
        if "postgresql" in stores:
            from utm_gcs.io.pgserver import LocalPostgres

            pg_folder = tempfile.mkdtemp(prefix="utm-gcs-bench-pg-")  # not under tmp: the server's user reads it
            stack.callback(shutil.rmtree, pg_folder, True)
            pg = stack.enter_context(LocalPostgres(pg_folder, fsync=True))
        with LocalMosquitto(Path(tmp) / "broker", users, PASSWORD) as broker:
            for n in levels:
                rate = {}
                for kind in stores:
                    row = await asyncio.wait_for(run_level(broker, sc, n, args, Path(tmp),
                                                           pg if kind == "postgresql" else None), args.duration + 120)
                    rate[kind] = row["accepted_per_s"]
                    print(json.dumps(row), flush=True)
                if len(rate) == 2:
                    print(json.dumps({"clients": n, "postgresql_over_sqlite": round(rate["postgresql"] /
                                                                                    max(rate["sqlite"], 1e-9), 2)}),
                          flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--levels", default="10,20,50,100", help="comma-separated numbers of clients")
    p.add_argument("--duration", type=float, default=60.0, help="seconds per level")
    p.add_argument("--scenario", default="fig2")
    p.add_argument("--release-p", type=float, default=0.35, help="chance of a release after each acceptance")
    p.add_argument("--max-live", type=int, default=10, help="most live operations one client holds")
    p.add_argument("--deadline-s", type=float, default=10.0, help="one deadline per request, re-sends included")
    p.add_argument("--nudge-s", type=float, default=3.0, help="re-send an unanswered request after this long")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--store", choices=["sqlite", "postgresql", "both"], default="sqlite",
                   help="where the ANSP keeps its log (both: each level on each, and their ratio)")
    asyncio.run(main_async(p.parse_args()))


if __name__ == "__main__":
    main()
