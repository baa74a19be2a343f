"""Flight behaviour on the pure Simulation (no sockets): WPNAV limits, corners, AUTO/GUIDED details."""

from __future__ import annotations

import math

import numpy as np
import pytest

from utm_gcs.protocol import MavCodec, MissionItem, MissionUploader, mavlink
from vehicle_sim import SimConfig, Simulation, VehicleConfig

GCS = MavCodec(255, 190)
M_LAT = 111_320.0


def _send(sim: Simulation, msg: object) -> None:
    sim.deliver(0, GCS.decode(GCS.encode(msg)))


def _cmd(sim: Simulation, command: int, *p: float) -> None:
    _send(sim, mavlink.MAVLink_command_long_message(1, 1, command, 0, *(list(p) + [0.0] * (7 - len(p)))))


def _out(sim: Simulation) -> list[object]:
    return [m for _, d in sim.pop_datagrams() for m in GCS.decode(d)]


def _texts(msgs: list[object]) -> list[str]:
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]  # type: ignore[attr-defined]


def _flying(alt_m: float = 10.0, **kw: object) -> Simulation:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0), **kw))  # type: ignore[arg-type]
    sim.advance_to(1.5)
    _cmd(sim, 176, 1, 4)
    _cmd(sim, 400, 1)
    _cmd(sim, 22, 0, 0, 0, 0, 0, 0, alt_m)
    sim.advance_to(15.0)
    _out(sim)
    return sim


def _at(sim: Simulation, east_m: float, north_m: float, alt_m: float = 10.0, **kw: float) -> MissionItem:
    lat0, lon0, _ = sim.config.home
    m_lon = M_LAT * math.cos(math.radians(lat0))
    return MissionItem.at(16, lat0 + north_m / M_LAT, lon0 + east_m / m_lon, alt_m, **kw)


def _enu(sim: Simulation, item: MissionItem) -> np.ndarray:
    return sim.geo.to_enu(item.lat_deg, item.lon_deg, sim.config.home[2] + item.z)


def _fly(sim: Simulation, seconds: float) -> np.ndarray:
    """Rows of (t, e, n, u, ve, vn, vu, ae, an) sampled every step."""
    rows = []
    end = sim.time_s + seconds
    while sim.time_s < end:
        sim.advance_to(sim.time_s + sim.config.physics_dt_s)
        f = sim.fleet
        rows.append([sim.time_s, *f.pos[0], *f.vel[0], *f.acc[0, :2]])
    return np.array(rows)


def _run_mission(sim: Simulation, items: list[MissionItem], seconds: float) -> tuple[np.ndarray, list[object]]:
    sim.vehicle(1).mission.items = list(items)
    _cmd(sim, 176, 1, 3)
    track = _fly(sim, seconds)
    return track, _out(sim)


