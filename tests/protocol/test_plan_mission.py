"""Trajectory -> AUTO mission items and GUIDED setpoints, and flying them in the pure simulator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from plan_flight import Flight, fly, fly_guided

from mission.grid import Grid
from mission.planners import plan_sequence
import dataclasses

from mission.scenario import load_scenario
from mission.errors import InfeasibleTrajectory
from mission.trajectory import DesignLimits, Trajectory, build_trajectory
from mission.vehicle import VehicleLimits
from utm_gcs.protocol import MavCodec, from_qgc_plan, from_wpl, validate_item
from utm_gcs.protocol.errors import MissionBuildError, MissionCapacityError, PlanSpeedError, ProtocolError
from utm_gcs.protocol.mission_transfer import MissionResult
from utm_gcs.protocol.vehicle_params import VehicleParams
from utm_gcs.protocol.plan_mission import (GUIDED_POS_VEL_MASK, PlannedMission, WaypointNav, build_mission,
                                           guided_setpoint)

# The fig1 plans move 2 cells per 5 s step from a hover: they need WPNAV_ACCEL 500 cm/s² (README).
VEHICLE = VehicleLimits(speed_m_s=10.0, accel_m_s2=5.0)
DESIGN = DesignLimits.from_vehicle(VEHICLE, accel_fraction=0.8)
SIM_PARAMS = {"WPNAV_ACCEL": 500.0, "WPNAV_JERK": 5.0}
SMALL = Grid(nx=6, ny=6, n_steps=20, cell_m=10.0, dt_s=10.0, origin_lat_deg=37.5072, origin_lon_deg=-122.2605)
SMALL_RED = np.zeros(SMALL.shape, dtype=bool)


@pytest.fixture(scope="module")
def fig1() -> tuple[object, list[Trajectory], np.ndarray]:
    # fig1's plans at 5 s per step (the file now has 10 s steps): the figures in README were measured so
    base = load_scenario("fig1")
    sc = dataclasses.replace(base, grid=dataclasses.replace(base.grid, dt_s=5.0))
    plans = plan_sequence(sc.costmap(), sc.operations, planner="exact", pp=sc.planner)
    red = sc.airspace().red
    return sc, [build_trajectory(p.cells, sc.grid, red, limits=DESIGN) for p in plans], red


def small_traj(plan: list[list[int]]) -> Trajectory:
    return build_trajectory(plan, SMALL, SMALL_RED, limits=DesignLimits(design_speed_m_s=5.0, design_accel_m_s2=1.0))


# -- conversions you can check by hand -----------------------------------------------------------
def test_known_cell_centre_becomes_the_waypoint_lat_lon() -> None:
    # cell (2, 3) of a 10 m grid: centre 25 m east, 35 m north of the SW corner
    traj = small_traj([[0, 2, 3], [1, 3, 3]])
    m = build_mission(traj, alt_m=30.0)
    wp0 = m.items[m.first_waypoint_seq - 1]
    lat0 = math.radians(37.5072)
    e2 = 6.69437999014e-3
    a = 6378137.0
    meridian = a * (1 - e2) / (1 - e2 * math.sin(lat0) ** 2) ** 1.5
    normal = a / math.sqrt(1 - e2 * math.sin(lat0) ** 2)
    lat = 37.5072 + math.degrees(35.0 / meridian)
    lon = -122.2605 + math.degrees(25.0 / (normal * math.cos(lat0)))
    assert abs(wp0.x - lat * 1e7) <= 2 and abs(wp0.y - lon * 1e7) <= 2  # 2e-7 deg: about 2 cm
    assert (wp0.command, wp0.frame, wp0.z) == (16, 6, 30.0)


@pytest.mark.parametrize(("plan", "north_sign", "east_sign"), [
    ([[0, 1, 1], [1, 2, 1]], 0, 1),   # eastbound
    ([[0, 1, 1], [1, 1, 2]], 1, 0),   # northbound
    ([[0, 2, 2], [1, 1, 1]], -1, -1),  # south-west
])
def test_guided_velocity_is_ned(plan: list[list[int]], north_sign: int, east_sign: int) -> None:
    traj = small_traj(plan)
    sp = guided_setpoint(traj, 5.0, alt_m=20.0)
    assert np.sign(round(sp.vn_m_s, 9)) == north_sign and np.sign(round(sp.ve_m_s, 9)) == east_sign
    assert sp.vd_m_s == 0.0 and sp.alt_m == 20.0
    ve, vn = traj.velocity(5.0)
    assert (sp.ve_m_s, sp.vn_m_s) == pytest.approx((ve, vn))
    fast = guided_setpoint(traj, 5.0, rate=1.5, alt_m=20.0)
    assert (fast.vn_m_s, fast.ve_m_s) == pytest.approx((1.5 * vn, 1.5 * ve))
    lat, lon, _ = SMALL.enu_to_geodetic(np.append(traj.position(5.0), 0.0))
    assert (sp.lat_e7, sp.lon_e7) == (round(lat * 1e7), round(lon * 1e7))


def test_guided_message_mask_frame_and_wire_round_trip() -> None:
    assert GUIDED_POS_VEL_MASK == 3520  # the wiki's position + velocity mask
    ignored = {bit for bit in range(12) if GUIDED_POS_VEL_MASK >> bit & 1}
    assert ignored == {6, 7, 8, 10, 11}  # accel x/y/z, yaw, yaw rate; position, velocity and force bits clear
    sp = guided_setpoint(small_traj([[0, 1, 1], [1, 2, 1]]), 5.0, alt_m=20.0)
    codec = MavCodec(255, 190)
    (msg,) = codec.decode(codec.encode(sp.to_message(3, 1, time_boot_ms=1234)))
    assert msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
    assert (msg.target_system, msg.coordinate_frame, msg.type_mask, msg.time_boot_ms) == (3, 6, 3520, 1234)
    assert (msg.lat_int, msg.lon_int) == (sp.lat_e7, sp.lon_e7)
    assert msg.vy == pytest.approx(sp.ve_m_s) and msg.vx == pytest.approx(sp.vn_m_s, abs=1e-6)
    with pytest.raises(MissionBuildError, match="rate"):
        guided_setpoint(small_traj([[0, 1, 1], [1, 2, 1]]), 5.0, rate=-1.0, alt_m=20.0)


def test_waypoint_nav_refuses_a_bad_speed() -> None:
    with pytest.raises(MissionBuildError):
        WaypointNav(speed_m_s=float("nan"))


# -- layout ----------------------------------------------------------------------------------------
def _speed_in_force_per_leg(m: PlannedMission) -> list[float]:
    """Replays ArduPilot's rule (AP_Mission, seen on SITL): the DO items after NAV n run when n
    completes, so the speed in force as leg n (waypoint n -> n+1) begins is the last one set before
    waypoint n+1's item."""
    speed, per_leg, seen = None, [], 0
    for item in m.items:
        if item.command == 178:
            speed = item.param2
        elif item.command == 16:
            if seen:
                per_leg.append(speed)
            seen += 1
    return per_leg  # type: ignore[return-value]


