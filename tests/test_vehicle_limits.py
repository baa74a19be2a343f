"""Issue 19 items 3 and 6 against vehicle-sim over real loopback UDP: `fly` refuses before arming a vehicle
far from the grid or too slow for it (named in the vehicle's own parameter scheme), and a 2026-named
vehicle is read and set without asking for a name it answered PARAM_ERROR to."""

from __future__ import annotations

import asyncio
import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from mission.scenario import load_scenario
from mission.timecritical import ControllerParams
from mission.trajectory import DesignLimits, build_trajectory
from mission.vehicle import VehicleLimits
from utm_gcs.cli import Environment, ExitStatus, main
from utm_gcs.fly import read_vehicle
from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.executor import FleetExecutor, Flight, FlightOptions
from utm_gcs.io.session import MavRouter
from utm_gcs.protocol import ParamUnknown
from vehicle_sim import SimConfig, SimRunner, VehicleConfig

pytestmark = pytest.mark.integration

GRID = load_scenario("fig1").grid
ORIGIN = (GRID.origin_lat_deg, GRID.origin_lon_deg, 10.0)


def _sim(naming: str = "classic", home: tuple[float, float, float] = ORIGIN) -> SimRunner:
    return SimRunner(SimConfig(count=1, home=home, vehicle=VehicleConfig(boot_s=1.0, naming=naming)), speedup=20,
                     udp=("127.0.0.1", 0), shared=True)


def _cli(*argv: str) -> tuple[ExitStatus, str, str]:
    out, err = io.StringIO(), io.StringIO()
    return main(list(argv), Environment(stdout=out, stderr=err)), out.getvalue(), err.getvalue()


def _sent(tlog: Path) -> list[Any]:
    """Every message in the tlog, in order (both directions)."""
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    try:
        msgs = []
        while (m := log.recv_match()) is not None:
            msgs.append(m)
        return msgs
    finally:
        log.close()


def _fly_one(sim: SimRunner, tmp_path: Path) -> tuple[ExitStatus, str, list[Any]]:
    plans = tmp_path / "plans.json"
    assert _cli("plan", "fig1", "--out", str(plans))[0] is ExitStatus.SUCCESS
    tlog = tmp_path / "fly.tlog"
    status, out, err = _cli("fly", str(plans), "--op", "a", "--connect", f"udpout:127.0.0.1:{sim.endpoints[0].port}",
                            "--log", str(tmp_path / "fly.jsonl"), "--tlog", str(tlog))
    return status, out + err, _sent(tlog)


def _arm_commands(msgs: list[Any]) -> list[Any]:
    return [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 400 and m.param1 == 1]


def test_fly_refuses_a_vehicle_far_from_the_grid_before_arming(tmp_path: Path) -> None:
    """Item 3: a SITL left at its default home flew toward a start cell 5,995 km away; now `fly`, as
    `demo`, refuses it before anything is armed and names the grid's south-west corner as home."""
    async def run() -> tuple[ExitStatus, str, list[Any], bool]:
        async with _sim(home=(ORIGIN[0] + 0.2, ORIGIN[1], 10.0)) as sim:
            status, text, msgs = await asyncio.to_thread(_fly_one, sim, tmp_path)
            return status, text, msgs, sim.sim.vehicle(1).armed

    status, text, msgs, armed = asyncio.run(run())
    assert status is ExitStatus.ERROR, text
    assert "km outside the scenario's grid" in text and "south-west corner 37.50720,-122.26050" in text, text
    assert "sim_vehicle.py -l 37.50720,-122.26050,0,0" in text and "Traceback" not in text
    assert not armed and not _arm_commands(msgs)
    assert not [m for m in msgs if m.get_type() == "PARAM_REQUEST_READ"]  # refused before the limits were read


@pytest.mark.parametrize(("naming", "slow", "named"), [
    ("classic", ("WPNAV_SPEED", 200.0), "WPNAV_SPEED 200 cm/s, WPNAV_ACCEL 250 cm/s²"),
    ("2026", ("WP_SPD", 2.0), "WP_SPD 2 m/s, WP_ACC 2.5 m/s²"),
])
def test_a_vehicle_too_slow_for_the_grid_is_refused_in_its_own_naming(tmp_path: Path, naming: str, slow: Any,
                                                                     named: str) -> None:
    """Item 6 and issue 15: fig1 moves up to 2 cells of 10 m per 10 s step, 2 m/s; a vehicle whose waypoint
    speed is 2 m/s has a design speed of 1.6 m/s. The scenario's check runs against the vehicle's own
    value, and the refusal names its parameters in its own scheme and units; nothing is armed."""
    async def run() -> tuple[ExitStatus, str, list[Any]]:
        async with _sim(naming) as sim:
            assert sim.sim.vehicle(1).params.set_exposed(*slow) is True
            return await asyncio.to_thread(_fly_one, sim, tmp_path)

    status, text, msgs = asyncio.run(run())
    assert status is ExitStatus.BAD_INPUT, text
    assert f"operation a cannot be flown by vehicle 1 ({named})" in text, text
    assert f"exceeds the design speed 1.60 m/s of vehicle 1 (0.8 × {named.split(',')[0]})" in text, text
    assert not _arm_commands(msgs)


