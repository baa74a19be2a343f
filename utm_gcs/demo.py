"""``utm-gcs demo``: the whole system end to end on one machine.

1. **Fleet.** A ``vehicle-sim`` process with one vehicle per operation, each on its own loopback
   UDP port (as ArduPilot SITL instances are), or the external vehicles at ``--connect``. Every
   vehicle gets its own MAVLink connection and tlog.
2. **ANSP and operators.** The ANSP (Algorithm 1, event log in ``OUT/ansp``) runs in this process
   on the in-process bus, or on an MQTT broker with ``--mqtt``; ``--operators`` operator clients
   plan the scenario's operations concurrently on their replicas' RFTT cost maps and ask the ANSP
   to accept them (stale plans are replanned).
3. **Baselines.** The same operations planned sequentially offline on the two RFTT-off cost maps
   (zones-only, time-collapsed), for the report's congestion comparison.
4. **Flight.** Each accepted plan becomes a trajectory within the vehicle's own WPNAV limits (read
   from it) and a mission (QGC ``.plan`` files are written); the
   :class:`~utm_gcs.io.executor.FleetExecutor` flies them all with the time-critical controller as
   outer loop. Each completion or abort is released at the ANSP by its operator.
5. **Report.** :func:`utm_gcs.report.write_report` writes ``report.html``, the PNG figures,
   ``summary.json`` and GeoJSON; ``plans.json`` (readable by ``utm-gcs fly``) is written here.

A rich live view on stderr shows the phase, the counts of operations planned / airborne /
completed / aborted, the plan time, the current maximum congestion, and one row per vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mission.airspace import Zone
from mission.errors import MissionError, PlanningError
from mission.planners import Operation, Plan, plan_sequence
from mission.scenario import Scenario, load_scenario
from mission.timecritical import ControllerParams, neighbour_matrix
from utm_gcs.ansp.errors import AnspError
from utm_gcs.ansp.machine import AnspConfig
from utm_gcs.demo_data import DemoOp, DemoRun
from utm_gcs.fly import (check_near_grid, flight_for, forward_links, operation_entry, plans_document, read_vehicle,
                         scenario_ref, serve_web)
from utm_gcs.io.bus import InProcessBroker
from utm_gcs.io.connection import IoError, MavlinkConnection
from utm_gcs.io.errors import BusError
from utm_gcs.io.executor import EventKind, ExecutorEvent, FleetExecutor, Flight, FlightOptions
from utm_gcs.io.operator import OperatorClient
from utm_gcs.io.serve import Connect, failure_reason, serve_ansp
from utm_gcs.io.session import MavRouter, VehicleSession
from utm_gcs.io.topics import Topics, acl_allows
from utm_gcs.live import FleetProgress, FleetView, event_line
from mission.trajectory import Trajectory
from utm_gcs.protocol.errors import MissionBuildError, ProtocolError
from utm_gcs.protocol.plan_mission import WaypointNav, build_mission
from utm_gcs.web.state import write_replay

__all__ = ["DemoOptions", "SimFleet", "run_demo"]

AIRSPACE = "demo"
BASELINES = ("zones-only", "time-collapsed")
AUTO_SPEEDUP = 10.0  # --speedup auto: the built-in fleet runs this fast at most, slower if the machine cannot hold it


@dataclass(frozen=True)
class DemoOptions:
    """The demo's knobs (the ``utm-gcs demo`` flags)."""

    scenario: str = "city"
    vehicles: int | None = None          # fly the first N operations (default: all of the scenario's)
    speedup: float | None = None         # of the built-in fleet; None: auto (up to AUTO_SPEEDUP, paced)
    mode: str = "guided"
    mqtt: str | None = None              # broker URL; default: the in-process bus
    password: str | None = None          # broker password (every identity), if not in the URL
    connect: tuple[str, ...] = ()        # external vehicles instead of the built-in fleet
    out: Path = Path("out/demo")
    operators: int = 3
    planner: str = "exact"
    seed: int | None = None
    wind_m_s: float = 3.0
    noise_m_s2: float = 0.3
    timeout_s: float | None = None       # wall seconds for the flight phase
    params: tuple[tuple[str, float], ...] = ()  # set on every vehicle before its limits are read
    signing_key: bytes | None = None     # MAVLink 2 signing on the --connect links
    web: str | None = None               # --web [HOST:PORT]: the live page ("" : 127.0.0.1, a free port)
    tiles: str | None = None             # --tiles URL: a basemap for the page
    forward: tuple[str, ...] = ()        # --forward URL: every vehicle's MAVLink to these endpoints too

    def __post_init__(self) -> None:
        if self.vehicles is not None and self.vehicles < 1:
            raise MissionError(f"--vehicles must be at least 1, got {self.vehicles}")
        if self.speedup is not None and not (self.speedup > 0 and np.isfinite(self.speedup)):
            raise MissionError(f"--speedup must be a positive number or auto, got {self.speedup}")
        if self.mode not in ("auto", "guided"):
            raise MissionError(f"--mode must be auto or guided, got {self.mode!r}")
        if self.operators < 1:
            raise MissionError(f"--operators must be at least 1, got {self.operators}")
        if self.signing_key is not None and not self.connect:
            raise MissionError("--signing-key signs the --connect links; the built-in vehicle-sim does not sign")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["out"] = str(self.out)
        d["connect"] = list(self.connect)
        d["params"] = dict(self.params)
        d.pop("password")
        d["signing"] = d.pop("signing_key") is not None
        return d