@pytest.mark.parametrize("turn_deg", [30, 60, 90, 135])
@pytest.mark.parametrize("radius_cm", [200, 500])
def test_corner_is_cut_by_at_most_wpnav_radius(turn_deg: int, radius_cm: int) -> None:
    sim = _flying()
    sim.vehicle(1).params.set_exposed("WPNAV_RADIUS", radius_cm)
    start = sim.fleet.pos[0, :2].copy()
    corner = start + np.array([0.0, 80.0])
    heading = math.radians(turn_deg)  # measured from north, clockwise
    end = corner + 80.0 * np.array([math.sin(heading), math.cos(heading)])
    items = [_at(sim, *corner), _at(sim, *end)]
    track, msgs = _run_mission(sim, items, 60.0)
    dist = np.hypot(track[:, 1] - corner[0], track[:, 2] - corner[1])
    assert dist.min() <= radius_cm / 100.0 + 0.05
    speed = np.hypot(track[:, 4], track[:, 5])
    at_corner = speed[np.argmin(dist)]
    assert at_corner < 10.0  # a turn costs speed...
    assert at_corner > 0.1  # ...but a pass-through waypoint is not a stop
    assert speed.max() <= 10.0 + 1e-6
    assert np.hypot(track[:, 7], track[:, 8]).max() <= 2 * 2.5 + 0.05  # WPNAV_ACCEL_C = 0 -> 2 * ACCEL
    assert [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"] == [1, 2]


def test_straight_legs_respect_speed_accel_and_stop_at_the_last_waypoint() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    item = _at(sim, start[0], start[1] + 150.0)
    track, msgs = _run_mission(sim, [item], 40.0)
    speed = np.hypot(track[:, 4], track[:, 5])
    acc = np.hypot(track[:, 7], track[:, 8])
    assert 9.9 < speed.max() <= 10.0 + 1e-6 and acc.max() <= 2.5 + 1e-6
    jerk = np.abs(np.diff(acc)) / sim.config.physics_dt_s
    assert np.percentile(jerk, 99) <= 1.0 + 0.1  # WPNAV_JERK, up to the bang-bang chatter at the boundary
    assert np.linalg.norm(track[-1, 1:4] - _enu(sim, item)) < 0.05 and speed[-1] < 0.01
    assert "Mission complete" in _texts(msgs) and sim.vehicle(1).mode.name == "AUTO"  # holds in AUTO


def test_waypoint_delay_counts_whole_seconds_from_arrival() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    items = [_at(sim, start[0], start[1] + 30.0, param1=3.7), _at(sim, start[0] + 30, start[1] + 30.0)]
    track, msgs = _run_mission(sim, items, 40.0)
    speed = np.hypot(track[:, 4], track[:, 5])
    wp = _enu(sim, items[0])
    stopped = track[(speed < 0.1) & (np.hypot(track[:, 1] - wp[0], track[:, 2] - wp[1]) < 0.1), 0]
    assert 3.0 <= stopped.max() - stopped.min() < 3.7  # int(3.7) = 3 s after arrival


def test_do_change_speed_has_no_effect_on_a_braking_leg_and_blends_otherwise() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    sim.vehicle(1).mission.items = [_at(sim, start[0], start[1] + 200.0)]
    _cmd(sim, 176, 1, 3)
    _fly(sim, 12.0)
    _cmd(sim, 178, 1, 5.0)  # cruising: blends down to 5 m/s with the accel limit
    track = _fly(sim, 6.0)
    speed = np.hypot(track[:, 4], track[:, 5])
    assert abs(speed[-1] - 5.0) < 0.05 and np.hypot(track[:, 7], track[:, 8]).max() <= 2.5 + 1e-6
    while sim.fleet.leg_remaining_m(0) > 4.0:
        sim.advance_to(sim.time_s + 0.05)
    assert sim.fleet.braking(0)
    _cmd(sim, 178, 1, 9.0)  # braking into the last waypoint: ignored until the next leg
    track = _fly(sim, 10.0)
    assert np.hypot(track[:, 4], track[:, 5]).max() <= 5.0 + 1e-6
    assert sim.vehicle(1).auto.speed_override[0] == 9.0


def test_upload_while_flying_restarts_the_current_command() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    items = [_at(sim, start[0], start[1] + 100.0), _at(sim, start[0] + 50, start[1] + 100.0)]
    _run_mission(sim, items, 4.0)
    up = MissionUploader(1, [MissionItem(16)] + [_at(sim, start[0] - 50, start[1])])
    up.start(0.0)
    seen: list[object] = []
    for _ in range(10):
        for msg in up.pop_outgoing():
            _send(sim, msg)
        sim.advance_to(sim.time_s + 0.05)
        for msg in _out(sim):
            seen.append(msg)
            up.receive(msg, 0.0)
    assert up.error is None and up.finished
    assert "Auto mission changed, restarted command" in _texts(seen)
    track = _fly(sim, 30.0)
    assert abs(track[-1, 1] - (start[0] - 50)) < 0.2  # now flying the new item 1


def test_mission_set_current_jumps_in_auto_and_echoes_mission_current() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    items = [_at(sim, start[0], start[1] + 100.0), _at(sim, start[0] + 40, start[1]), _at(sim, start[0] - 40, start[1])]
    _run_mission(sim, items, 2.0)
    _send(sim, mavlink.MAVLink_mission_set_current_message(1, 1, 3))
    sim.advance_to(sim.time_s + 0.05)
    current = [m for m in _out(sim) if m.get_type() == "MISSION_CURRENT"]
    assert current and current[0].seq == 3 and current[0].mission_mode == 1
    track = _fly(sim, 40.0)
    assert abs(track[-1, 1] - (start[0] - 40)) < 0.2 and abs(track[-1, 2] - start[1]) < 0.2
    _cmd(sim, 224, 7)  # DO_SET_MISSION_CURRENT beyond the end
    assert [m.result for m in _out(sim) if m.get_type() == "COMMAND_ACK"] == [2]


def test_guided_pos_vel_target_settles_on_the_carried_forward_point() -> None:
    sim = _flying()
    p0 = sim.fleet.pos[0].copy()
    origin = sim.vehicle(1).origin_enu
    north = p0[1] - origin[1]
    mask = 0b110111000000  # position + velocity
    _send(sim, mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, mask, north, p0[0] - origin[0], -(p0[2] - origin[2]), 2.0, 0, 0, 0, 0, 0, 0, 0))
    track = _fly(sim, 20.0)
    assert abs(track[-1, 2] - (p0[1] + 2.0 * 3.0)) < 0.5  # GUID_TIMEOUT 3 s at 2 m/s
    assert np.hypot(track[-1, 4], track[-1, 5]) < 0.01


