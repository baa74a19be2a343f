"""Flying the fig1 plans with the time-critical outer loop: 4 simulated copters over real UDP, in GUIDED
(streamed setpoints) and in AUTO (uploaded missions, DO_CHANGE_SPEED from the loop)."""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket

import numpy as np
import pytest

from mission.airspace import Zone
from mission.planners import Plan, plan_sequence
from mission.scenario import load_scenario
from mission.timecritical import ControllerParams, neighbour_matrix
from mission.trajectory import DesignLimits, build_trajectory
from mission.vehicle import VehicleLimits
from utm_gcs.demo_data import DemoOp, DemoRun
from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.executor import EventKind, FleetExecutor, Flight, FlightOptions
from utm_gcs.io.session import MavRouter
from utm_gcs.protocol import MavCodec, mavlink
from utm_gcs.report import write_report
from vehicle_sim import SimConfig, SimRunner, VehicleConfig

pytestmark = pytest.mark.integration


def _fig1():
    sc = load_scenario("fig1")
    cm = sc.costmap()
    plans = [r for r in plan_sequence(cm, sc.operations, planner="exact", pp=sc.planner) if isinstance(r, Plan)]
    red = sc.zones == Zone.RED
    vehicle = VehicleLimits()
    trajs = [build_trajectory(p.cells, sc.grid, red, limits=DesignLimits.from_vehicle(vehicle)) for p in plans]
    return sc, plans, trajs, vehicle, red


async def _fly(mode: str, *, wind: float, noise: float, hold: tuple[int, float] | None = None, theta_s: float = 10.0):
    sc, plans, trajs, vehicle, red = _fig1()
    g = sc.grid
    config = SimConfig(count=len(plans), home=(g.origin_lat_deg, g.origin_lon_deg, 10.0), seed=3, wind_m_s=wind,
                       wind_from_deg=250.0, gust_m_s=wind / 4, noise_m_s2=noise, vehicle=VehicleConfig(boot_s=1.0))
    events = []
    async with SimRunner(config, speedup=8, udp=("127.0.0.1", 0), shared=True) as sim, \
            MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, MavRouter(conn) as router, \
            router.sessions(range(1, len(plans) + 1)) as sessions:
        flights = [Flight(p.op_id, p.cells, t, s) for p, t, s in zip(plans, trajs, sessions)]
        params = ControllerParams.for_vehicle(vehicle, theta_s=theta_s)
        adj = neighbour_matrix([p.cells for p in plans], r_cells=2, m_steps=2)

        def on_event(e) -> None:
            events.append(e)
            if hold is not None and e.kind is EventKind.STARTED and e.op_id == plans[hold[0] - 1].op_id:
                sim.sim.inject_hold(*hold)  # the vehicle gets stuck right after it starts

        ex = FleetExecutor(g, flights, params, adj, FlightOptions(mode=mode, alt_m=sc.alt_m), on_event=on_event,
                           red=red)
        reports = await ex.run(timeout=180)  # a hang guard: the paced simulator slows down on a busy machine
    return reports, events, plans, ex


async def test_guided_fleet_stays_in_its_cells_under_wind_and_noise(tmp_path) -> None:
    reports, events, plans, _ = await _fly("guided", wind=3.0, noise=0.3)
    _assert_all_flew_their_cells(reports, events, plans)
    _assert_report_reads_the_monitored_cells(reports, plans, tmp_path)


async def test_auto_fleet_stays_in_its_cells_under_wind_and_noise() -> None:
    reports, events, plans, ex = await _fly("auto", wind=3.0, noise=0.3)
    _assert_all_flew_their_cells(reports, events, plans)
    for rep, flight, mission in zip(reports, ex.flights, ex.missions):
        assert mission is not None
        # the loop corrected the speed, within its rate limit (≤ 2 per second of plan time) and without refusals
        assert 0 < rep.speed_commands <= 2 * (plan_s := float(flight.trajectory.end_s - flight.trajectory.start_s))
        assert rep.speed_rejected == 0
        assert rep.min_cell_margin_m > 1.0, rep.op_id  # well inside, not just scraping the edges (measured ≥ 3 m)
        # the vehicle flew its uploaded mission: AUTO, past the waypoints, towards the final LAND
        v = flight.session
        assert v.mode == "AUTO"
        # issue 19 item 1: leg 0's speed item ran first, before waypoint 0 (made current at waypoint 0, the
        # first leg was flown at WPNAV_SPEED's S-curve, 6 m/s instead of 2, 22/25 steps in cell)
        assert mission.start_seq < mission.first_waypoint_seq and v.items_reached[0] == mission.start_seq
        # every waypoint was reached: its own seq, or that of the DO items run as it completed (ArduPilot
        # keeps one reached index, so a waypoint followed by DO_CHANGE_SPEED is reported as the latter)
        wps = mission.waypoint_seq.tolist()
        for w, nxt in zip(wps[:-1], wps[1:]):
            assert any(w <= r < nxt for r in v.items_reached), (w, v.items_reached, plan_s)