def test_layout_takeoff_first_land_last_speeds_per_leg(fig1) -> None:
    sc, trajs, red = fig1
    for traj in trajs:
        m = build_mission(traj, red, alt_m=sc.alt_m)
        assert m.items[0].command == 22 and m.items[0].z == sc.alt_m and m.items[0].frame == 6
        assert m.items[-1].command == 21 and m.items[-1].frame == 6
        assert (m.items[-1].x, m.items[-1].y) == (m.items[m.waypoint_seq[-1] - 1].x, m.items[m.waypoint_seq[-1] - 1].y)
        wps = [it for it in m.items if it.command == 16]
        assert len(wps) == m.waypoint_seq.size and all(w.param1 == 0 and w.frame == 6 for w in wps)
        assert all(validate_item(it) == MissionResult.ACCEPTED for it in m.wire_items())
        # the waypoints are cell centres of the plan (fig1 needs no extra samples)
        assert np.allclose((m.waypoint_enu_m / sc.grid.cell_m - 0.5) % 1.0, 0.0)
        assert m.step_seq[0] == m.first_waypoint_seq and m.step_seq[-1] == m.waypoint_seq[-1]
        # leg speeds are the planned averages and each is in force on its leg
        chord = np.linalg.norm(np.diff(m.waypoint_enu_m, axis=0), axis=1)
        assert np.allclose(m.leg_speed_m_s, chord / np.diff(m.waypoint_times_s))
        assert np.allclose(_speed_in_force_per_leg(m), m.leg_speed_m_s)
        speeds = [it for it in m.items if it.command == 178]
        assert all(s.param1 == 1 for s in speeds)
        # no repeats, but for leg 0's speed twice: after the takeoff (the approach to waypoint 0) and after
        # waypoint 0 (where AUTO starts when the vehicle is already there)
        assert speeds[0].param2 == speeds[1].param2
        assert all(abs(a.param2 - b.param2) > 0.01 for a, b in zip(speeds[1:], speeds[2:]))
        assert m.count == len(m.items) + 1 < 650