@pytest.mark.parametrize("frame", [8, 9])
def test_guided_body_frame_targets_turn_with_the_heading(frame: int) -> None:
    """BODY_NED (8) and BODY_OFFSET_NED (9) targets are forward/right/down of the vehicle: with the
    vehicle facing east, 12 m forward and 5 m right is 12 m east and 5 m south of where it is; a
    forward velocity of 2 m/s flies east."""
    sim = _flying()
    f = sim.fleet
    f.yaw_rad[0] = math.pi / 2  # facing east (ArduPilot's yaw: clockwise from north)
    p0 = f.pos[0].copy()
    _send(sim, mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, 0b110111111000, 12.0, 5.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0))
    _fly(sim, 25.0)
    assert np.allclose(f.pos[0], p0 + [12.0, -5.0, 0.0], atol=0.3)
    f.yaw_rad[0] = math.pi / 2
    _send(sim, mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, 0b110111000111, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0))
    track = _fly(sim, 2.5)
    assert track[-1, 4] == pytest.approx(2.0, abs=0.05) and abs(track[-1, 5]) < 0.05  # east, not north


def test_gcs_failsafe_on_the_ground_disarms_and_only_counts_the_gcs_sysid() -> None:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0)))
    v = sim.vehicle(1)
    v.params.set_exposed("FS_GCS_ENABLE", 1)
    v.params.set_exposed("DISARM_DELAY", 0)
    sim.advance_to(1.5)
    _send(sim, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    _cmd(sim, 176, 1, 4)
    _cmd(sim, 400, 1)
    other = MavCodec(42, 190)
    for _ in range(100):
        sim.deliver(0, other.decode(other.encode(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))))
        sim.advance_to(sim.time_s + 0.1)
    assert not v.armed and "GCS Failsafe - Disarming" in _texts(_out(sim))