def _assert_all_flew_their_cells(reports, events, plans) -> None:
    for rep, plan in zip(reports, plans):
        assert rep.status == "completed", rep
        assert rep.steps_total == plan.n_steps
        assert rep.conformance >= 0.99, (rep.op_id, rep.steps_in_cell, rep.steps_total)
        # AUTO: a lower speed cannot cut a started leg's acceleration short (SCurve::set_speed_max, modelled in
        # vehicle-sim since issue 19), so the loop catches up more slowly: |ζ − t| 0.9-2.1 s in the fig1 bench
        # at 8-24x (0.6-0.9 s before), 2.01 s here once beside a loaded machine; the cells are still kept
        assert rep.max_schedule_error_s < 2.5
    kinds = [(e.kind, e.op_id) for e in events]
    for plan in plans:
        assert (EventKind.STARTED, plan.op_id) in kinds and (EventKind.COMPLETED, plan.op_id) in kinds


def _assert_report_reads_the_monitored_cells(reports, plans, tmp_path):
    """The demo report's flown cells, read from the tracks, are the very cells the conformance monitor checked."""
    ops = [DemoOp(r.op_id, operator="operator", status=r.status, reason=r.reason, cells=p.cells,
                  system_id=r.system_id, steps_total=r.steps_total, steps_in_cell=r.steps_in_cell,
                  max_schedule_error_s=r.max_schedule_error_s, track=np.asarray(r.track), zeta=np.asarray(r.zeta))
           for r, p in zip(reports, plans)]
    s = write_report(DemoRun(load_scenario("fig1"), ops, settings={"theta_s": 8.0}), tmp_path)
    for row, rep in zip(s["operations"], reports):
        assert (row["track_steps"], row["track_steps_in_cell"]) == (rep.steps_total, rep.steps_in_cell), rep.op_id
    assert s["totals"]["conformance"] == sum(r.steps_in_cell for r in reports) / sum(r.steps_total for r in reports)
    return s


@pytest.mark.parametrize("mode", ["guided", "auto"])
async def test_a_stuck_vehicle_is_aborted_and_reported(mode: str, tmp_path) -> None:
    reports, events, plans, ex = await _fly(mode, wind=0.0, noise=0.0, hold=(2, 60.0), theta_s=8.0)
    # the abort action (HOLD) took it out of AUTO/GUIDED while the others flew; at the end it was landed
    assert [r.landed for r in reports] == [True] * 4 and not any(f.session.armed for f in ex.flights)
    assert not any(r.command_failures for r in reports)  # the abort action and every LAND were accepted
    stuck = reports[1]
    assert stuck.status == "aborted" and "abort rule (9)" in stuck.reason
    aborted = [e for e in events if e.kind is EventKind.ABORTED]
    assert [e.op_id for e in aborted] == [plans[1].op_id]
    assert 8.0 < aborted[0].t_s - plans[1].cells[0, 0] * 10.0 < 12.0  # θ after it stuck at its start
    for k in (0, 2, 3):
        assert reports[k].status == "completed"
    s = _assert_report_reads_the_monitored_cells(reports, plans, tmp_path)
    row = s["operations"][1]
    assert row["status"] == "aborted" and row["track_steps"] < row["planned_steps"]
    assert s["congestion"]["flown"]["cumulative"] < s["congestion"]["planned"]["cumulative"]


@pytest.mark.parametrize("mode", ["guided", "auto"])
async def test_link_loss_mid_flight_becomes_an_abort_event(mode: str) -> None:
    sc, plans, trajs, vehicle, red = _fig1()
    g = sc.grid
    config = SimConfig(count=1, home=(g.origin_lat_deg, g.origin_lon_deg, 10.0), vehicle=VehicleConfig(boot_s=1.0))
    sim = SimRunner(config, speedup=8, udp=("127.0.0.1", 0), shared=True)
    await sim.__aenter__()
    events = []

    def on_event(e) -> None:
        events.append(e)
        if e.kind is EventKind.STARTED:
            asyncio.get_running_loop().create_task(sim.__aexit__(None, None, None))  # the vehicle goes silent

    try:
        async with MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
                MavRouter(conn, link_timeout_s=1.0) as router, router.session(1) as v:
            flight = Flight(plans[0].op_id, plans[0].cells, trajs[0], v)
            ex = FleetExecutor(g, [flight], ControllerParams.for_vehicle(vehicle), [[False]],
                               FlightOptions(mode=mode, alt_m=sc.alt_m, link_retry_s=1.0), on_event=on_event, red=red)
            (report,) = await ex.run(timeout=180)
    finally:
        await sim.__aexit__(None, None, None)
    assert report.status == "aborted" and report.reason.startswith("link lost")
    assert report.landed is False and report.link_fades == 1  # never heard again: not known to be down
    assert [e.kind for e in events] == [EventKind.STARTED, EventKind.ABORTED]