# -- the built-in fleet ------------------------------------------------------------------------------
class SimFleet:
    """A ``vehicle-sim`` process: ``count`` vehicles at ``home`` on their own loopback UDP ports.

    ``endpoints`` are ``(system id, "udpout:127.0.0.1:PORT")`` once entered; the process's stdout
    and stderr both go to ``log``, line by line as they come. The simulator paces itself on the
    ground station (vehicle-sim's notes, "Pacing"): ``speedup`` is the most it runs, a busy machine
    gets less. It runs in a session of its own, so a terminal's Ctrl-C reaches the demo, which then
    stops it, not the vehicles first; it exits by itself if the demo is killed.
    """

    def __init__(self, count: int, home: tuple[float, float, float], *, speedup: float, wind_m_s: float = 0.0,
                 noise_m_s2: float = 0.0, seed: int = 0, log: Path | None = None, boot_s: float = 1.0) -> None:
        self.argv = [sys.executable, "-m", "vehicle_sim", "--count", str(count), "--udp", "127.0.0.1:0",
                     "--home", ",".join(f"{v:.7f}" for v in home), "--speedup", f"{speedup:g}",
                     "--boot-time", f"{boot_s:g}", "--seed", str(seed), "--exit-with-parent",
                     "--wind", f"{wind_m_s:g},250", "--gust", f"{wind_m_s / 4:g}", "--noise", f"{noise_m_s2:g}"]
        self.log = log
        self.endpoints: list[tuple[int, str]] = []
        self._proc: asyncio.subprocess.Process | None = None
        self._log: Any = None                   # the log, opened for appending (shared with the child's stderr)
        self._drain: asyncio.Task[None] | None = None

    async def __aenter__(self) -> SimFleet:
        if self.log is not None:
            self.log.write_bytes(b"")
            self._log = self.log.open("ab", buffering=0)
        err = self._log if self._log is not None else asyncio.subprocess.DEVNULL
        self._proc = await asyncio.create_subprocess_exec(*self.argv, stdout=asyncio.subprocess.PIPE, stderr=err,
                                                          start_new_session=True)
        assert self._proc.stdout is not None
        try:
            async with asyncio.timeout(30):
                while True:
                    raw = await self._proc.stdout.readline()
                    self._keep(raw)
                    line = raw.decode()
                    if not line:
                        raise IoError(f"vehicle-sim exited before it was ready (see {self.log})")
                    m = re.match(r"endpoint udp:([\d.]+):(\d+) \(sysid (\d+)\)", line)
                    if m:
                        self.endpoints.append((int(m.group(3)), f"udpout:{m.group(1)}:{m.group(2)}"))
                    if line.startswith("ready"):
                        break
        except TimeoutError:
            await self.__aexit__(None, None, None)
            raise IoError("vehicle-sim did not become ready within 30 s") from None
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        self._drain = asyncio.create_task(self._copy_stdout())
        return self

    def _keep(self, raw: bytes) -> None:
        if self._log is not None and raw:
            self._log.write(raw)

    async def _copy_stdout(self) -> None:
        """The simulator's stdout after ``ready`` into the log (and the pipe kept from filling up)."""
        assert self._proc is not None and self._proc.stdout is not None
        while raw := await self._proc.stdout.readline():
            self._keep(raw)

    async def __aexit__(self, *exc: object) -> None:
        p = self._proc
        if p is not None and p.returncode is None:
            p.terminate()
            try:
                async with asyncio.timeout(10):
                    await p.wait()
            except TimeoutError:
                p.kill()
                await p.wait()
        if self._drain is not None:
            with contextlib.suppress(Exception):
                async with asyncio.timeout(5):
                    await self._drain
        if self._log is not None:
            self._log.close()
            self._log = None