def test_rtl_end_and_home_slot(fig1) -> None:
    sc, trajs, red = fig1
    m = build_mission(trajs[0], red, alt_m=sc.alt_m, end="rtl")
    assert m.items[-1].command == 20 and m.wire_items()[0] is m.home and m.home.frame == 0
    with pytest.raises(MissionBuildError, match="end"):
        build_mission(trajs[0], red, alt_m=sc.alt_m, end="loiter")


def test_waiting_in_a_cell_becomes_a_hold() -> None:
    traj = small_traj([[0, 1, 1], [1, 2, 1], [2, 2, 1], [3, 3, 1]])
    m = build_mission(traj, alt_m=10.0, merge_collinear=False)
    wps = [it for it in m.items if it.command == 16]
    assert [w.param1 for w in wps] == [0.0, 10.0, 0.0]
    assert m.step_seq[1] == m.step_seq[2] == m.waypoint_seq[1]


def test_merge_collinear_and_capacity(fig1) -> None:
    sc, trajs, red = fig1
    full = build_mission(trajs[0], red, alt_m=sc.alt_m, merge_collinear=False)
    merged = build_mission(trajs[0], red, alt_m=sc.alt_m)
    assert merged.merged > 0 and merged.count == full.count - merged.merged
    assert (merged.step_seq == -1).sum() == merged.merged
    # only as many merges as the capacity needs
    fit = build_mission(trajs[0], red, alt_m=sc.alt_m, merge_collinear=False, capacity_items=full.count - 2)
    assert fit.count <= full.count - 2 and 1 <= fit.merged < merged.merged
    with pytest.raises(MissionCapacityError) as err:
        build_mission(trajs[0], red, alt_m=sc.alt_m, capacity_items=merged.count - 1)
    assert err.value.needed == merged.count and err.value.capacity == merged.count - 1
    assert isinstance(err.value, OverflowError) and isinstance(err.value, ProtocolError)
    assert f"needs {merged.count} items" in str(err.value)


def test_refuses_a_plan_faster_than_the_waypoint_speed(fig1) -> None:
    sc, trajs, red = fig1
    with pytest.raises(PlanSpeedError, match=r"leg 0 \(plan steps 0->1, cells \(2, 3\)->\(4, 3\)\) needs 4 m/s") as err:
        build_mission(trajs[0], red, alt_m=sc.alt_m, nav=VehicleParams.decode({"WPNAV_SPEED": 350.0}).nav)
    assert err.value.leg == 0 and err.value.limit_m_s == 3.5 and isinstance(err.value, ValueError)
    assert "(WPNAV_SPEED 350 cm/s)" in str(err.value) and "WP_SPD" not in str(err.value)
    with pytest.raises(PlanSpeedError, match="3.9 m/s") as err:  # a 2026 vehicle is told in its own names
        build_mission(trajs[0], red, alt_m=sc.alt_m, nav=VehicleParams.decode({"WP_SPD": 3.9}).nav)
    assert "(WP_SPD 3.9 m/s)" in str(err.value) and "WPNAV" not in str(err.value)
    build_mission(trajs[0], red, alt_m=sc.alt_m, nav=VehicleParams.decode({"WP_SPD": 4.0}).nav)


def test_refuses_a_radius_that_cuts_corners_out_of_the_cell() -> None:
    traj = small_traj([[0, 1, 1], [1, 2, 1]])
    with pytest.raises(MissionBuildError, match="WPNAV_RADIUS below 500 cm"):
        build_mission(traj, alt_m=10.0, nav=WaypointNav(radius_m=5.0))
    build_mission(traj, alt_m=10.0, nav=WaypointNav(radius_m=4.9))


