"""Flying the fig1 plans with the time-critical outer loop: 4 simulated copters over real UDP, in GUIDED
(streamed setpoints) and in AUTO (uploaded missions, DO_CHANGE_SPEED from the loop)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from mission.airspace import Zone
from mission.planners import Plan, plan_sequence
from mission.scenario import load_scenario
from mission.timecritical import ControllerParams, neighbour_matrix
from mission.trajectory import DesignLimits, VehicleLimits, build_trajectory
from utm_gcs.demo_data import DemoOp, DemoRun
from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.executor import EventKind, FleetExecutor, Flight, FlightOptions
from utm_gcs.io.session import MavRouter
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
        ex = FleetExecutor(g, flights, params, adj, FlightOptions(mode=mode, alt_m=sc.alt_m), on_event=events.append,
                           red=red)
        if hold is not None:
            sysid, seconds = hold
            orig = ex._emit

            def emit(kind, k, t_s, reason="", _orig=orig):
                _orig(kind, k, t_s, reason)
                if kind is EventKind.STARTED and k == sysid - 1:
                    sim.sim.inject_hold(sysid, seconds)  # the vehicle gets stuck right after it starts

            ex._emit = emit  # type: ignore[method-assign]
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
        assert rep.max_schedule_error_s < 2.0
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
    # the abort action (LOITER) took it out of AUTO/GUIDED while the others flew; at the end it was landed
    assert [r.landed for r in reports] == [True] * 4 and not any(f.session.armed for f in ex.flights)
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