async def test_the_abort_action_holds_the_vehicle_where_it_is_in_guided() -> None:
    """Issue 19 item 2: the abort action (used on rule (9), Ctrl-C and the run's timeout) holds the vehicle
    in GUIDED at its current point. The old one, LOITER, lands a vehicle without a pilot (throttle stick at
    minimum: ArduCopter's LOITER sinks at 2.5 m/s), wherever it aborted. (At the end of a run every
    vehicle is then landed: test_a_stuck_vehicle_is_aborted_and_reported.)"""
    sc, plans, trajs, vehicle, red = _fig1()
    g = sc.grid
    config = SimConfig(count=1, home=(g.origin_lat_deg, g.origin_lon_deg, 10.0), vehicle=VehicleConfig(boot_s=1.0))
    async with SimRunner(config, speedup=8, udp=("127.0.0.1", 0), shared=True) as sim, \
            MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, MavRouter(conn) as router, \
            router.session(1) as v:
        flight = Flight(plans[0].op_id, plans[0].cells, trajs[0], v)
        ex = FleetExecutor(g, [flight], ControllerParams.for_vehicle(vehicle), [[False]],
                           FlightOptions(mode="guided", alt_m=sc.alt_m))
        await v.request_streams(10)
        async for p in v.positions(timeout=10.0):  # its EKF has an origin: booted, the mode set now holds
            if (p.lat_deg, p.lon_deg) != (0.0, 0.0):
                break
        await v.set_mode("GUIDED")
        await v.arm_when_ready(timeout=60)
        await v.takeoff(sc.alt_m, timeout=60)
        lat, lon = v.position.lat_deg + 40 / 111_132.0, v.position.lon_deg  # type: ignore[union-attr]
        v.send_position_target(lat, lon, sc.alt_m, use_velocity=False)  # flying north when it aborts
        async for p in v.positions(timeout=10.0):
            if math.hypot(p.vn_m_s, p.ve_m_s) > 1.5:
                break
        await ex.abort_vehicle(v)
        p0 = v.position
        assert p0 is not None and p0.relative_alt_m > sc.alt_m - 1.0
        lowest, t_end = p0.relative_alt_m, p0.time_boot_s + 15.0  # LOITER would sink 30 m in 12 s and land
        async for p in v.positions(timeout=10.0):
            lowest = min(lowest, p.relative_alt_m)
            if p.time_boot_s >= t_end:
                break
        assert lowest > sc.alt_m - 1.0 and v.mode == "GUIDED" and v.armed
        now, then = g.geodetic_to_enu(np.array([[p.lat_deg, p.lon_deg, 0.0], [p0.lat_deg, p0.lon_deg, 0.0]]))[:, :2]
        assert np.hypot(*(now - then)) < 6.0  # held near where it aborted (braking from ~2-5 m/s)


