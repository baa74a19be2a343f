"""The pure flight monitor on a fake clock: unit rules, and closed loops with the pure vehicle simulator
over real MAVLink bytes, including stalls of the ground station of 0.5-5 s."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.airspace import Zone
from mission.conformance import StepChecker
from mission.grid import Grid
from mission.planners import Plan, plan_sequence
from mission.scenario import load_scenario
from mission.timecritical import ControllerParams, neighbour_matrix
from mission.trajectory import DesignLimits, build_trajectory
from mission.vehicle import VehicleLimits
from utm_gcs.monitor import (AbortVehicle, ChangeSpeed, EventKind, ExecutorEvent, FleetMonitor, FlightOptions,
                             MonitoredFlight, SetMode, Setpoint)
from utm_gcs.protocol import MavCodec, mavlink
from utm_gcs.protocol.plan_mission import GuidedSetpoint
from vehicle_sim import SimConfig, Simulation, VehicleConfig

GCS = MavCodec(255, 190)


def _fig1():
    sc = load_scenario("fig1")
    plans = [r for r in plan_sequence(sc.costmap(), sc.operations, planner="exact", pp=sc.planner)
             if isinstance(r, Plan)]
    red = sc.zones == Zone.RED
    trajs = [build_trajectory(p.cells, sc.grid, red, limits=DesignLimits.from_vehicle(VehicleLimits()))
             for p in plans]
    return sc, plans, trajs


SC, PLANS, TRAJS = _fig1()


def _monitor(theta_s: float = 10.0, **options: float) -> FleetMonitor:
    flights = [MonitoredFlight(p.op_id, k + 1, p.cells, t) for k, (p, t) in enumerate(zip(PLANS, TRAJS))]
    adj = neighbour_matrix([p.cells for p in PLANS], r_cells=2, m_steps=2)
    return FleetMonitor(SC.grid, flights, ControllerParams.for_vehicle(VehicleLimits(), theta_s=theta_s), adj,
                        FlightOptions(alt_m=SC.alt_m, **options))


def _latlon(east_m: float, north_m: float) -> tuple[float, float]:
    lla = SC.grid.enu_to_geodetic([east_m, north_m, 0.0])
    return float(lla[0]), float(lla[1])


# -- the step rule ---------------------------------------------------------------------------------
def test_step_checker_checks_every_step_once_with_the_first_sample_at_or_after_it() -> None:
    g = Grid(nx=5, ny=5, n_steps=10, cell_m=10.0, dt_s=10.0)
    c = StepChecker(g, [[0, 0, 0], [1, 1, 0], [2, 2, 0], [3, 2, 1]])
    assert c.feed(-0.5, [5.0, 5.0]) == []  # before step 0
    (s0,) = c.feed(0.0, [5.0, 5.0])
    assert (s0.step, s0.in_cell, s0.margin_m) == (0, True, 5.0)
    assert c.feed(9.99, [14.0, 5.0]) == []
    # a stall: the next sample comes 21 s later; steps 1 and 2 are both checked against it, once each
    s1, s2 = c.feed(21.0, [26.0, 3.0])
    assert [(s.step, s.cell, s.in_cell) for s in (s1, s2)] == [(1, (2, 0), False), (2, (2, 0), True)]
    assert s1.margin_m == pytest.approx(-6.0) and s2.margin_m == pytest.approx(3.0)  # centres (15, 5), (25, 5)
    assert c.feed(21.5, [25.0, 15.0]) == [] and c.feed(30.0, [25.0, 15.0])[0].in_cell
    assert (c.checked, c.inside, c.done, c.min_margin_m) == (4, 3, True, pytest.approx(-6.0))


# -- the monitor's rules ----------------------------------------------------------------------------
def _anchored(**kw: float) -> FleetMonitor:
    mon = _monitor(**kw)
    mon.anchor([100.0] * len(PLANS), now_s=0.0)
    return mon


def _start_positions() -> list[tuple[float, float]]:
    return [_latlon(*t.position([t.start_s])[0]) for t in TRAJS]


def test_the_plan_clock_runs_on_each_vehicles_own_time() -> None:
    mon = _monitor()
    mon.anchor([100.0, 5.0, 7.5, 0.0], now_s=0.0)
    t0 = min(t.start_s for t in TRAJS) - 2.0  # lead_s
    assert [mon.plan_time(k, b) for k, b in enumerate((101.0, 6.0, 7.5, 2.25))] == [t0 + 1, t0 + 1, t0, t0 + 2.25]


def test_positions_older_than_the_newest_are_ignored_and_steps_come_at_the_control_rate() -> None:
    mon = _anchored()
    starts = _start_positions()
    for k, (lat, lon) in enumerate(starts):
        mon.observe(k, 100.0, lat, lon, now_s=0.0)
    first = mon.tick(0.0)
    assert sorted(o.k for o in first if isinstance(o, Setpoint)) == [0, 1, 2, 3]  # pending: hold at the start
    assert all(o.time_boot_ms == 100_000 for o in first if isinstance(o, Setpoint))
    mon.observe(0, 100.05, *starts[0], now_s=0.01)
    assert mon.tick(0.01) == []  # 0.05 s of plan time < one control period (0.1 s): no step
    mon.observe(0, 99.0, *starts[0], now_s=0.02)  # reordered on the link
    assert mon.plan_now_s == pytest.approx(mon.plan_time(0, 100.05))
    mon.observe(0, 100.1, *starts[0], now_s=0.03)
    assert any(isinstance(o, Setpoint) for o in mon.tick(0.03))


def test_a_silent_vehicle_is_lost_after_the_position_timeout_with_its_id() -> None:
    mon = _anchored(position_timeout_s=5.0)
    starts = _start_positions()
    for k, (lat, lon) in enumerate(starts):
        mon.observe(k, 100.0, lat, lon, now_s=0.0)
    mon.tick(0.0)
    for step in range(1, 60):
        now = step * 0.1
        for k in (0, 1, 2):  # vehicle 4 (index 3) says nothing more
            mon.observe(k, 100.0 + now, *starts[k], now_s=now)
        events = [o for o in mon.tick(now) if isinstance(o, ExecutorEvent) and o.kind is EventKind.ABORTED]
        if events:
            break
    assert now == pytest.approx(5.1)
    assert [(e.op_id, e.reason) for e in events] == [(PLANS[3].op_id, "link lost: system 4: no position within 5 s")]
    assert mon.reports[3].status == "aborted"
    mon.lost(2, "system 3: no HEARTBEAT for 3.0 s")
    (e,) = [o for o in mon.tick(now + 0.1) if isinstance(o, ExecutorEvent)]
    assert (e.op_id, e.reason) == (PLANS[2].op_id, "link lost: system 3: no HEARTBEAT for 3.0 s")


def test_a_stalled_ground_station_is_not_a_lost_link_when_positions_are_waiting() -> None:
    """5 s of the ground station's own clock pass between two ticks, but the position that was waiting
    is observed first: no link loss; the age of what the step acted on is 0, the stall is not in it."""
    mon = _anchored(position_timeout_s=3.0)
    starts = _start_positions()
    for k, (lat, lon) in enumerate(starts):
        mon.observe(k, 100.0, lat, lon, now_s=0.0)
    mon.tick(0.0)
    for k, (lat, lon) in enumerate(starts):
        mon.observe(k, 100.5, lat, lon, now_s=5.0)
    out = mon.tick(5.0, time_scale=10.0)
    assert not [o for o in out if isinstance(o, ExecutorEvent)]
    assert mon.ages_s[-4:] == [0.0] * 4
    # a position received 0.2 s before the step, on a clock running at 10x: 2 s of vehicle time old
    for k, (lat, lon) in enumerate(starts):
        mon.observe(k, 100.7, lat, lon, now_s=5.0)
    mon.tick(5.2, time_scale=10.0)
    assert mon.ages_s[-4:] == [pytest.approx(2.0)] * 4


def test_a_vehicle_whose_first_position_has_not_arrived_is_waited_for_then_aborted_as_silent() -> None:
    """Issue 19 item 4 (four vehicles through one MAVProxy link on SITL): the controller is not stepped
    on a missing position ("operation 2 is active but its measured position is not finite"); the others
    wait for it, and once its link times out it alone is aborted and the rest fly on."""
    mon = _anchored()  # position_timeout_s 5 s of ground-station time
    starts = _start_positions()
    t0 = float(min(t.start_s for t in TRAJS))
    steps_before, events = 0, []
    for n in range(0, 120):  # 12 s of plan time: well past every start (lead 2 s)
        now = n * 0.1
        for k, (lat, lon) in enumerate(starts):
            if k != 2:  # vehicle 3's first position never comes
                mon.observe(k, 100.0 + now, lat, lon, now_s=now)
        out = mon.tick(now)
        events += [o for o in out if isinstance(o, ExecutorEvent)]
        if now < 5.0:
            assert not any(isinstance(o, Setpoint) for o in out), now  # no step on a missing position
            steps_before += bool(out)
    assert steps_before == 0
    aborted = [e for e in events if e.kind is EventKind.ABORTED]
    assert [e.op_id for e in aborted] == [PLANS[2].op_id] and "no position within 5 s" in aborted[0].reason
    assert mon.reports[2].status == "aborted" and mon.reports[2].reason.startswith("link lost")
    started = {e.op_id for e in events if e.kind is EventKind.STARTED}
    assert started == {p.op_id for k, p in enumerate(PLANS) if k != 2 and TRAJS[k].start_s < t0 + 9.0}
    assert all(mon.reports[k].status in ("pending", "flying") for k in (0, 1, 3))


def test_an_abort_by_rule_9_shows_its_lag_and_where_it_happened() -> None:
    """A vehicle that never leaves its start cell is aborted by (9); its report's max |zeta - t| is at
    least the lag in the abort's reason and its schedule ends at the abort."""
    mon = _anchored(theta_s=5.0)
    starts = _start_positions()
    t0 = float(TRAJS[0].start_s)
    aborts: list[ExecutorEvent] = []
    for step in range(0, 400):
        boot = 100.0 + step * 0.1
        for k, (lat, lon) in enumerate(starts):
            mon.observe(k, boot, lat, lon, now_s=step * 0.1)
        out = mon.tick(step * 0.1)
        aborts += [o for o in out if isinstance(o, ExecutorEvent) and o.kind is EventKind.ABORTED]
        if any(e.op_id == PLANS[0].op_id for e in aborts):
            assert AbortVehicle(0) in out  # the abort action, carried out by the executor
            break
    (e,) = [e for e in aborts if e.op_id == PLANS[0].op_id]
    assert "abort rule (9)" in e.reason and t0 < e.t_s < t0 + 20
    lag = float(e.reason.split("= ")[1].split(" s")[0])
    rep = mon.reports[0]
    assert lag > 5.0 and rep.max_schedule_error_s >= lag - 1e-3
    t_abort, zeta_abort = rep.zeta[-1]
    assert t_abort == pytest.approx(e.t_s, abs=0.11) and abs(zeta_abort - t_abort) == pytest.approx(lag, abs=1e-3)