def test_a_chord_that_strays_from_the_curve_is_split() -> None:
    traj = small_traj([[0, 0, 0], [1, 2, 1], [2, 4, 0]])
    coarse = build_mission(traj, alt_m=10.0, max_chord_error_m=100.0)
    fine = build_mission(traj, alt_m=10.0, max_chord_error_m=0.2)
    assert coarse.waypoint_seq.size == 3 and fine.waypoint_seq.size > 3
    t = np.linspace(traj.start_s, traj.end_s, 400)
    curve = traj.position(t)
    wp = fine.waypoint_enu_m
    assert np.allclose(traj.position(fine.waypoint_times_s), wp)  # samples of the curve
    d = np.min([_seg_dist(curve, wp[k], wp[k + 1]) for k in range(len(wp) - 1)], axis=0)
    assert d.max() <= 0.2 + 1e-9


def _arch(red_cell: tuple[int, int], ny: int = 4) -> tuple[Trajectory, np.ndarray]:
    """One cubic from cell (0, 0) to (2, 0) arching north over cell (1, 0) up to y = 20 m; ``red_cell`` red
    throughout."""
    grid = Grid(nx=4, ny=ny, n_steps=4, cell_m=10.0, dt_s=10.0)
    ctrl = np.array([[[5.0, 5.0], [5 + 20 / 3, 25.0], [25 - 20 / 3, 25.0], [25.0, 5.0]]])
    traj = Trajectory(np.array([0.0, 10.0]), ctrl, np.array([0]), np.array([[0, 0, 0], [1, 2, 0]]), grid, 5.0, 1.0, 0.0)
    red = np.zeros(grid.shape, dtype=bool)
    red[:, red_cell[0], red_cell[1]] = True
    return traj, red


def test_a_chord_through_red_is_split_along_the_curve_or_refused() -> None:
    traj, red = _arch((1, 0))  # the chord cuts the red cell the curve arches over
    assert build_mission(traj, alt_m=10.0, max_chord_error_m=100.0).waypoint_seq.size == 2
    m = build_mission(traj, red, alt_m=10.0, max_chord_error_m=100.0)
    wp = m.waypoint_enu_m
    assert wp.shape[0] == 3 and np.allclose(wp[1], [15.0, 20.0])  # the curve at mid time
    for a, b in zip(wp[:-1], wp[1:]):
        pts = a + np.linspace(0.0, 1.0, 500)[:, None] * (b - a)
        assert not np.any(red[0][tuple(traj.grid.enu_to_cell(pts).T)])
    assert m.stops == 0 and all(it.param1 == 0 for it in m.items if it.command == 16)
    traj, red = _arch((1, 0), ny=2)  # now the split sample lies on the grid's north edge
    m = build_mission(traj, red, alt_m=10.0, max_chord_error_m=100.0)
    assert m.stops == 1 and [it.param1 for it in m.items if it.command == 16] == [0.0, 1.0, 0.0]
    traj, red = _arch((1, 1))  # the curve itself crosses red: no sampling can help
    with pytest.raises(MissionBuildError, match="touches a red cell even after 4 halvings"):
        build_mission(traj, red, alt_m=10.0)


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    s = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * d), axis=1)


def test_qgc_plan_and_wpl_read_back_the_same_mission(fig1) -> None:
    sc, trajs, red = fig1
    m = build_mission(trajs[1], red, alt_m=sc.alt_m)
    home, items = from_qgc_plan(json.dumps(m.to_qgc_plan()))
    assert items == list(m.items) and (home.x, home.y) == (m.home.x, m.home.y)
    home, items = from_wpl(m.to_wpl())
    assert items == list(m.items) and home == m.home
    assert m.to_wpl().splitlines()[0] == "QGC WPL 110"