def test_a_2026_vehicle_is_read_once_in_its_naming_and_set_by_either_name(tmp_path: Path) -> None:
    """Item 6: on a 2026-named vehicle the first read asks both namings; each classic name is answered
    PARAM_ERROR and never asked again (the naming is known from then on); `WPNAV_ACCEL=500` is set as
    WP_ACC 5 m/s² (and WP_ACC=4 on a classic vehicle as WPNAV_ACCEL 400); an unknown name fails at once
    with the name, not after a timeout."""
    tlog = tmp_path / "session.tlog"

    async def run() -> None:
        async with _sim("2026") as sim, MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}",
                                                          tlog=tlog) as conn, \
                MavRouter(conn) as router, router.session(1) as v:
            first = await v.vehicle_params()
            assert first.naming == "2026" == v.naming and first.limits.accel_m_s2 == 2.5
            assert await v.param_set_translated("WPNAV_ACCEL", 500.0) == ("WP_ACC", 5.0, 5.0)
            again = await read_vehicle(v, (("WP_JERK", 4.0),))  # demo --param's path: set, then read once
            assert (again.limits.accel_m_s2, again.limits.jerk_m_s3) == (5.0, 4.0)
            assert sim.sim.vehicle(1).params["WPNAV_ACCEL"] == 500.0  # stored in cm/s² inside
            assert "WP_ACC 5 m/s²" in again.describe()
            with pytest.raises(ParamUnknown, match="system 1: .*no parameter WPNAV_SPEED"):
                await v.param_get("WPNAV_SPEED", timeout=None)  # no deadline: only PARAM_ERROR can end it

    async def classic() -> None:  # and the other way: WP_ACC=4 (m/s²) is WPNAV_ACCEL 400 (cm/s²)
        async with _sim("classic") as sim, MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
                MavRouter(conn) as router, router.session(1) as v:
            got = await read_vehicle(v, (("WP_ACC", 4.0),))
            assert got.naming == "classic" and got.limits.accel_m_s2 == 4.0 and got.describe().endswith("400 cm/s²")
            assert sim.sim.vehicle(1).params["WPNAV_ACCEL"] == 400.0

    asyncio.run(run())
    asyncio.run(classic())
    msgs = _sent(tlog)
    sets = [i for i, m in enumerate(msgs) if m.get_type() == "PARAM_SET"]
    assert {(msgs[i].param_id, msgs[i].param_value) for i in sets} == {("WP_ACC", 5.0), ("WP_JERK", 4.0)}
    before = msgs[:sets[-1]]  # the two limit reads and the sets, not the deliberate read of WPNAV_SPEED
    for name in ("WPNAV_SPEED", "WPNAV_ACCEL", "WPNAV_JERK", "WPNAV_RADIUS"):
        errors = [i for i, m in enumerate(before) if m.get_type() == "PARAM_ERROR" and m.param_id == name]
        asks = [i for i, m in enumerate(before) if m.get_type() == "PARAM_REQUEST_READ" and m.param_id == name]
        assert errors and asks and max(asks) < errors[0], (name, asks, errors)


def test_preparation_timeouts_are_in_vehicle_time() -> None:
    """Item 3: a 20 s preparation timeout is 20 s of the vehicle's clock, not of the ground station's.
    The start cell is about 560 m from home; at 20× a wall-clock 20 s (400 vehicle seconds) would have
    let the vehicle get there, 20 vehicle seconds (at most 200 m at 10 m/s) do not. The vehicle is
    landed; its clock says how long the ground station waited for it."""
    cells = np.array([[0, 5, 5], [1, 6, 5], [2, 7, 5]])
    traj = build_trajectory(cells, GRID, np.zeros(GRID.shape, bool), limits=DesignLimits.from_vehicle(VehicleLimits()))

    async def run() -> tuple[Any, float, float]:
        async with _sim(home=(ORIGIN[0] - 500 / 111_132.0, ORIGIN[1], 10.0)) as sim, \
                MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
                MavRouter(conn) as router, router.session(1) as v:
            ex = FleetExecutor(GRID, [Flight("far", cells, traj, v)], ControllerParams(), [[False]],
                               FlightOptions(alt_m=10.0, prepare_timeout_s=20.0))
            await ex.run()
            assert v.position is not None
            north = GRID.geodetic_to_enu([v.position.lat_deg, v.position.lon_deg, 0.0])[1]
            return ex.reports[0], float(north), v.router.monitor.time_scale

    report, north_m, scale = asyncio.run(run())
    assert report.status == "aborted", report
    assert "did not reach its start cell" in report.reason and "after 20 s of vehicle time" in report.reason, report
    assert north_m < 55.0 - 300.0, north_m  # stopped short, more than 300 m south of the start cell's centre
    assert scale > 2.0  # the router measured the vehicle's clock running fast, and the timeout followed it