# -- closed loops on the pure simulator ------------------------------------------------------------------
def _send(sim: Simulation, msg: object, k: int) -> None:
    sim.deliver(k, GCS.decode(GCS.encode(msg)))


def _prepared_fleet() -> Simulation:
    """Four simulated copters armed in GUIDED, at the flight layer, holding over their start cells."""
    g = SC.grid
    sim = Simulation(SimConfig(count=4, home=(g.origin_lat_deg, g.origin_lon_deg, 10.0), seed=3, wind_m_s=3.0,
                               wind_from_deg=250.0, gust_m_s=0.75, noise_m_s2=0.3, vehicle=VehicleConfig(boot_s=1.0)))
    sim.advance_to(1.5)
    for k in range(4):
        for cmd, p in ((176, (1, 4)), (400, (1,)), (22, (0, 0, 0, 0, 0, 0, SC.alt_m))):
            _send(sim, mavlink.MAVLink_command_long_message(k + 1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p)))), k)
        _send(sim, mavlink.MAVLink_command_long_message(k + 1, 1, 511, 0, 33, 1e5, 0, 0, 0, 0, 0), k)  # 10 Hz
    sim.advance_to(20.0)
    for _ in range(600):  # fly to the start cells
        for k, (lat, lon) in enumerate(_start_positions()):
            m = GuidedSetpoint(round(lat * 1e7), round(lon * 1e7), SC.alt_m, 0, 0, 0).to_message(k + 1)
            m.type_mask |= 0b111000
            _send(sim, m, k)
        sim.advance_to(sim.time_s + 0.1)
    sim.pop_datagrams()
    return sim