def _random_case(seed: int) -> tuple[Trajectory, np.ndarray]:
    """A random walk of up to 2 cells per 10 s step (waits included) on a 10 x 10 grid, random red cells off it."""
    rng = np.random.default_rng(seed)
    grid = Grid(nx=10, ny=10, n_steps=30, cell_m=10.0, dt_s=10.0, origin_lat_deg=-35.0, origin_lon_deg=149.0)
    n = int(rng.integers(2, 12))
    moves = np.array([(a, b) for a in range(-2, 3) for b in range(-2, 3) if a * a + b * b <= 4])
    walk = np.cumsum(np.vstack([rng.integers(0, 10, 2), moves[rng.integers(0, len(moves), n - 1)]]), axis=0)
    plan = np.column_stack([np.arange(n) + int(rng.integers(0, 30 - n)), np.clip(walk, 0, 9)])
    red = np.zeros(grid.shape, dtype=bool)
    for _ in range(int(rng.integers(0, 15))):
        k = int(rng.integers(0, 30))
        red[k : k + int(rng.integers(1, 30)), rng.integers(0, 10), rng.integers(0, 10)] = True
    red[plan[:, 0], plan[:, 1], plan[:, 2]] = False
    return build_trajectory(plan, grid, red, limits=DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0)), red


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1))
def test_random_plans_give_valid_missions_whose_legs_avoid_red(seed: int) -> None:
    try:
        traj, red = _random_case(seed)
    except InfeasibleTrajectory:
        event("trajectory infeasible")
        return
    try:
        m = build_mission(traj, red, alt_m=25.0, merge_collinear=bool(seed % 2))
    except PlanSpeedError:
        raise
    except MissionBuildError as err:
        assert "never moves" in str(err) or "even after" in str(err)
        event(f"refused: {str(err).split(':')[0][:40]}")
        return
    event("legs split" if not np.isin(m.waypoint_times_s, traj.step_times_s).all() else "built")
    if m.stops:
        event("stop near red or the edge")
        wps = [it for it in m.items if it.command == 16]
        assert sum(w.param1 == 1.0 for w in wps) >= m.stops
    g = traj.grid
    assert all(validate_item(it) == MissionResult.ACCEPTED for it in m.wire_items())
    assert m.items[0].command == 22 and m.items[-1].command == 21
    assert np.allclose(traj.position(m.waypoint_times_s), m.waypoint_enu_m)
    assert np.all(m.leg_speed_m_s <= 10.0)
    by_seq = dict(zip(m.waypoint_seq.tolist(), m.waypoint_enu_m))
    centres = g.cell_center_enu(traj.cells[:, 1:])
    for row, seq in enumerate(m.step_seq.tolist()):
        if seq >= 0:
            assert np.allclose(by_seq[seq], centres[row])
    # each point of a leg, at the time the leg's constant speed puts it there, is out of red at the
    # steps either side of that time (a merged leg spans several steps)
    for k in range(m.waypoint_seq.size - 1):
        a, b = m.waypoint_enu_m[k], m.waypoint_enu_m[k + 1]
        length = float(np.linalg.norm(b - a))
        t_leave = m.waypoint_times_s[k + 1] - length / m.leg_speed_m_s[k]  # after any hold at a
        s = np.linspace(0.0, 1.0, 400)
        cells = g.enu_to_cell(a + s[:, None] * (b - a))
        step = g.time_to_step(t_leave + s * (m.waypoint_times_s[k + 1] - t_leave))
        for lo in (np.floor(step + 1e-9), np.ceil(step - 1e-9)):
            assert not red[lo.astype(int), cells[:, 0], cells[:, 1]].any()


# -- flown in the simulator ------------------------------------------------------------------------
def _corridor(m: PlannedMission, traj: Trajectory) -> set[tuple[int, int]]:
    """The reserved cells plus every cell the planned curve or a commanded leg touches (closed
    cells: a diagonal leg through a cell corner touches all four cells there). A 2-cell hop
    passes through a cell that is not reserved; the curve and the legs both do."""
    g = traj.grid
    cells = {tuple(c) for c in traj.cells[:, 1:].tolist()}
    cells |= {tuple(c) for c in g.enu_to_cell(traj.position(np.linspace(traj.start_s, traj.end_s, 5000))).tolist()}
    wp = m.waypoint_enu_m
    for a, b in zip(wp[:-1], wp[1:]):
        lo, hi = (
            np.floor(np.minimum(a, b) / g.cell_m).astype(int) - 1,
            np.floor(np.maximum(a, b) / g.cell_m).astype(int) + 1,
        )
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                box = np.array([[i, j], [i + 1, j + 1]], dtype=float) * g.cell_m
                s = np.linspace(0.0, 1.0, 2001)[:, None]
                p = a + s * (b - a)
                gap = np.maximum(np.maximum(box[0] - p, p - box[1]), 0.0)
                if np.linalg.norm(gap, axis=1).min() < 1e-6:
                    cells.add((i, j))
    return cells