def test_gcs_failsafe_keeps_pilot_modes_and_lands_with_a_pause() -> None:
    sim = _flying()
    v = sim.vehicle(1)
    v.params.set_exposed("FS_GCS_ENABLE", 5)  # LAND
    _send(sim, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    _cmd(sim, 176, 1, 5)  # LOITER: a pilot-controlled mode, FS_OPTIONS bit 4 (default 16) keeps it
    _fly(sim, 6.0)
    assert v.mode.name == "LOITER" and "GCS Failsafe - Continuing Pilot Control" in _texts(_out(sim))
    sim2 = _flying()
    v2 = sim2.vehicle(1)
    v2.params.set_exposed("FS_GCS_ENABLE", 5)
    _send(sim2, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    _fly(sim2, 5.5)  # GUIDED: an autopilot mode -> LAND, holding 4 s before descending
    assert v2.mode.name == "LAND" and "GCS Failsafe" in _texts(_out(sim2))
    hold = _fly(sim2, 3.4)
    assert np.abs(hold[:, 6]).max() < 0.05  # still holding altitude inside the 4 s pause
    descend = _fly(sim2, 3.0)
    assert descend[:, 6].min() < -0.5


def test_set_mode_message_changes_mode_without_an_ack() -> None:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0)))
    sim.advance_to(1.5)
    _send(sim, mavlink.MAVLink_set_mode_message(1, 1, 5))
    sim.advance_to(1.6)
    msgs = _out(sim)
    assert sim.vehicle(1).mode.name == "LOITER" and not [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert [m.custom_mode for m in msgs if m.get_type() == "HEARTBEAT"][-1] == 5


def test_wind_and_noise_make_tracking_imperfect_but_bounded() -> None:
    sim = _flying(wind_m_s=5.0, wind_from_deg=90.0, gust_m_s=1.0, noise_m_s2=0.1, seed=3)
    start = sim.fleet.pos[0, :2].copy()
    track, _ = _run_mission(sim, [_at(sim, start[0], start[1] + 150.0)], 40.0)
    cross = np.abs(track[:, 1] - start[0])
    assert 0.01 < cross.max() < 2.0
    again = _flying(wind_m_s=5.0, wind_from_deg=90.0, gust_m_s=1.0, noise_m_s2=0.1, seed=3)
    assert np.allclose(again.fleet.pos, _flying(wind_m_s=5.0, wind_from_deg=90.0, gust_m_s=1.0,
                                                noise_m_s2=0.1, seed=3).fleet.pos)  # seeded


def test_collinear_pass_through_waypoints_lose_no_speed() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    items = [_at(sim, start[0], start[1] + n) for n in (60.0, 120.0, 180.0)]
    track, msgs = _run_mission(sim, items, 40.0)
    speed = np.hypot(track[:, 4], track[:, 5])
    cruise = (track[:, 2] > start[1] + 45) & (track[:, 2] < start[1] + 140)  # waypoints at 60 and 120
    assert speed[cruise].min() > 9.9 and np.all(np.diff(speed[cruise]) >= -1e-9)  # no dip at all
    assert [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"] == [1, 2, 3]
    assert np.linalg.norm(track[-1, 1:4] - _enu(sim, items[-1])) < 0.06


def test_battery_failsafe_rtl_and_critical_status() -> None:
    sim = _flying()
    v = sim.vehicle(1)
    v.params.set_exposed("BATT_CAPACITY", 100)  # mAh: runs low within a minute at 15 A
    v.params.set_exposed("BATT_FS_LOW_ACT", 2)
    _fly(sim, 40.0)
    msgs = _out(sim)
    assert any(t.startswith("Battery 1 is low") for t in _texts(msgs))
    assert v.mode.name == "RTL"
    assert [m.system_status for m in msgs if m.get_type() == "HEARTBEAT"][-1] == 5


def test_failsafe_checks_run_at_arducopters_scheduler_rates() -> None:
    """ArduCopter reads its battery at 10 Hz (update_batt_compass) and checks the GCS failsafe at 3 Hz
    (three_hz_loop); vehicle-sim steps at 20 Hz and runs each check at its own rate: the consumed
    charge changes every other step, and the GCS failsafe comes within one 1/3 s period after
    FS_GCS_TIMEOUT, its delay past the timeout depending on where the check's beat falls."""
    sim = _flying()
    v = sim.vehicle(1)
    consumed = []
    for _ in range(40):
        sim.advance_to(sim.time_s + 0.05)
        consumed.append(v.failsafes.battery.consumed_mah)
    changes = int(np.count_nonzero(np.diff(consumed)))
    assert changes in (19, 20)  # 10 Hz of 20 Hz steps
    assert v.failsafes.battery.consumed_mah == pytest.approx(consumed[0] + 15.0 * 1.95 / 3.6, rel=0.06)  # 15 A
    delays = set()
    for quiet_from in (0.0, 0.1, 0.2):
        sim = _flying()
        v = sim.vehicle(1)
        v.params.set_exposed("FS_GCS_ENABLE", 1)
        sim.advance_to(sim.time_s + quiet_from)
        _send(sim, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # the last one
        last = sim.time_s
        while not v.failsafes.gcs_active:
            sim.advance_to(sim.time_s + 0.05)
            assert sim.time_s - last < 5.0 + 1 / 3 + 0.051
        assert sim.time_s - last > 5.0
        delays.add(round(sim.time_s - last - 5.0, 2))
    assert len(delays) > 1  # the check's beat, not the step, decides when


def test_periodic_tasks_keep_their_beat_over_hours_of_simulated_time() -> None:
    """Due times summed unrounded drift by 1e-9 s in about 5,000 simulated seconds of 0.1 s periods,
    and a 10 Hz stream then misses a 20 Hz physics step (a 0.15 s gap, then 0.05 s). Kept on the
    simulated clock's nanosecond grid, a 10 Hz stream, a 3 Hz task and a 1 Hz stream keep their beat
    over 8 simulated hours."""
    from vehicle_sim.schedule import next_due
    from vehicle_sim.telemetry import Streams

    streams = Streams()
    streams.set_interval(33, 0.1, 0.0)
    streams.set_interval(2, 1.0, 0.0)
    sent: dict[int, list[float]] = {33: [], 2: []}
    task_due, task_runs = 0.0, []
    for k in range(8 * 3600 * 20):
        now = round(k * 0.05, 9)  # as Simulation.advance_to keeps it
        for msg_id in streams.due(now):
            sent[msg_id].append(now)
        if now >= task_due:
            task_due = next_due(task_due, now, 1 / 3)
            task_runs.append(now)
    assert set(np.round(np.diff(sent[33]), 6)) == {0.1}
    assert set(np.round(np.diff(sent[2]), 6)) == {1.0}
    assert set(np.round(np.diff(task_runs), 6)) <= {0.3, 0.35}  # 1/3 s on a 0.05 s step
    assert len(task_runs) == pytest.approx(3 * 8 * 3600, abs=2)


def test_mission_start_while_disarmed_does_not_fly_and_set_current_moves_the_resume_point() -> None:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0)))
    sim.advance_to(1.5)
    v = sim.vehicle(1)
    v.mission.items = [MissionItem(22, z=10.0), _at(sim, 0, 40), _at(sim, 40, 40)]
    _cmd(sim, 300)
    sim.advance_to(4.0)
    assert v.mode.name == "AUTO" and not v.armed and sim.fleet.pos[0, 2] == 0.0
    # fly it from GUIDED, let it complete, then move the resume point: nothing restarts by itself
    sim2 = _flying()
    v2 = sim2.vehicle(1)
    start = sim2.fleet.pos[0, :2].copy()
    items = [_at(sim2, start[0], start[1] + 20), _at(sim2, start[0] + 20, start[1] + 20)]
    _run_mission(sim2, items, 30.0)
    assert v2.auto.state_code() == 5
    _send(sim2, mavlink.MAVLink_mission_set_current_message(1, 1, 1))
    track = _fly(sim2, 5.0)
    assert np.hypot(track[:, 4], track[:, 5]).max() < 0.01 and v2.auto.state_code() == 2
    _cmd(sim2, 224, 1, 1)  # DO_SET_MISSION_CURRENT with reset-and-resume
    track = _fly(sim2, 30.0)
    assert np.linalg.norm(track[-1, 1:3] - _enu(sim2, items[1])[:2]) < 0.06
    assert np.hypot(track[:, 4], track[:, 5]).max() > 1.0