def _fly_closed_loop(sim: Simulation, *, stall_at_s: float | None = None, stall_s: float = 0.0,
                     paced: bool = True, spoof: tuple[float, int, float] | None = None) -> FleetMonitor:
    """The monitor flies the fleet: every 0.1 s of vehicle time it reads the positions the vehicles
    sent and sends back what it decided. From plan time ``stall_at_s`` the ground station stalls for
    ``stall_s`` of its own clock: a paced simulator waits for it; a free-running one (speed-up 1) flies
    on blind and the ground station then sees only the newest position of each vehicle. ``spoof``
    (plan time, k, time_boot s): from that plan time on, one forged position of vehicle k with that
    time_boot is observed (a spoofed GLOBAL_POSITION_INT) before the real ones."""
    mon = _monitor()
    newest: dict[int, tuple[float, float, float]] = {}
    now = 0.0  # the ground station's clock

    def read(observe: bool = True) -> None:  # only the newest position of each vehicle counts
        got: dict[int, tuple[float, float, float]] = {}
        for k, data in sim.pop_datagrams():
            for m in GCS.decode(data):
                if m.get_type() == "GLOBAL_POSITION_INT":
                    got[k] = (m.time_boot_ms / 1e3, m.lat / 1e7, m.lon / 1e7)
        newest.update(got)
        if observe:
            for k in sorted(got):
                mon.observe(k, *got[k], now)

    read(observe=False)
    sim.advance_to(sim.time_s + 0.1)
    read(observe=False)
    mon.anchor([newest[k][0] for k in range(4)], now)
    for k in range(4):
        mon.observe(k, *newest[k], now)
    stalled = False
    while not mon.done and sim.time_s < 2000:
        t_plan = mon.plan_now_s
        if stall_at_s is not None and not stalled and t_plan is not None and t_plan >= stall_at_s:
            stalled = True
            now += stall_s
            if not paced:
                sim.advance_to(sim.time_s + stall_s)  # the vehicles fly on, nobody steers them
                read()
        if spoof is not None and t_plan is not None and t_plan >= spoof[0]:
            mon.observe(spoof[1], spoof[2], *newest[spoof[1]][1:], now)
            spoof = None
        for out in mon.tick(now, time_scale=1.0):
            if isinstance(out, Setpoint):
                msg = GuidedSetpoint(round(out.lat_deg * 1e7), round(out.lon_deg * 1e7), out.alt_m, out.vn_m_s,
                                     out.ve_m_s, 0).to_message(out.k + 1, time_boot_ms=out.time_boot_ms)
                _send(sim, msg, out.k)
            elif isinstance(out, (SetMode, AbortVehicle)):  # the abort action here: LOITER (a pilot at mid-stick)
                mode = {"LAND": 9, "LOITER": 5, "RTL": 6}[out.mode if isinstance(out, SetMode) else "LOITER"]
                _send(sim, mavlink.MAVLink_command_long_message(out.k + 1, 1, 176, 0, 1, mode, 0, 0, 0, 0, 0), out.k)
            assert not isinstance(out, ChangeSpeed)
        sim.advance_to(sim.time_s + 0.1)
        now += 0.1
        read()
    assert mon.done
    return mon