# -- the run -------------------------------------------------------------------------------------
def _connector(o: DemoOptions) -> Connect:
    if o.mqtt is None:
        broker = InProcessBroker(acl=acl_allows)
        return lambda user: (lambda: broker.client(user))
    from utm_gcs.io.mqtt import MqttSettings
    from utm_gcs.io.serve import mqtt_connector

    try:
        settings = MqttSettings.from_url(o.mqtt)
    except ValueError as exc:
        raise MissionError(f"--mqtt: {exc}") from None
    return mqtt_connector(settings, o.password)


def _baselines(sc: Scenario, ops: Sequence[Operation], planner: str) -> dict[str, list[np.ndarray]]:
    out: dict[str, list[np.ndarray]] = {}
    for mode in BASELINES:
        res = plan_sequence(sc.costmap(mode), ops, planner=planner, pp=sc.planner, fallback="exact")
        out[mode] = [r.cells for r in res if isinstance(r, Plan)]
    return out


async def _plan_on_the_bus(sc: Scenario, ops: Sequence[Operation], clients: Sequence[OperatorClient],
                           progress: FleetProgress, view: FleetView) -> dict[str, DemoOp]:
    result: dict[str, DemoOp] = {}

    async def plan_all(c: OperatorClient, mine: Sequence[Operation]) -> None:
        for op in mine:
            stale = c.stale_rejections
            try:
                plan = await c.plan(op.start, op.goal, op.t0, op_id=op.op_id, timeout=120)
            except (PlanningError, AnspError, BusError) as exc:
                why = failure_reason(exc)
                result[op.op_id] = DemoOp(op.op_id, c.name, "rejected", f"{why}: {exc}")
                progress.rejected += 1
                progress.log("rejected", op.op_id, reason=why)
                view.say(f"{op.op_id}: not planned ({why})")
                continue
            finally:
                for _ in range(c.stale_rejections - stale):
                    progress.log("stale", op.op_id, reason=f"{c.name} replanned on a newer map")
            result[op.op_id] = DemoOp(op.op_id, c.name, "planned", cells=np.asarray(plan.cells),
                                      cost=float(plan.cost))
            progress.planned += 1
            progress.plans[op.op_id] = result[op.op_id].cells
            progress.log("accepted", op.op_id, reason=f"by the ANSP for {c.name}")

    for c in clients:
        await c.wait_synced(0, timeout=60)
    await asyncio.gather(*(plan_all(c, ops[n::len(clients)]) for n, c in enumerate(clients)))
    return {op.op_id: result[op.op_id] for op in ops}


def _plans_doc(sc: Scenario, ref: str, ops: Sequence[Operation], demo_ops: dict[str, DemoOp],
               planner: str, seed: int | None) -> dict[str, Any]:
    entries = []
    for op in ops:
        d = demo_ops[op.op_id]
        outcome = ({"status": "planned", "planner": planner, "cost": d.cost, "cells": d.cells.tolist()}
                   if d.cells is not None
                   else {"status": "failed", "reason": d.reason})
        entries.append(operation_entry(op, operator=d.operator, **outcome))
    return plans_document(sc, ref, entries, planner=planner, seed=seed)