def test_guided_arm_then_auto_waits_for_mission_start() -> None:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0)))
    sim.advance_to(1.5)
    v = sim.vehicle(1)
    v.mission.items = [MissionItem(22, z=10.0), _at(sim, 0, 40)]
    _cmd(sim, 176, 1, 4)
    _cmd(sim, 400, 1)
    _cmd(sim, 176, 1, 3)
    sim.advance_to(4.0)
    assert v.mode.name == "AUTO" and v.armed and sim.fleet.pos[0, 2] == 0.0
    _cmd(sim, 300)
    sim.advance_to(12.0)
    assert sim.fleet.pos[0, 2] > 5.0


def test_do_jump_repeats_and_land_at_a_location_disarms_without_item_reached() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    spot = _at(sim, start[0] + 20, start[1])
    land_item = MissionItem(21, x=spot.x, y=spot.y)  # LAND there, alt 0: fly over at the current altitude
    items = [_at(sim, start[0], start[1] + 20), _at(sim, start[0] + 20, start[1] + 20),
             MissionItem(177, param1=1, param2=1), land_item]
    track, msgs = _run_mission(sim, items, 90.0)
    assert [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"] == [1, 2, 1, 2]
    assert not sim.vehicle(1).armed and track[-1, 3] < 0.05
    assert np.linalg.norm(track[-1, 1:3] - _enu(sim, land_item)[:2]) < 0.1
    descent = track[track[:, 3] < 9.0, 6]
    assert descent.min() >= -1.5 - 1e-6  # WPNAV_SPEED_DN above LAND_ALT_LOW, LAND_SPEED below


def test_circle_fence_breach_triggers_rtl() -> None:
    sim = _flying()
    v = sim.vehicle(1)
    v.params.set_exposed("FENCE_ENABLE", 1)
    v.params.set_exposed("FENCE_RADIUS", 40)
    start = sim.fleet.pos[0, :2].copy()
    track, msgs = _run_mission(sim, [_at(sim, start[0], start[1] + 80)], 12.0)
    assert "Circle fence breached" in _texts(msgs) and v.mode.name == "RTL"
    back = _fly(sim, 60.0)
    dist = np.hypot(*(back[:, 1:3] - v.home_enu[:2]).T)
    assert dist.max() < 40.0 + 25.0  # breached at 40 m, braked at WPNAV_ACCEL, came back
    assert dist[-1] < 0.1 and "Fence breach cleared" in _texts(_out(sim))


def test_fence_names_follow_ac_fence() -> None:
    from vehicle_sim.failsafe import fence_names
    assert fence_names(1) == "Max Alt fence" and fence_names(3) == "Max Alt and Circle fences"


def test_live_wpnav_speed_change_applies_in_auto_unless_a_speed_override_is_active() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    sim.vehicle(1).mission.items = [_at(sim, start[0], start[1] + 300.0)]
    _cmd(sim, 176, 1, 3)
    _fly(sim, 10.0)
    _send(sim, mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 600.0, 9))
    track = _fly(sim, 6.0)
    assert abs(np.hypot(track[-1, 4], track[-1, 5]) - 6.0) < 0.05
    _cmd(sim, 178, 1, 4.0)
    _fly(sim, 6.0)
    _send(sim, mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 900.0, 9))
    track = _fly(sim, 5.0)
    assert abs(np.hypot(track[-1, 4], track[-1, 5]) - 4.0) < 0.05  # the override wins


