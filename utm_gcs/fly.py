"""``utm-gcs fly``: fly the operations of a plans.json on connected vehicles (GUIDED or AUTO, outer loop).

The scenario named in plans.json (a shipped name or the file it was planned from) gives the grid
and the red cells. Before anything is armed, a vehicle more than 1 km outside the grid is refused
(naming the home to start it at), and each vehicle's limits are read once, in its own naming
(WPNAV_SPEED, WPNAV_ACCEL, WPNAV_JERK, WPNAV_RADIUS, or WP_SPD, WP_ACC, WP_JERK, WP_RADIUS_M on 2026
firmware): a vehicle too slow for the scenario's grid, or a plan it cannot fly within them, is
refused with the segment named. The limits fly with the vehicle: its trajectory, its AUTO mission
and its own rate cap in the outer loop.
``--mode auto`` uploads each operation as an AUTO mission (``utm_gcs.protocol.plan_mission``) and
corrects its speed with DO_CHANGE_SPEED; ``guided`` (the default) streams setpoints.
Operations go to system ids in order (``--sysid`` overrides). Every event (started, completed,
aborted) and each flight's report go to a JSON-lines log; every MAVLink message to a tlog.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mission.airspace import Zone
from mission.errors import MissionError
from mission.planners import Operation
from mission.scenario import Scenario, load_scenario
from mission.grid import Grid
from mission.timecritical import ControllerParams, neighbour_matrix
from mission.trajectory import DesignLimits, build_trajectory
from utm_gcs.io.connection import IoError, MavlinkConnection
from utm_gcs.io.executor import ExecutorEvent, FleetExecutor, Flight, FlightOptions
from utm_gcs.io.session import MavRouter, VehicleSession
from utm_gcs.live import FleetProgress, FleetView, event_line
from utm_gcs.protocol.vehicle_params import VehicleParams

__all__ = ["check_near_grid", "flight_for", "fly_plans", "forward_links", "operation_entry", "plans_document",
           "read_plans", "read_vehicle", "scenario_ref", "serve_web"]


def scenario_ref(arg: str, sc: Scenario) -> str:
    """How plans.json names its scenario so that :func:`read_plans`' caller loads the same one: the
    shipped name as given, a scenario file by its absolute path (its ``name`` is only the file's)."""
    return arg if arg == sc.name else str(Path(arg).resolve())


def operation_entry(op: Operation, **fields: Any) -> dict[str, Any]:
    """One operation of plans.json: id, t0, start, goal, then ``fields`` (status, cells or reason, ...)."""
    return {"id": op.op_id, "t0": op.t0, "start": list(op.start), "goal": list(op.goal), **fields}


def plans_document(sc: Scenario, ref: str, entries: Sequence[dict[str, Any]], *, planner: str, mode: str = "rftt",
                   seed: int | None = None) -> dict[str, Any]:
    """The plans.json document (written by ``utm-gcs plan`` and ``utm-gcs demo``, read by :func:`read_plans`)."""
    return {"scenario": ref, "planner": planner, "mode": mode, "seed": seed, "grid": sc.to_dict()["grid"],
            "operations": list(entries)}


def read_plans(path: Path, op_ids: Sequence[str] = ()) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The plans.json document and its planned operations (only ``op_ids`` when given)."""
    try:
        doc = json.loads(path.read_text())
        ops = [op for op in doc["operations"] if op.get("status") == "planned"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise MissionError(f"{path}: not a plans.json written by utm-gcs plan ({exc})") from None
    if op_ids:
        known = {op["id"] for op in ops}
        missing = [o for o in op_ids if o not in known]
        if missing:
            raise MissionError(f"{path}: no planned operation {', '.join(missing)}")
        ops = [op for op in ops if op["id"] in op_ids]
    if not ops:
        raise MissionError(f"{path}: no planned operation to fly")
    return doc, ops


async def check_near_grid(session: VehicleSession, grid: Grid, *, margin_m: float = 1000.0) -> None:
    """Refuse a vehicle more than ``margin_m`` outside the grid (a SITL left at its default home), naming
    the grid's south-west corner to start it at, before anything is armed.

    Raises
    ------
    IoError
    """
    await session.request_streams(10.0)
    async for p in session.positions(timeout=30.0):
        if p.lat_deg == 0.0 and p.lon_deg == 0.0:  # ArduPilot sends 0, 0 until its EKF has an origin
            continue
        e, n = grid.geodetic_to_enu([p.lat_deg, p.lon_deg, 0.0])[:2]
        out = max(-e, e - grid.nx * grid.cell_m, -n, n - grid.ny * grid.cell_m, 0.0)
        if out > margin_m:
            o = f"{grid.origin_lat_deg:.5f},{grid.origin_lon_deg:.5f}"
            raise IoError(f"vehicle {session.system_id} is at {p.lat_deg:.5f}, {p.lon_deg:.5f}, {out / 1000:.1f} km "
                          f"outside the scenario's grid; start it at the grid's south-west corner {o} "
                          f"(sim_vehicle.py -l {o},0,0; the SITL binary --home {o},0,0; vehicle-sim --home {o},10)")
        return


async def read_vehicle(session: VehicleSession, params: Sequence[tuple[str, float]] = ()) -> VehicleParams:
    """Set ``params`` (``demo --param``: each named in either ArduPilot naming, translated for this vehicle),
    then read the vehicle's limits, once.

    Raises
    ------
    IoError
        The vehicle kept another value than the one asked for (or did not answer).
    ParamError
        It has no such parameter, or refused the value.
    """
    for name, value in params:
        own, want, got = await session.param_set_translated(name, value)
        if abs(got - want) > 1e-4 * max(1.0, abs(want)):
            raise IoError(f"vehicle {session.system_id} kept {own} at {got:g} (asked for {want:g})")
    return await session.vehicle_params()


def flight_for(sc: Scenario, red: np.ndarray, op_id: str, cells: np.ndarray, session: VehicleSession,
               vehicle: VehicleParams) -> Flight:
    """Operation ``op_id`` on this vehicle, within its own limits: the scenario's grid must suit its speed
    and the plan must be flyable within its speed and acceleration.

    Raises
    ------
    MissionError
        Naming the operation, the vehicle, its limits in its own naming and units, and the cause.
    """
    who = f"vehicle {session.system_id}"
    try:
        sc.check_vehicle(vehicle.limits, who=who, speed_text=vehicle.describe(("speed_m_s",)))
        traj = build_trajectory(cells, sc.grid, red, limits=DesignLimits.from_vehicle(vehicle.limits))
    except MissionError as exc:
        raise MissionError(f"operation {op_id} cannot be flown by {who} ({vehicle.describe()}): {exc}") from exc
    return Flight(op_id, cells, traj, session, vehicle)


async def fly_plans(plans_path: Path, connect: str, *, op_ids: Sequence[str] = (), sysids: Sequence[int] = (),
                    log_path: Path, tlog_path: Path | None, out: TextIO, timeout_s: float | None = None,
                    options: FlightOptions | None = None, mode: str = "guided", err: TextIO | None = None,
                    live: bool = False, signing_key: bytes | None = None, web: str | None = None,
                    tiles: str | None = None, forward: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Fly the planned operations; returns the flight reports as dicts.

    With ``live`` a rich table of every vehicle (state, ζ − t, steps in cell, speed commands) is
    drawn on ``err`` while they fly; events go to ``out`` either way. ``web`` serves the live page
    there (``""``: 127.0.0.1, a free port), ``forward`` copies the link to those MAVLink endpoints.
    """
    doc, ops = read_plans(plans_path, op_ids)
    sc = load_scenario(doc["scenario"])
    grid, red = sc.grid, sc.zones == Zone.RED
    ids = list(sysids) or list(range(1, len(ops) + 1))
    if len(ids) != len(ops):
        raise MissionError(f"--sysid names {len(ids)} vehicles for {len(ops)} operations")
    options = options or FlightOptions(mode=mode, alt_m=sc.alt_m)
    for path in (log_path, tlog_path):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
    progress = FleetProgress(phase=f"flying {sc.name}", total=len(ops), planned=len(ops))
    progress.airspace = sc.airspace()
    for op in ops:
        progress.plans[op["id"]] = cells = np.asarray(op["cells"], dtype=np.int64)
        progress.airspace.add_plan(cells)
    with log_path.open("w") as log, FleetView(progress, err or out, live=live) as view:
        def on_event(e: ExecutorEvent) -> None:
            log.write(json.dumps({"event": e.kind.value, "op": e.op_id, "t_s": e.t_s, "reason": e.reason}) + "\n")
            log.flush()
            progress.log(e.kind.value, e.op_id, e.t_s, e.reason)
            view.emit(event_line(e), out)

        async with contextlib.AsyncExitStack() as stack:
            def say(text: str) -> None:
                view.emit(text, out)

            if web is not None:
                await serve_web(stack, say, sc, progress, web, tiles)
            conn = await stack.enter_async_context(MavlinkConnection(connect, tlog=tlog_path, signing_key=signing_key))
            if forward:
                await forward_links(stack, say, [conn], forward)
            router = await stack.enter_async_context(MavRouter(conn))
            sessions = await stack.enter_async_context(router.sessions(ids, heartbeat_timeout_s=15.0))
            for s in sessions:
                await check_near_grid(s, grid)
            vehicles = [await read_vehicle(s) for s in sessions]
            flights = [flight_for(sc, red, op["id"], np.asarray(op["cells"], dtype=np.int64), s, vp)
                       for op, s, vp in zip(ops, sessions, vehicles)]
            params = ControllerParams.for_vehicles([vp.limits for vp in vehicles])
            adj = neighbour_matrix([f.cells for f in flights], r_cells=2, m_steps=2)
            view.emit(f"flying {len(flights)} operation(s) of {sc.name} on systems {ids} over {connect}", out)
            ex = FleetExecutor(grid, flights, params, adj, options, on_event=on_event, red=red)
            progress.executor = ex
            reports = await ex.run(timeout=timeout_s)
        result = [r.to_dict() for r in reports]
        for r in result:
            log.write(json.dumps({"report": r}) + "\n")
    for r in result:
        print(f"{r['id']}: {r['status']}, {r['steps_in_cell']}/{r['steps']} steps in cell "
              f"({100 * r['conformance']:.1f} %), max |ζ − t| {r['max_schedule_error_s']:.2f} s"
              + (f", {r['speed_commands']} DO_CHANGE_SPEED" if r["speed_commands"] else "")
              + (f", {r['link_fades']} link fade(s)" if r["link_fades"] else "")
              + ("" if r["landed"] else ", NOT seen landed and disarmed"), file=out)
    return result


def run_fly(args: Any, out: TextIO, err: TextIO | None = None, *, live: bool = False) -> list[dict[str, Any]]:
    return asyncio.run(fly_plans(args.plans, args.connect, op_ids=args.op or (), sysids=args.sysid or (),
                                 log_path=args.log, tlog_path=args.tlog, out=out, timeout_s=args.timeout,
                                 mode=args.mode, err=err, live=live, signing_key=args.signing_key, web=args.web,
                                 tiles=args.tiles, forward=args.forward))


async def serve_web(stack: contextlib.AsyncExitStack, say: Callable[[str], None], sc: Scenario,
                    progress: FleetProgress, address: str, tiles: str | None) -> None:
    """--web of ``demo`` and ``fly``: the live page of ``progress``, served from this process while
    ``stack`` is open; its URL said once through ``say``."""
    from utm_gcs.web import LiveSource
    from utm_gcs.web.server import WebServer, parse_address

    try:
        host_port = parse_address(address)
    except ValueError as exc:
        raise MissionError(str(exc)) from None
    web = await stack.enter_async_context(WebServer(LiveSource(sc, progress), host_port, tiles=tiles))
    say(f"web: {web.url} (live map; read-only)")


async def forward_links(stack: contextlib.AsyncExitStack, say: Callable[[str], None],
                        links: Sequence[MavlinkConnection], urls: Sequence[str]) -> None:
    """--forward of ``demo`` and ``fly``: every vehicle link's MAVLink to ``urls`` too, and what they
    send back to the vehicles, while ``stack`` is open; said once through ``say``."""
    from utm_gcs.io.forward import MavForward

    fwd = await stack.enter_async_context(MavForward(links, urls))
    say(f"forwarding the fleet's MAVLink to {', '.join(str(s) for s in fwd.specs)}")