@pytest.mark.slow
def test_the_monitor_flies_fig1_in_its_cells_with_a_paced_stall() -> None:
    """A 5 s stall of the ground station while the simulator waits for it changes nothing."""
    mon = _fly_closed_loop(_prepared_fleet(), stall_at_s=60.0, stall_s=5.0, paced=True)
    for rep, plan in zip(mon.reports, PLANS):
        assert rep.status == "completed", rep.reason
        assert (rep.steps_in_cell, rep.steps_total) == (plan.n_steps, plan.n_steps)
        assert rep.max_schedule_error_s < 2.0
    assert max(mon.ages_s) == pytest.approx(5.0)  # the step after the stall acted on a 5 s old position


@pytest.mark.slow
@pytest.mark.parametrize("stall_s", [0.5, 5.0])
def test_a_blind_stall_ends_every_operation_by_completion_or_rule_9(stall_s: float) -> None:
    """The vehicles fly on without their ground station for 0.5-5 s: every operation still ends, completed
    or aborted by rule (9) (never by a lost link: the positions were waiting), and each plan step is
    checked once."""
    mon = _fly_closed_loop(_prepared_fleet(), stall_at_s=60.0, stall_s=stall_s, paced=False)
    for rep, plan in zip(mon.reports, PLANS):
        assert rep.status in ("completed", "aborted"), rep
        if rep.status == "aborted":
            assert "abort rule (9)" in rep.reason, rep.reason
        else:
            assert rep.steps_total == plan.n_steps
        assert rep.steps_total <= plan.n_steps
    if stall_s <= 0.5:
        assert all(r.status == "completed" for r in mon.reports)
        assert sum(r.steps_in_cell for r in mon.reports) >= 0.97 * sum(p.n_steps for p in PLANS)
    assert not math.isnan(mon.reports[0].speed_cmd_m_s)
    assert np.all(np.asarray(mon.ages_s) >= 0.0)