async def run_demo(o: DemoOptions, *, err: TextIO = sys.stderr, live: bool | None = None) -> DemoRun:
    """Run the demo (module notes) and write its outputs into ``o.out``; returns the run."""
    from utm_gcs.report import write_report

    wall0 = time.monotonic()
    sc = load_scenario(o.scenario, seed=o.seed)
    ops = list(sc.operations)
    if o.vehicles is not None:
        if o.vehicles > len(ops):
            print(f"utm-gcs demo: scenario {sc.name} has {len(ops)} operations; flying all {len(ops)} on "
                  f"{len(ops)} vehicles (--vehicles {o.vehicles} asks for more)", file=err)
        ops = ops[:o.vehicles]
    if not ops:
        raise MissionError(f"scenario {sc.name} has no operations")
    out = o.out
    out.mkdir(parents=True, exist_ok=True)
    for sub in ("ansp", "tlogs", "missions"):
        shutil.rmtree(out / sub, ignore_errors=True)  # a previous run's outputs in this folder
    (out / "tlogs").mkdir()
    (out / "missions").mkdir()
    progress = FleetProgress(total=len(ops))
    stats: dict[str, Any] = {}
    live = bool(getattr(err, "isatty", lambda: False)()) if live is None else live
    g = sc.grid
    red = sc.zones == Zone.RED
    connect = _connector(o)
    failure: BaseException | None = None
    ansp_failure: list[BaseException] = []
    with FleetView(progress, err, live=live) as view:
        async with contextlib.AsyncExitStack() as stack:
            if o.web is not None:
                await serve_web(stack, view.say, sc, progress, o.web, o.tiles)
            # 1. the fleet (it boots while we plan)
            if o.connect:
                urls = list(o.connect)
                view.phase(f"connecting to {len(urls)} link(s): {', '.join(urls)}")
            else:
                asked = f"auto (at most {AUTO_SPEEDUP:g}×)" if o.speedup is None else f"{o.speedup:g}×"
                view.phase(f"starting vehicle-sim: {len(ops)} vehicles, speed-up {asked}, paced on the ground station")
                fleet = await stack.enter_async_context(SimFleet(
                    len(ops), (g.origin_lat_deg, g.origin_lon_deg, 10.0), speedup=o.speedup or AUTO_SPEEDUP,
                    wind_m_s=o.wind_m_s,
                    noise_m_s2=o.noise_m_s2, seed=o.seed or 0, log=out / "vehicle-sim.log"))
                urls = [u for _, u in fleet.endpoints]
            tlogs = [out / "tlogs" / (f"link{n + 1}.tlog" if o.connect else f"vehicle{n + 1}.tlog")
                     for n in range(len(urls))]
            routers = []
            for url, tlog in zip(urls, tlogs):
                conn = await stack.enter_async_context(MavlinkConnection(url, tlog=tlog, signing_key=o.signing_key))
                routers.append(await stack.enter_async_context(MavRouter(conn)))
            if o.forward:
                await forward_links(stack, view.say, [r.connection for r in routers], o.forward)
            # 2. the ANSP and the operators
            view.phase("ANSP up; operators planning on the RFTT cost map")
            stop = asyncio.Event()
            ansp = asyncio.create_task(serve_ansp(sc, connect, airspace=AIRSPACE, store_dir=str(out / "ansp"),
                                                  config=AnspConfig(), stop=stop.wait))

            async def stop_ansp() -> None:
                stop.set()
                try:
                    stats["ansp_seq"] = await ansp
                except Exception as exc:  # the report is still written; the run then fails with it
                    ansp_failure.append(exc)
                    view.say(f"the ANSP stopped with an error: {exc}")

            stack.push_async_callback(stop_ansp)
            topics = Topics(AIRSPACE)
            clients = [await stack.enter_async_context(
                OperatorClient(connect(f"operator{k + 1}"), sc, f"operator{k + 1}", topics, planner=o.planner))
                for k in range(min(o.operators, len(ops)))]
            progress.airspace = clients[0].replica.ledger.airspace
            t_plan = time.monotonic()
            demo_ops = await _plan_on_the_bus(sc, ops, clients, progress, view)
            stats["planning_wall_s"] = time.monotonic() - t_plan
            stats["stale_rejections"] = sum(c.stale_rejections for c in clients)
            plans_doc = _plans_doc(sc, scenario_ref(o.scenario, sc), ops, demo_ops, o.planner, o.seed)
            (out / "plans.json").write_text(json.dumps(plans_doc, indent=1))
            view.say(
                f"planned {progress.planned} of {len(ops)} operations "
                f"({stats['stale_rejections']} stale replans) in {stats['planning_wall_s']:.1f} s "
                f"-> {out / 'plans.json'}"
            )
            view.phase("planning the RFTT-off baselines offline")
            baseline = _baselines(sc, ops, o.planner)
            # 3. vehicles for the planned operations
            planned = [d for d in demo_ops.values() if d.cells is not None]
            owner = {d.op_id: next(c for c in clients if c.name == d.operator) for d in planned}
            releases: list[asyncio.Task[Any]] = []

            def release(op_id: str, reason: str) -> None:
                task = asyncio.get_running_loop().create_task(owner[op_id].release(op_id, reason, timeout=30))
                task.add_done_callback(lambda t: t.cancelled() or t.exception() or progress.log("released", op_id,
                                                                                                reason=reason))
                releases.append(task)

            flights: list[Flight] = []
            if planned:
                view.phase("waiting for the vehicles' heartbeats")
                sessions = await _sessions(routers, len(planned), stack)
                for s in sessions:
                    await check_near_grid(s, g)
                if not o.connect:
                    _say_speedup(view, o, stats, routers)
                read = await asyncio.gather(*(read_vehicle(s, o.params) for s in sessions), return_exceptions=True)
                for d, s, got in zip(planned, sessions, read):
                    d.system_id = s.system_id
                    if isinstance(got, BaseException):
                        if not isinstance(got, (IoError, ConnectionError, TimeoutError, ProtocolError)):
                            raise got
                        d.status, d.reason = "aborted", f"vehicle {s.system_id}: {got}"  # this one only
                        view.say(f"{d.op_id}: not flown: {d.reason}")
                        release(d.op_id, "aborted")
                        continue
                    try:
                        flight = flight_for(sc, red, d.op_id, d.cells, s, got)
                    except MissionError as exc:
                        d.status, d.reason = "aborted", str(exc)
                        release(d.op_id, "aborted")
                        continue
                    _write_mission(out / "missions", d, flight.trajectory, red, sc.alt_m, got.nav)
                    flights.append(flight)
                    d.tlog = tlogs[routers.index(s.router)]
            # 4. fly
            if flights:
                params = ControllerParams.for_vehicles([f.vehicle.limits for f in flights])  # type: ignore[union-attr]
                adj = neighbour_matrix([f.cells for f in flights], r_cells=2, m_steps=2)
                stats["theta_s"] = params.theta_s

                def on_event(e: ExecutorEvent) -> None:
                    view.say(event_line(e))
                    progress.log(e.kind.value, e.op_id, e.t_s, e.reason)
                    if e.kind is EventKind.COMPLETED:
                        release(e.op_id, "completed")
                    elif e.kind is EventKind.ABORTED:
                        release(e.op_id, "aborted")

                options = FlightOptions(mode=o.mode, alt_m=sc.alt_m)
                ex = FleetExecutor(g, flights, params, adj, options, on_event=on_event, red=red)
                progress.executor = ex
                view.phase(f"flying {len(flights)} operation(s) in {o.mode.upper()} with the time-critical outer loop")
                t_fly = time.monotonic()
                try:
                    await ex.run(timeout=o.timeout_s)
                except (Exception, asyncio.CancelledError) as exc:  # keep what was flown: partial report
                    failure = exc
                    view.say(f"flight stopped: {_why(exc, o)}")
                stats["flight_wall_s"] = time.monotonic() - t_fly
                _flight_stats(stats, ex, view)
                for r in ex.reports:
                    d = demo_ops[r.op_id]
                    d.status, d.reason = r.status, r.reason
                    if r.status not in ("completed", "aborted"):
                        d.status, d.reason = "aborted", f"demo stopped before the end: {_why(failure, o)}"
                        release(d.op_id, "aborted")
                    d.steps_total, d.steps_in_cell = r.steps_total, r.steps_in_cell
                    d.max_schedule_error_s = r.max_schedule_error_s
                    d.track = np.asarray(r.track, dtype=float).reshape(-1, 3)
                    d.zeta = np.asarray(r.zeta, dtype=float).reshape(-1, 2)
            if releases:
                for res in await asyncio.gather(*releases, return_exceptions=True):
                    if isinstance(res, BaseException):
                        view.say(f"release failed at the ANSP: {res}")
            view.phase("writing the report")
        stats["wall_s"] = time.monotonic() - wall0
        run = DemoRun(sc, list(demo_ops.values()), settings=o.to_dict(), baseline=baseline, stats=stats)
        write_replay(out, scenario_ref(o.scenario, sc), o.seed, sc, run.ops, progress.events)
        write_report(run, out)
        view.phase(f"{'stopped' if failure else 'done'} in {stats['wall_s']:.0f} s: {out / 'report.html'}")
    if isinstance(failure, TimeoutError):
        raise IoError(f"{_why(failure, o)}; the partial report is in {out / 'report.html'}")
    if failure is not None:
        raise failure
    if ansp_failure:
        raise AnspError(f"the ANSP stopped with an error: {ansp_failure[0]}; the report is in {out / 'report.html'}")
    return run