class _SocketVehicle:
    """A vehicle that is a bare UDP socket on 127.0.0.1, hovering armed 30 m up: HEARTBEAT at 1 Hz (and
    at once after a mode change), GLOBAL_POSITION_INT at 20 Hz, DO_SET_MODE answered with
    ``mode_result`` (the mode changes only when that is ACCEPTED). ``got`` keeps what reached it while
    it listened; while ``silent`` it neither hears nor speaks. ``run()`` until cancelled."""

    def __init__(self, *, mode: int = 3, mode_result: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.url = f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"
        self.mode, self.mode_result = mode, mode_result
        self.silent = False
        self.got: list[tuple[str, float]] = []
        self.held = asyncio.Event()  # a plain position target (a hold) reached it
        self._codec = MavCodec(1, 1)
        self._gcs: tuple[str, int] | None = None
        self._beat = 0.0

    def _send(self, msg: object) -> None:
        self.sock.sendto(self._codec.encode(msg), self._gcs)

    def _hear(self, m: object) -> None:
        if m.get_type() == "COMMAND_LONG" and int(m.command) == mavlink.MAV_CMD_DO_SET_MODE:
            self.got.append(("mode", m.param2))
            if self.mode_result == 0:
                self.mode = int(m.param2)
            self._send(mavlink.MAVLink_command_ack_message(m.command, self.mode_result, 0, 0, 255, 190))
            self._beat = 0.0
        elif m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
            self.got.append(("target", float(m.type_mask)))
            if m.type_mask == 0xDF8:
                self.held.set()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        try:
            while True:
                with contextlib.suppress(BlockingIOError):
                    while True:
                        data, self._gcs = self.sock.recvfrom(4096)
                        for m in self._codec.decode(data):
                            if not self.silent:
                                self._hear(m)
                now = loop.time() - t0
                if self._gcs is not None and not self.silent:
                    if now >= self._beat:
                        self._send(mavlink.MAVLink_heartbeat_message(2, 3, 217, self.mode, 4, 3))
                        self._beat = now + 1.0
                    self._send(mavlink.MAVLink_global_position_int_message(
                        int(now * 1000), 475000000, 85000000, 614000, 30000, 200, 0, 0, 0))
                await asyncio.sleep(0.05)
        finally:
            self.sock.close()


@contextlib.asynccontextmanager
async def _one_flight_on(vehicle: _SocketVehicle, **options: object):
    """(session, FleetExecutor of fig1's first plan) on ``vehicle``, running, once its position came."""
    sc, plans, trajs, vehicle_limits, red = _fig1()
    task = asyncio.get_running_loop().create_task(vehicle.run())
    try:
        async with MavlinkConnection(vehicle.url) as conn, MavRouter(conn) as router, router.session(1) as v:
            await v.wait_position(lambda p: True)
            yield v, FleetExecutor(sc.grid, [Flight(plans[0].op_id, plans[0].cells, trajs[0], v)],
                                   ControllerParams.for_vehicle(vehicle_limits), [[False]],
                                   FlightOptions(alt_m=sc.alt_m, **options))  # type: ignore[arg-type]
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def test_an_abort_that_comes_while_the_link_is_lost_is_carried_out_when_the_vehicle_is_heard_again() -> None:
    """Seen on SITL (issue 19): the abort came after 2.9 s of silence, the link was declared lost 0.1 s
    later, the mode change failed with VehicleLost and the hold was never sent, though the vehicle
    answered a second later. The vehicle here is a plain UDP socket flying AUTO; it falls silent both
    ways until the ground station has declared it lost, the abort is asked, and it speaks again."""
    loop = asyncio.get_running_loop()
    vehicle = _SocketVehicle(mode=3)
    async with _one_flight_on(vehicle, mode="auto", link_retry_s=15.0) as (v, ex):
        vehicle.silent = True
        while not v.lost:
            await asyncio.sleep(0.1)
        abort = loop.create_task(ex.abort_vehicle(v, timeout=2.0))
        await asyncio.sleep(1.0)
        assert not abort.done() and vehicle.got == []  # waiting for the vehicle, not given up
        vehicle.silent = False
        await asyncio.wait_for(abort, 10.0)
        assert v.mode == "GUIDED" and not v.lost
        await asyncio.wait_for(vehicle.held.wait(), 10.0)  # sent after the mode change, on its way
        # GUIDED, then the hold here
        assert vehicle.got[0] == ("mode", 4.0) and ("target", 0xDF8) in vehicle.got[1:]


async def test_a_vehicle_that_refuses_to_land_after_the_flight_is_reported_not_hidden() -> None:
    """After the flights every vehicle still armed and not coming down is told to LAND, each in its own
    task, so that one vehicle's failure stops no other. One that refuses (MAV_RESULT_DENIED) is asked
    again at each HEARTBEAT, given up after land_timeout_s, reported as not landed, and every refusal
    is kept in its report's command_failures with the vehicle's reason."""
    loop = asyncio.get_running_loop()
    vehicle = _SocketVehicle(mode=4, mode_result=mavlink.MAV_RESULT_DENIED)  # armed in GUIDED
    async with _one_flight_on(vehicle, mode="guided", land_timeout_s=3.0) as (v, ex):
        t0 = loop.time()
        await asyncio.wait_for(ex._end(), 30.0)
        rep = ex.reports[0]
        assert rep.landed is False and v.armed and v.mode == "GUIDED"
        assert loop.time() - t0 < 10.0  # given up after land_timeout_s (vehicle time = wall time here)
        assert len(rep.command_failures) >= 2  # asked again, each refusal kept
        assert all(f.startswith("LAND: ") and "denied" in f.lower() for f in rep.command_failures)
        assert vehicle.got and set(vehicle.got) == {("mode", 9.0)}  # LAND and nothing else