def test_a_clock_jump_or_reboot_of_one_vehicle_aborts_only_its_operation_and_moves_no_other_clock() -> None:
    for bad_boot, what in ((2.2e6, "jumped ahead"), (3.0, "went back")):
        mon = _anchored()
        starts = _start_positions()
        for k, (lat, lon) in enumerate(starts):
            mon.observe(k, 100.0, lat, lon, now_s=0.0)
        mon.tick(0.0)
        before = mon.plan_now_s
        mon.observe(0, bad_boot, *starts[0], now_s=0.05)
        for k in (1, 2, 3):
            mon.observe(k, 100.1, *starts[k], now_s=0.1)
        out = mon.tick(0.1)
        events = [o for o in out if isinstance(o, ExecutorEvent)]
        assert [(e.kind, e.op_id) for e in events] == [(EventKind.ABORTED, PLANS[0].op_id)]
        assert events[0].reason == f"system 1: clock {what}" + (" (a reboot?)" if what == "went back" else "") + \
            f" from time_boot 100.000 s to {bad_boot:.3f} s"
        assert AbortVehicle(0) in out  # it is reachable: it takes the abort action
        assert mon.plan_now_s == pytest.approx(before + 0.1)  # the others' clock moved by their own 0.1 s only
        assert [r.status for r in mon.reports[1:]] == ["pending"] * 3
        mon.observe(0, 100.2, *starts[0], now_s=0.2)  # its later (true) positions change nothing
        assert not [o for o in mon.tick(0.2) if isinstance(o, ExecutorEvent)]


def test_a_long_gap_at_a_measured_speed_up_is_not_a_jump() -> None:
    """10 s of ground-station silence at speed-up 8 advance a vehicle clock by 80 s: expected, no abort."""
    mon = _anchored()
    starts = _start_positions()
    for k, (lat, lon) in enumerate(starts):
        mon.observe(k, 100.0, lat, lon, now_s=0.0)
    mon.tick(0.0, time_scale=8.0)
    for k, (lat, lon) in enumerate(starts):
        mon.observe(k, 180.0, lat, lon, now_s=10.0)
    assert not [o for o in mon.tick(10.0, time_scale=8.0) if isinstance(o, ExecutorEvent)
                and "clock" in o.reason]


@pytest.mark.slow
def test_a_spoofed_position_from_the_future_aborts_one_operation_and_the_fleet_flies_on() -> None:
    """Issue 18: a GLOBAL_POSITION_INT of sysid 1 with time_boot 2.2e6 s in the middle of fig1: the
    operation of system 1 is aborted with the reason, the other three complete in their cells."""
    mon = _fly_closed_loop(_prepared_fleet(), spoof=(60.0, 0, 2.2e6))
    assert mon.reports[0].status == "aborted" and "system 1: clock jumped ahead" in mon.reports[0].reason
    for rep, plan in zip(mon.reports[1:], PLANS[1:]):
        assert rep.status == "completed", rep.reason
        assert (rep.steps_in_cell, rep.steps_total) == (plan.n_steps, plan.n_steps)