def _say_speedup(view: FleetView, o: DemoOptions, stats: dict[str, Any], routers: Sequence[MavRouter]) -> None:
    """Say how fast the built-in fleet's clock runs (measured from the vehicles' time_boot_ms while
    they booted); warn once when an explicit --speedup is not held."""
    measured = min(max(r.monitor.time_scale for r in routers), o.speedup or AUTO_SPEEDUP)  # a short window overshoots
    stats["speedup_asked"] = o.speedup or "auto"
    stats["speedup_boot"] = measured
    if o.speedup is None:
        view.say(f"speed-up: {measured:.1f}× (auto: as fast as this machine holds, at most {AUTO_SPEEDUP:g}×)")
    elif measured < 0.8 * o.speedup:
        view.say(f"warning: this machine holds {measured:.1f}×, not the --speedup {o.speedup:g} asked; the simulator "
                 "paces itself on the ground station, so the flight holds, only slower (--speedup auto picks this)")


def _flight_stats(stats: dict[str, Any], ex: FleetExecutor, view: FleetView) -> None:
    """The speed-up really flown and the age of the positions the loop acted on (vehicle seconds)."""
    mon = ex.monitor
    ages = np.asarray(ex.ages_s, dtype=np.float64)
    if ages.size:
        stats["data_age_p50_s"], stats["data_age_p99_s"] = (float(x) for x in np.percentile(ages, [50, 99]))
    plan = [t for r in ex.reports for t, *_ in r.track]
    if mon is not None and plan and stats.get("flight_wall_s"):
        stats["speedup_flight"] = (max(plan) - min(plan)) / stats["flight_wall_s"]
    if "speedup_flight" in stats and "data_age_p99_s" in stats:
        view.say(f"flown at {stats['speedup_flight']:.1f}× on average; positions acted on were "
                 f"{1e3 * stats['data_age_p50_s']:.0f} ms old (p50), {1e3 * stats['data_age_p99_s']:.0f} ms (p99), "
                 "in vehicle time")