def test_fly_to_here_mission_item_in_guided_is_acked_and_flown() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    target = _at(sim, start[0] + 30, start[1], 12.0)
    _send(sim, target.to_item_int(1, 1, 0, current=2))
    sim.advance_to(sim.time_s + 0.05)
    acks = [m.type for m in _out(sim) if m.get_type() == "MISSION_ACK"]
    track = _fly(sim, 20.0)
    assert acks == [0] and np.linalg.norm(track[-1, 1:4] - _enu(sim, target) - [0, 0, 0]) < 0.1
    _cmd(sim, 176, 1, 5)
    _send(sim, target.to_item_int(1, 1, 0, current=2))
    sim.advance_to(sim.time_s + 0.05)
    assert [m.type for m in _out(sim) if m.get_type() == "MISSION_ACK"] == [1]  # only in GUIDED


def test_spline_waypoints_fly_a_smooth_curve_within_the_limits() -> None:
    sim = _flying()
    start = sim.fleet.pos[0, :2].copy()
    spline = lambda e, n: MissionItem(82, x=_at(sim, e, n).x, y=_at(sim, e, n).y, z=10.0)  # noqa: E731
    items = [
        spline(start[0], start[1] + 60),
        spline(start[0] + 60, start[1] + 60),
        spline(start[0] + 60, start[1] + 120),
    ]
    track, msgs = _run_mission(sim, items, 80.0)
    assert [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"] == [1, 2, 3]
    speed = np.hypot(track[:, 4], track[:, 5])
    assert speed.max() <= 10.0 + 1e-6
    assert np.hypot(track[:, 7], track[:, 8]).max() <= 2 * 2.5 + 0.05
    for item in items:
        wp = _enu(sim, item)
        assert np.hypot(track[:, 1] - wp[0], track[:, 2] - wp[1]).min() <= 2.0 + 0.05
    # a curve, not the straight legs: halfway between waypoints 1 and 2 the path bulges off the chord
    mid = (track[:, 1] > start[0] + 25) & (track[:, 1] < start[0] + 35)
    assert np.abs(track[mid, 2] - (start[1] + 60)).max() > 1.0
    assert np.linalg.norm(track[-1, 1:3] - _enu(sim, items[-1])[:2]) < 0.06 and speed[-1] < 0.01


def _speed_item(speed_m_s: float) -> MissionItem:
    return MissionItem(178, frame=2, param1=1.0, param2=speed_m_s, param3=-1.0)


@pytest.mark.parametrize("offset_m", [0.0, 0.3])
def test_auto_resumed_at_a_waypoint_flies_the_next_leg_at_wpnav_speed_unless_a_speed_item_runs_first(
        offset_m: float) -> None:
    """Issue 19 item 1, as ArduCopter does it: entering AUTO clears the speed override (ModeAuto::init:
    wp_and_spline_init, desired_speed_override = {0, 0, 0}); a mission made current at waypoint 0 skips the
    DO_CHANGE_SPEED before it, and the one after it runs when waypoint 0 completes, once leg 0's S-curve has
    started at WPNAV_SPEED, and SCurve::set_speed_max cannot pull a short leg's peak back (SITL: 7 m/s
    instead of 2). Made current at the speed item, AP_Mission::resume runs it before waypoint 0 starts
    (``set_current_cmd(_do_cmd.index)``). ``offset_m``: how far from waypoint 0 the vehicle hovers
    (within the executor's FlightOptions.position_tolerance_m, 1 m)."""
    peaks = {}
    for current in (3, 2):  # waypoint 0; the speed item before it
        sim = _flying()
        here = sim.fleet.pos[0, :2].copy()
        wp0 = here + np.array([offset_m, 0.0])
        items = [MissionItem(22, frame=6, z=10.0), _speed_item(2.0), _at(sim, *wp0), _speed_item(2.0),
                 _at(sim, wp0[0], wp0[1] + 40.0), _at(sim, wp0[0] + 40.0, wp0[1] + 40.0), MissionItem(21, frame=6)]
        v = sim.vehicle(1)
        v.mission.items = items
        _cmd(sim, 224, current, 0)
        assert v.auto.nav_seq == 3  # a DO item made current: MISSION_CURRENT shows the NAV item after it
        _cmd(sim, 176, 1, 3)
        track = _fly(sim, 25.0)  # leg 0 (40 m) at 2 m/s takes 20 s
        msgs = _out(sim)
        assert [m.result for m in msgs if m.get_type() == "COMMAND_ACK"] == [0, 0]
        reached = [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"]
        first = [4] if current == 3 else [2, 4]
        assert reached[:len(first)] == first and v.auto.speed_override[0] == 2.0
        peaks[current] = float(np.hypot(track[:, 4], track[:, 5]).max())
    assert peaks[3] > 5.0  # WPNAV_SPEED's S-curve: it can only be cut to A^2/J = 6.25 m/s on a 40 m leg
    assert peaks[2] <= 2.0 + 1e-6


def test_a_lower_speed_in_the_acceleration_of_a_long_leg_slows_it_after_the_acceleration() -> None:
    """SCurve::set_speed_max on a leg with room for a speed-change phase (cruise > 12 jerk times): the
    acceleration finishes at the speed it can no longer give up, then the leg slows to the new speed."""
    sim = _flying()
    here = sim.fleet.pos[0, :2].copy()
    sim.vehicle(1).mission.items = [_at(sim, here[0], here[1] + 300.0)]
    _cmd(sim, 176, 1, 3)
    _fly(sim, 1.0)
    _cmd(sim, 178, 1, 3.0)  # accelerating from the hover towards 10 m/s
    track = _fly(sim, 20.0)
    speed = np.hypot(track[:, 4], track[:, 5])
    assert 5.5 < speed.max() < 6.5  # the jerk-up phase still ends at A^2/J = 6.25 m/s
    assert abs(speed[-1] - 3.0) < 0.05


def test_loiter_and_alt_hold_without_a_pilot_descend_and_land_as_on_sitl() -> None:
    """Issue 19 item 2: with RC input present and the throttle stick at its minimum (SITL's RC3 = 1000 us
    below RC3_MIN, a vehicle with nobody at the sticks), Copter::get_pilot_desired_climb_rate gives
    -PILOT_SPEED_DN (0: PILOT_SPEED_UP, 2.5 m/s); the vehicle lands where it is and disarms after
    DISARM_DELAY. A pilot's mid-stick (RC_CHANNELS_OVERRIDE from the GCS) holds the altitude."""
    for mode in (5, 2):  # LOITER, ALT_HOLD
        sim = _flying(alt_m=30.0)
        _fly(sim, 10.0)  # the climb to 30 m ends
        v = sim.vehicle(1)
        here = sim.fleet.pos[0].copy()
        _cmd(sim, 176, 1, mode)
        track = _fly(sim, 6.0)
        assert track[-1, 3] < here[2] - 10.0 and abs(track[-1, 6] + 2.5) < 0.05  # sinking at 2.5 m/s
        _fly(sim, 12.0)
        assert v.land_complete and v.armed and v.mode.value == mode and sim.fleet.pos[0, 2] < 0.05
        assert np.hypot(*(sim.fleet.pos[0, :2] - here[:2])) < 0.5  # where it was
        _fly(sim, 10.5)
        assert not v.armed and "Auto disarm" in _texts(_out(sim))
    sim = _flying(alt_m=30.0)
    _fly(sim, 10.0)  # the climb to 30 m ends
    _cmd(sim, 176, 1, 5)
    alt = []
    for _ in range(10):  # a pilot at mid-stick, the override refreshed within RC_OVERRIDE_TIME (3 s)
        _send(sim, mavlink.MAVLink_rc_channels_override_message(1, 1, 1500, 1500, 1500, 1500, 0, 0, 0, 0))
        alt.append(_fly(sim, 1.0)[:, 3])
    assert np.ptp(np.concatenate(alt)) < 0.2
    _fly(sim, 4.0)  # the override times out: back to the minimum stick
    assert sim.fleet.vel[0, 2] < -2.0
