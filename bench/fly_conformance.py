"""In-cell conformance of the fig1 plans flown by FleetExecutor on vehicle_sim, GUIDED vs AUTO.

Four simulated copters over real loopback UDP (as ``tests/io/test_executor_flight.py``), with wind,
gusts and control noise; per flight: steps in the reserved cell, max |ζ − t|, the closest approach
to a cell edge at a step (``min_cell_margin_m``, negative outside) and the DO_CHANGE_SPEED commands
the AUTO loop sent. ``--open-loop`` flies AUTO with no speed commands (the mission's own timing);
``--dt 5`` flies the plans at 5 s per step (4 m/s legs), which needs WPNAV_ACCEL 500 and
WPNAV_JERK 5 (set on the vehicles through ``FlightOptions.wpnav_params``).

Usage: ``python bench/fly_conformance.py [--mode auto|guided] [--open-loop] [--dt 10|5] [--seed 3]
[--speedup 8] [--wind 3] [--noise 0.3] [--carry-s 0.5]``; prints one JSON object per flight.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json

from mission.airspace import Zone
from mission.planners import Plan, plan_sequence
from mission.scenario import load_scenario
from mission.timecritical import ControllerParams, neighbour_matrix
from mission.trajectory import DesignLimits, build_trajectory
from mission.vehicle import VehicleLimits
from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.executor import FleetExecutor, Flight, FlightOptions
from utm_gcs.io.session import MavRouter
from vehicle_sim import SimConfig, SimRunner, VehicleConfig


async def fly(args: argparse.Namespace) -> list[dict[str, object]]:
    base = load_scenario("fig1")
    sc = dataclasses.replace(base, grid=dataclasses.replace(base.grid, dt_s=args.dt))
    g, red = sc.grid, sc.zones == Zone.RED
    fast = args.dt < 10
    vehicle = VehicleLimits(accel_m_s2=5.0, jerk_m_s3=5.0) if fast else VehicleLimits()
    limits = DesignLimits.from_vehicle(vehicle, accel_fraction=0.8) if fast else DesignLimits.from_vehicle(vehicle)
    plans = [
        r for r in plan_sequence(sc.costmap(), sc.operations, planner="exact", pp=sc.planner) if isinstance(r, Plan)
    ]
    trajs = [build_trajectory(p.cells, g, red, limits=limits) for p in plans]
    options = FlightOptions(mode=args.mode, alt_m=sc.alt_m, speed_deadband_m_s=1e9 if args.open_loop else 0.15,
                            carry_s=args.carry_s,
                            wpnav_params=(("WPNAV_ACCEL", 500.0), ("WPNAV_JERK", 5.0)) if fast else ())
    config = SimConfig(count=len(plans), home=(g.origin_lat_deg, g.origin_lon_deg, 10.0), seed=args.seed,
                       wind_m_s=args.wind, wind_from_deg=250.0, gust_m_s=args.wind / 4, noise_m_s2=args.noise,
                       vehicle=VehicleConfig(boot_s=1.0))
    async with SimRunner(config, speedup=args.speedup, udp=("127.0.0.1", 0), shared=True) as sim, \
            MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, MavRouter(conn) as router, \
            router.sessions(range(1, len(plans) + 1)) as sessions:
        flights = [Flight(p.op_id, p.cells, t, s) for p, t, s in zip(plans, trajs, sessions)]
        ex = FleetExecutor(g, flights, ControllerParams.for_vehicle(vehicle, theta_s=10.0),
                           neighbour_matrix([p.cells for p in plans], r_cells=2, m_steps=2), options, red=red)
        reports = await ex.run(timeout=300)
    return [r.to_dict() for r in reports]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=("auto", "guided"), default="auto")
    ap.add_argument("--open-loop", action="store_true", help="AUTO without speed commands")
    ap.add_argument("--dt", type=float, default=10.0, help="seconds per plan step (fig1 ships 10)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--speedup", type=float, default=8.0)
    ap.add_argument("--wind", type=float, default=3.0, help="m/s, gusts a quarter of it")
    ap.add_argument("--noise", type=float, default=0.3, help="control noise, m/s²")
    ap.add_argument("--carry-s", type=float, default=FlightOptions.carry_s,
                    help="late positions carried forward by their velocity, at most this long (0: off)")
    for r in asyncio.run(fly(ap.parse_args())):
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()}))


if __name__ == "__main__":
    main()