def _why(exc: BaseException | None, o: DemoOptions) -> str:
    if isinstance(exc, TimeoutError):
        return f"the flight did not finish within --timeout {o.timeout_s:g} s"
    if isinstance(exc, asyncio.CancelledError):
        return "interrupted"
    return str(exc) or type(exc).__name__


async def _sessions(routers: Sequence[MavRouter], count: int, stack: contextlib.AsyncExitStack) -> list[VehicleSession]:
    """One session per vehicle heard on the links (sysids in link order), ``count`` of them."""
    heard: list[tuple[MavRouter, int]] = []
    for r in routers:
        ids = await r.wait_systems(1, timeout=30)
        heard.extend((r, s) for s in ids)
    if len(heard) < count:
        raise IoError(f"{count} planned operations but only {len(heard)} vehicle(s) on the links")
    sessions = []
    for r, s in heard[:count]:
        sessions.append(await stack.enter_async_context(r.session(s, heartbeat_timeout_s=15.0)))
    return sessions


def _write_mission(folder: Path, d: DemoOp, traj: Trajectory, red: np.ndarray, alt_m: float, nav: WaypointNav) -> None:
    """The operation's AUTO mission as a QGroundControl .plan file (skipped, with a note, if it cannot be built)."""
    try:
        mission = build_mission(traj, red, alt_m=alt_m, nav=nav)
    except MissionBuildError as exc:
        (folder / f"{d.op_id}.txt").write_text(f"no AUTO mission for {d.op_id}: {exc}\n")
        return
    (folder / f"{d.op_id}.plan").write_text(json.dumps(mission.to_qgc_plan(), indent=1))