@pytest.mark.parametrize("carry_s", [0.0, 0.5])
def test_positions_late_by_the_link_are_carried_forward_by_their_velocity(carry_s: float) -> None:
    """Every vehicle flies exactly on its trajectory, but only vehicle 1's positions are fresh: the others'
    newest are 0.3 s of their own time older (lost and delayed telemetry). Used as they are, they show those
    vehicles 0.3 s behind, and (9)-(10) slow them down and their schedule error grows; carried forward by
    the velocity measured with them, the fleet keeps its schedule."""
    mon = _anchored(carry_s=carry_s)
    t0 = min(t.start_s for t in TRAJS) - 2.0
    end = max(t.end_s for t in TRAJS)
    lag_s = 0.3

    def state(k: int, tau: float) -> tuple[float, float, float, float]:
        traj = TRAJS[k]
        z = min(max(tau, traj.start_s), traj.end_s)
        (e, n), (ve, vn) = traj.position([z])[0][:2], traj.velocity([z])[0][:2]
        if not traj.start_s < tau < traj.end_s:
            ve = vn = 0.0
        return float(e), float(n), float(ve), float(vn)

    for step in range(int((end - t0) / 0.1)):
        tau = t0 + 0.1 * step
        for k in range(len(TRAJS)):
            seen = tau if k == 0 else tau - lag_s
            e, n, ve, vn = state(k, seen)
            mon.observe(k, 100.0 + seen - t0, *_latlon(e, n), now_s=0.1 * step, ve_m_s=ve, vn_m_s=vn)
        mon.tick(0.1 * step)
    late = max(r.max_schedule_error_s for r in mon.reports[1:])
    if carry_s:
        assert late < 0.1
    else:
        assert late > 0.25  # the vehicles shown 0.3 s behind fell behind schedule with them


def test_a_vehicle_is_ready_at_its_start_only_once_its_hover_has_lasted() -> None:
    """Issue 19 on SITL: one sample within 1 m and under 0.3 m/s made the last vehicle ready while it
    came back from an overshoot or still climbed; AUTO then began early for it and it missed step 1.
    The traces below are those vehicles' (10 Hz, time_boot s, distance m, speed m/s, climb m/s, alt error m)."""
    from utm_gcs.monitor import StartHover

    def first_ready(trace: list[tuple[float, float, float, float, float]]) -> float | None:
        h = StartHover(tolerance_m=1.0, settle_s=2.0)
        return next((t for t, *rest in trace if h.feed(t, *rest)), None)

    # back from a 0.9 m overshoot: 0.85 m at 0.2 m/s (one sample would do), then 1 m/s back through
    # the centre, 0.6 m beyond, and only then still
    overshoot = [(100.0, 0.85, 0.2, 0.0, 0.0), (100.1, 0.8, 1.0, 0.0, 0.0), (100.5, 0.2, 1.1, 0.0, 0.0),
                 (101.0, 0.6, 0.4, 0.0, 0.0)] + [(101.1 + 0.1 * i, 0.3, 0.1, 0.0, 0.0) for i in range(30)]
    assert first_ready(overshoot) == pytest.approx(103.1)
    # still climbing at 1.2 m/s, 1.3 m below the altitude, right above the cell
    climb = [(50.0 + 0.1 * i, 0.1, 0.05, max(0.0, 1.2 - 0.12 * i), min(0.0, -1.3 + 0.13 * i)) for i in range(60)]
    assert first_ready(climb) == pytest.approx(52.8)  # still from 50.8 s (0.24 m/s up, 0.26 m below); one sample: 50.0
    # a reboot (time_boot going back) starts the count again
    h = StartHover(tolerance_m=1.0, settle_s=2.0)
    assert not h.feed(10.0, 0.1, 0.0, 0.0, 0.0) and not h.feed(5.0, 0.1, 0.0, 0.0, 0.0)
    assert not h.feed(6.9, 0.1, 0.0, 0.0, 0.0) and h.feed(7.0, 0.1, 0.0, 0.0, 0.0)