def _measure(m: PlannedMission, traj: Trajectory, f: Flight, red: np.ndarray) -> dict[str, float]:
    g = traj.grid
    at_steps = f.at_plan_time(traj.step_times_s, traj)
    in_cell = np.all(g.enu_to_cell(at_steps) == traj.cells[:, 1:], axis=1)
    span = (f.t_s >= f.plan_start_s) & (f.t_s <= f.plan_start_s + traj.end_s - traj.start_s)
    path = f.enu_m[span, :2]
    wp = m.waypoint_enu_m
    cross = np.min([_seg_dist(path, wp[k], wp[k + 1]) for k in range(len(wp) - 1)], axis=0)
    corridor = _corridor(m, traj)
    cells = g.enu_to_cell(path)
    in_corridor = np.array([tuple(c) in corridor for c in cells.tolist()])
    steps = np.clip(np.round(g.time_to_step(traj.start_s + f.t_s[span] - f.plan_start_s)).astype(int), 0, g.n_steps - 1)
    in_red = red[steps, cells[:, 0], cells[:, 1]]
    lag = np.linalg.norm(at_steps - traj.position(traj.step_times_s), axis=1)
    return {"in_cell": float(in_cell.mean()), "cross_max_m": float(cross.max()), "corridor": float(in_corridor.mean()),
            "red": int(in_red.sum()), "lag_end_m": float(lag[-1]), "alt_min_m": float(f.enu_m[span, 2].min())}


def test_fig1_missions_fly_inside_their_cells_in_the_simulator(fig1) -> None:
    """AUTO, open loop from the plan start, no wind or noise: the path stays on the commanded legs
    (cross-track within the waypoint radius) and in the reserved corridor, never in red; timing
    drifts (corners slow the vehicle), which the outer loop corrects, so only some steps are in-cell."""
    sc, trajs, red = fig1
    results = []
    for traj in trajs:
        m = build_mission(traj, red, alt_m=sc.alt_m)
        f = fly(m, traj, params=SIM_PARAMS)
        assert f.uploaded == len(m.items)
        r = _measure(m, traj, f, red)
        results.append(r)
        assert r["cross_max_m"] < m.radius_m / 2 + 0.25  # the blend is within r/2 of the polyline
        assert r["corridor"] == 1.0 and r["red"] == 0
        assert abs(r["alt_min_m"] - sc.alt_m) < 0.5
    print("fig1 AUTO open loop:", [{k: round(v, 3) for k, v in r.items()} for r in results])
    in_cell = np.mean([r["in_cell"] for r in results])
    assert in_cell >= 0.2  # measured 0.27 (README); a regression in layout or speeds shows here


def test_fig1_guided_setpoints_track_the_plan(fig1) -> None:
    """GUIDED, streaming p(ζ), p'(ζ) at 5 Hz with ζ = plan clock: the vehicle follows the schedule itself."""
    sc, trajs, red = fig1
    for traj in trajs[:2]:
        f = fly_guided(traj, alt_m=sc.alt_m, params=SIM_PARAMS)
        at_steps = f.at_plan_time(traj.step_times_s, traj)
        in_cell = np.all(sc.grid.enu_to_cell(at_steps) == traj.cells[:, 1:], axis=1)
        err = np.linalg.norm(at_steps - traj.position(traj.step_times_s), axis=1)
        print(f"fig1 GUIDED open loop: in-cell {in_cell.mean():.3f}, max error at steps {err.max():.2f} m")
        assert in_cell.all() and err.max() < 2.0


def test_docstring_examples() -> None:
    import doctest

    import utm_gcs.protocol.plan_mission as module

    result = doctest.testmod(module)
    assert result.attempted >= 3 and result.failed == 0


def test_the_demo_skips_a_mission_it_cannot_build_with_a_note(fig1, tmp_path) -> None:
    # demo.py exports each operation's AUTO mission; one the vehicle cannot fly as planned (here a
    # waypoint radius that cuts corners out of the cells) is skipped with a note, not a crash
    from utm_gcs.demo import DemoOp, _write_mission

    sc, trajs, red = fig1
    ok, bad = DemoOp("a", "operator1", "planned"), DemoOp("b", "operator1", "planned")
    _write_mission(tmp_path, ok, trajs[0], red, sc.alt_m, WaypointNav(radius_m=2.0))
    _write_mission(tmp_path, bad, trajs[0], red, sc.alt_m, WaypointNav(radius_m=50.0))
    assert from_qgc_plan(json.loads((tmp_path / "a.plan").read_text()))
    assert not (tmp_path / "b.plan").exists()
    note = (tmp_path / "b.txt").read_text()
    assert note.startswith("no AUTO mission for b: ") and "radius" in note
