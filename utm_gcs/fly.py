"""``utm-gcs fly``: fly the operations of a plans.json on connected vehicles (GUIDED or AUTO, outer loop).

The scenario named in plans.json (a shipped name or the file it was planned from) gives the grid
and the red cells; each vehicle's WPNAV_SPEED/WPNAV_ACCEL (or WP_SPD/WP_ACC on 2026 firmware) are
read first, and a plan that the vehicle cannot fly within them is refused with the segment named.
``--mode auto`` uploads each operation as an AUTO mission (``utm_gcs.protocol.plan_mission``) and
corrects its speed with DO_CHANGE_SPEED; ``guided`` (the default) streams setpoints.
Operations go to system ids in order (``--sysid`` overrides). Every event (started, completed,
aborted) and each flight's report go to a JSON-lines log; every MAVLink message to a tlog.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mission.airspace import Zone
from mission.errors import MissionError
from mission.planners import Operation
from mission.scenario import Scenario, load_scenario
from mission.timecritical import ControllerParams, neighbour_matrix
from mission.trajectory import DesignLimits, VehicleLimits, build_trajectory
from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.executor import ExecutorEvent, FleetExecutor, Flight, FlightOptions
from utm_gcs.io.session import MavRouter, VehicleSession
from utm_gcs.live import FleetProgress, FleetView, event_line
from utm_gcs.protocol.plan_mission import WaypointNav

__all__ = ["fly_plans", "operation_entry", "plans_document", "read_limits", "read_plans", "scenario_ref"]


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


async def read_limits(session: VehicleSession) -> tuple[VehicleLimits, WaypointNav]:
    """The vehicle's waypoint speed and acceleration (the trajectory's limits) and its waypoint
    navigation settings (the mission's), read from it."""
    p = await session.waypoint_params()
    if "WPNAV_SPEED" in p:
        lim = VehicleLimits(wpnav_speed_cm_s=p["WPNAV_SPEED"], wpnav_accel_cm_s2=p["WPNAV_ACCEL"])
    else:
        lim = VehicleLimits(wpnav_speed_cm_s=100.0 * p["WP_SPD"], wpnav_accel_cm_s2=100.0 * p["WP_ACC"])
    return lim, WaypointNav.from_params(p)


async def fly_plans(plans_path: Path, connect: str, *, op_ids: Sequence[str] = (), sysids: Sequence[int] = (),
                    log_path: Path, tlog_path: Path | None, out: TextIO, timeout_s: float | None = None,
                    options: FlightOptions | None = None, mode: str = "guided", err: TextIO | None = None,
                    live: bool = False, signing_key: bytes | None = None) -> list[dict[str, Any]]:
    """Fly the planned operations; returns the flight reports as dicts.

    With ``live`` a rich table of every vehicle (state, ζ − t, steps in cell, speed commands) is
    drawn on ``err`` while they fly; events go to ``out`` either way.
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
    with log_path.open("w") as log, FleetView(progress, err or out, live=live) as view:
        def on_event(e: ExecutorEvent) -> None:
            log.write(json.dumps({"event": e.kind.value, "op": e.op_id, "t_s": e.t_s, "reason": e.reason}) + "\n")
            log.flush()
            view.emit(event_line(e), out)

        async with (
            MavlinkConnection(connect, tlog=tlog_path, signing_key=signing_key) as conn,
            MavRouter(conn) as router,
            router.sessions(ids, heartbeat_timeout_s=15.0) as sessions,
        ):
            limits = [(await read_limits(s))[0] for s in sessions]
            flights = []
            for op, s, lim in zip(ops, sessions, limits):
                cells = np.asarray(op["cells"], dtype=np.int64)
                try:
                    traj = build_trajectory(cells, grid, red, limits=DesignLimits.from_vehicle(lim))
                except MissionError as exc:
                    raise MissionError(f"operation {op['id']} cannot be flown by vehicle {s.system_id} "
                                       f"(WPNAV_SPEED {lim.wpnav_speed_cm_s:g} cm/s, WPNAV_ACCEL "
                                       f"{lim.wpnav_accel_cm_s2:g} cm/s²): {exc}") from exc
                flights.append(Flight(op["id"], cells, traj, s))
            params = ControllerParams.for_vehicle(min(limits, key=lambda v: v.wpnav_speed_cm_s))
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
                                 mode=args.mode, err=err, live=live, signing_key=args.signing_key))
