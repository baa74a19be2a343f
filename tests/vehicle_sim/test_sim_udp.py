"""Integration tests over real loopback UDP with pymavlink's codec as the ground station."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest
from gcs_link import GcsLink

from utm_gcs.protocol import MissionDownloader, MissionItem, MissionUploader, TransferState, mavlink
from vehicle_sim import MAV_CMD_SIM_HOLD, SimRunner

pytestmark = pytest.mark.integration

GUIDED, AUTO, LOITER, RTL, LAND, BRAKE = 4, 3, 5, 6, 9, 17
ACCEPTED, DENIED, UNSUPPORTED, FAILED = 0, 2, 3, 4


async def _ready(gcs: GcsLink) -> None:
    await gcs.text("EKF3 IMU0 is using GPS", timeout=5.0)


async def _takeoff(gcs: GcsLink, alt_m: float = 10.0) -> None:
    await _ready(gcs)
    assert await gcs.command(176, 1, GUIDED) == ACCEPTED
    assert await gcs.command(400, 1) == ACCEPTED
    assert await gcs.command(22, 0, 0, 0, 0, 0, 0, alt_m) == ACCEPTED
    gcs.send(mavlink.MAVLink_request_data_stream_message(1, 1, 0, 10, 1))
    await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > (alt_m - 0.3) * 1000, 5)


async def _sim_seconds(fleet: SimRunner, seconds: float) -> None:
    """Until ``seconds`` of simulated time have passed (the simulator runs in this process)."""
    end = fleet.sim_time_s + seconds
    while fleet.sim_time_s < end:
        await asyncio.sleep(0.01)


def _in_window(msgs: list, t0_ms: float, t1_ms: float) -> list:
    return [m for m in msgs if t0_ms <= m.time_boot_ms < t1_ms]


async def test_heartbeat_boot_and_streams_off_until_requested(fleet: SimRunner, gcs: GcsLink) -> None:
    hb = await gcs.wait_type("HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.get_srcSystem(), hb.get_srcComponent()) == (
        2, 3, 81, 0, 1, 1)
    await _sim_seconds(fleet, 1.5)  # a simulated second and a half with no stream asked for
    assert len(gcs.of_type("HEARTBEAT")) >= 2
    assert not gcs.of_type("GLOBAL_POSITION_INT") and not gcs.of_type("ATTITUDE")
    gcs.send(mavlink.MAVLink_request_data_stream_message(1, 1, 6, 5, 1))  # POSITION at 5 Hz
    first = await gcs.wait_type("GLOBAL_POSITION_INT")
    t0 = first.time_boot_ms + 100  # counted in simulated time, by the messages' own clock
    await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms >= t0 + 2000, 10)
    got = _in_window(gcs.of_type("GLOBAL_POSITION_INT"), t0, t0 + 2000)
    assert len(got) == 10  # 5 Hz for 2 simulated seconds
    assert np.allclose(np.diff([m.time_boot_ms for m in got]), 200, atol=60)
    assert _in_window(gcs.of_type("LOCAL_POSITION_NED"), t0, t0 + 2000) and not gcs.of_type("ATTITUDE")
    # SET_MESSAGE_INTERVAL for ATTITUDE (30) at 2 Hz; -1 stops GLOBAL_POSITION_INT
    assert await gcs.command(511, 30, 500_000) == ACCEPTED
    assert await gcs.command(511, 33, -1) == ACCEPTED
    stopped_ms = 1000 * fleet.sim_time_s
    assert await gcs.command(511, 9999, 1000) == DENIED
    await gcs.wait_for(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms >= stopped_ms + 2000, 10)
    att = _in_window(gcs.of_type("ATTITUDE"), stopped_ms + 500, stopped_ms + 2000)
    assert len(att) == 3 and np.allclose(np.diff([m.time_boot_ms for m in att]), 500, atol=60)
    assert not _in_window(gcs.of_type("GLOBAL_POSITION_INT"), stopped_ms + 100, math.inf)


async def test_timesync_and_system_time_follow_simulated_time(fleet: SimRunner, gcs: GcsLink) -> None:
    await _ready(gcs)
    gcs.send(mavlink.MAVLink_timesync_message(0, 12345))
    reply = await gcs.wait_type("TIMESYNC", ts1=12345)
    assert abs(reply.tc1 / 1e9 - fleet.sim_time_s) < 1.0
    waiter = asyncio.ensure_future(gcs.wait_type("SYSTEM_TIME"))
    await asyncio.sleep(0)
    assert await gcs.command(512, 2) == ACCEPTED  # REQUEST_MESSAGE: the ACK comes first
    st = await waiter
    assert abs(st.time_boot_ms / 1000 - fleet.sim_time_s) < 1.0 and st.time_unix_usec > 1.7e15


async def test_arming_and_mode_rejections_use_arducopter_texts(fleet: SimRunner, gcs: GcsLink) -> None:
    # (what happens before the EKF is ready is tested deterministically in test_sim_pure.py)
    assert await gcs.command(176, 0, GUIDED) == DENIED  # base mode without CUSTOM_MODE_ENABLED
    assert await gcs.command(176, 1, 99) == FAILED
    await gcs.text("No such mode 99")
    await _ready(gcs)
    assert await gcs.command(176, 1, RTL) == ACCEPTED  # disarmed: any mode
    assert await gcs.command(400, 1) == FAILED
    await gcs.text("Arm: RTL mode not armable")
    assert await gcs.command(176, 1, AUTO) == ACCEPTED
    assert await gcs.command(400, 1) == FAILED
    await gcs.text("Arm: AUTO mode not armable")
    assert await gcs.command(400, 1, 2989) == ACCEPTED  # force arm skips the mode check
    assert await gcs.command(400, 0) == ACCEPTED
    assert await gcs.command(176, 1, GUIDED) == ACCEPTED
    assert await gcs.command(400, 1) == ACCEPTED
    home = await gcs.wait_type("HOME_POSITION", after=gcs.last_command_t)
    assert abs(home.latitude / 1e7 - fleet.sim.config.home[0]) < 1e-4
    assert await gcs.command(176, 1, AUTO) == FAILED  # armed, no mission
    assert await gcs.command(22, 0, 0, 0, 0, 0, 0, -5) == FAILED  # not above current altitude
    assert await gcs.command(9999) == UNSUPPORTED
    hb = await gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & 128)
    assert hb.base_mode == 209 and hb.custom_mode == GUIDED and hb.system_status == 3
    # DISARM_DELAY: 10 s on the ground without a takeoff
    await gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128, timeout=2.0)
    assert "Auto disarm" in gcs.texts()


async def test_parameters(fleet: SimRunner, gcs: GcsLink) -> None:
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"WPNAV_SPEED", -1))
    pv = await gcs.wait_type("PARAM_VALUE")
    assert (pv.param_id, pv.param_value, pv.param_type) == ("WPNAV_SPEED", 1000.0, 9)
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"RTL_ALT", -1))
    pv = await gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "RTL_ALT")
    assert (pv.param_value, pv.param_type) == (1500.0, 6)
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 500.0, 9))
    pv = await gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "WPNAV_SPEED")
    assert pv.param_value == 500.0 and pv.param_index == 65535
    sent = time.monotonic()
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_ACCEL", math.nan, 9))
    # ArduPilot answers rather than staying silent (libraries/GCS_MAVLink/GCS_Param.cpp): handle_param_set
    # sends PARAM_ERROR DOES_NOT_EXIST for an unknown name and VALUE_OUT_OF_RANGE for NaN/Inf;
    # param_io_timer + send_parameter_async_replies answer a PARAM_REQUEST_READ of an unknown name (or
    # index) with PARAM_ERROR DOES_NOT_EXIST carrying the name and the index as asked.
    errors = [await gcs.wait_type("PARAM_ERROR", after=sent, param_id=n) for n in ("NO_SUCH_PARAM", "WPNAV_ACCEL")]
    assert [e.error for e in errors] == [mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                                         mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE]
    assert (errors[0].target_system, errors[0].param_index) == (255, -1)
    sent = time.monotonic()
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"WP_SPD", -1))  # the 2026 name on a classic vehicle
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 9999))
    unknown = await gcs.wait_type("PARAM_ERROR", after=sent, param_id="WP_SPD")
    assert (unknown.error, unknown.param_index) == (mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, -1)
    by_index = await gcs.wait_type("PARAM_ERROR", after=sent, param_index=9999)
    assert (by_index.param_id, by_index.error) == ("", mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
    sent = time.monotonic()
    gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
    await gcs.text("ArduCopter V4")
    # counted from the request: on a busy machine the first values arrive while the text is awaited
    first = await gcs.wait_type("PARAM_VALUE", after=sent, param_index=0)
    await gcs.wait_type("PARAM_VALUE", after=sent, param_index=first.param_count - 1)
    names = {m.param_id for m in gcs.of_type("PARAM_VALUE")}
    assert {"WPNAV_SPEED", "GUID_TIMEOUT", "FS_GCS_ENABLE", "SYSID_MYGCS", "SR0_POSITION", "DISARM_DELAY"} <= names
    assert "NO_SUCH_PARAM" not in names
    assert fleet.sim.vehicle(1).params["WPNAV_ACCEL"] == 250.0


async def test_messages_for_another_sysid_are_ignored_and_shared_vehicle_two_answers(fleet: SimRunner) -> None:
    ep1, ep2 = fleet.endpoints
    link = await GcsLink.open(ep2.host, ep2.port)
    try:
        waiter = asyncio.ensure_future(link.wait_type("AUTOPILOT_VERSION"))
        await asyncio.sleep(0)
        assert await link.command(512, 148, target=2) == ACCEPTED
        av = await waiter
        assert av.get_srcSystem() == 2 and av.capabilities & 4 and av.flight_sw_version >> 24 == 4
        with pytest.raises(TimeoutError):
            await link.command(512, 148, target=1, timeout=0.5)
    finally:
        await link.close()


def _mission(home_lat: float, home_lon: float) -> list[MissionItem]:
    """Takeoff, then a 20-item flight plan: a zig-zag of waypoints with a DO_CHANGE_SPEED mid-way."""
    m_per_deg_lat = 111_320.0
    m_per_deg_lon = m_per_deg_lat * math.cos(math.radians(home_lat))
    at = lambda e, n, alt=15.0, **kw: MissionItem.at(  # noqa: E731
        16, home_lat + n / m_per_deg_lat, home_lon + e / m_per_deg_lon, alt, **kw)
    items = [MissionItem.at(16, home_lat, home_lon, 0.0), MissionItem(22, z=15.0)]
    corners = [(0, 60), (40, 100), (80, 100), (80, 160), (80, 220)]  # 45°, 45°, 90°, straight
    items += [at(e, n) for e, n in corners]
    items.append(MissionItem(178, param1=1, param2=4.0))  # DO_CHANGE_SPEED 4 m/s: runs when NAV item 5 completes
    items += [at(40, 220), at(0, 220, param1=1.0), at(0, 180), at(0, 140)]
    items += [at(-20, 140), at(-20, 120), at(-20, 100), at(-20, 80), at(-20, 60), at(-20, 40), at(-20, 20)]
    items.append(at(0, 20))
    items.append(MissionItem(21))  # LAND where it is
    assert len(items) == 21  # home slot + 20 items
    return items


@pytest.mark.slow
async def test_full_flight_20_item_mission_with_change_speed_limits_download_and_land(
    fleet: SimRunner, gcs: GcsLink
) -> None:
    await _takeoff(gcs, 15.0)
    home = fleet.sim.config.home
    items = _mission(home[0], home[1])
    up = MissionUploader(1, items)
    await gcs.run_machine(up)
    assert up.state is TransferState.DONE, up.error
    assert "Flight plan received" in gcs.texts()
    down = MissionDownloader(1)
    await gcs.run_machine(down)
    assert down.state is TransferState.DONE
    assert down.items[1:] == [it.normalised() for it in items[1:]]
    assert down.items[0].frame == 0 and abs(down.items[0].lat_deg - home[0]) < 1e-4

    t_start = time.monotonic()
    assert await gcs.command(176, 1, AUTO) == ACCEPTED
    await gcs.wait_type("MISSION_ITEM_REACHED", timeout=20.0, after=t_start, seq=19)
    reached = {m.seq for m in gcs.of_type("MISSION_ITEM_REACHED", since=t_start)}
    # the final LAND (20) gets no MISSION_ITEM_REACHED; waypoint 6 and the DO_CHANGE_SPEED (7) run as it
    # completes share ArduPilot's one queued reached index, so 6 arrives as 7
    assert reached >= set(range(1, 20)) - {6} and 6 not in reached
    await gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128, timeout=10.0)
    assert "Mission: 2 WP" in gcs.texts() and "Reached command #2" in gcs.texts()

    pos = [m for m in gcs.of_type("GLOBAL_POSITION_INT", since=t_start)]
    t = np.array([m.time_boot_ms for m in pos]) / 1000.0
    keep = np.concatenate([[True], np.diff(t) > 0])
    t = t[keep]
    v = np.array([[m.vx, m.vy] for m in pos])[keep] / 100.0
    speed = np.hypot(v[:, 0], v[:, 1])
    assert speed.max() <= 10.0 + 0.05  # WPNAV_SPEED 1000 cm/s
    assert speed.max() > 8.0  # it really cruised
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / np.diff(t)
    assert acc.max() <= 2 * 2.5 + 0.3  # WPNAV_ACCEL_C = 2 * WPNAV_ACCEL in corners
    # after the DO_CHANGE_SPEED (item 7, run as NAV item 6 completes) the speed stays at 4 m/s
    ll = np.array([[m.lat, m.lon] for m in pos])[keep] / 1e7
    # the change's simulated time: the last position report before its STATUSTEXT (log order, not
    # wall time, so a loaded machine cannot shift it); jerk-limited braking 10 -> 4 m/s takes about 5 s
    boot_at_change = 0.0
    for _, m in gcs.log:
        if m.get_type() == "GLOBAL_POSITION_INT":
            boot_at_change = m.time_boot_ms / 1000.0
        elif m.get_type() == "STATUSTEXT" and m.text == "Mission: 7 ChangeSpeed":
            break
    # (it now lands in the corner at 6, where the next leg is re-planned mid-acceleration: 0.1 m/s of overshoot)
    late = speed[t > boot_at_change + 6.0]
    assert late.max() <= 4.0 + 0.1 and late.max() > 3.5
    # corners: distance of the flown path to the 90° corner at (80 E, 100 N) is within WPNAV_RADIUS
    m_lat = 111_320.0
    m_lon = m_lat * math.cos(math.radians(home[0]))
    e = (ll[:, 1] - home[1]) * m_lon - 0.0
    n = (ll[:, 0] - home[0]) * m_lat
    for ce, cn in [(40, 100), (80, 100), (80, 220), (0, 220)]:
        assert np.min(np.hypot(e - ce, n - cn)) <= 2.0 + 0.2


async def test_guided_velocity_timeout_and_position_target(fleet: SimRunner, gcs: GcsLink) -> None:
    await _takeoff(gcs, 10.0)
    mask_vel = 0b110111000111  # 3527: velocity only
    gcs.send(
        mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, mask_vel, 0, 0, 0, 0, 3.0, 0, 0, 0, 0, 0, 0)
    )
    fast = await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.vy > 280, timeout=3.0)
    t_sent = fast.time_boot_ms / 1000.0
    stop = await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and abs(m.vy) < 10 and
                              m.time_boot_ms / 1000.0 > t_sent, timeout=5.0)
    elapsed = stop.time_boot_ms / 1000.0 - t_sent
    assert 3.0 <= elapsed <= 3.0 + 6.0  # GUID_TIMEOUT 3 s, then brakes
    # position target 30 m north of the EKF origin (LOCAL_NED), position-only mask 3576
    gcs.send(
        mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 3576, 30.0, 0, -12.0, 0, 0, 0, 0, 0, 0, 0, 0)
    )
    lp = await gcs.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED" and abs(m.x - 30.0) < 0.3
                            and abs(m.vx) < 0.1, timeout=8.0)
    assert abs(lp.z + 12.0) < 0.3
    # an invalid mask (yaw only) stops the vehicle; targets outside GUIDED are dropped silently
    # (BRAKE: LOITER with the throttle stick at minimum, no pilot, would sink and land meanwhile)
    assert await gcs.command(176, 1, BRAKE) == ACCEPTED
    gcs.send(
        mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, mask_vel, 0, 0, 0, 5.0, 0, 0, 0, 0, 0, 0, 0)
    )
    await _sim_seconds(fleet, 2.0)  # the dropped target would have reached 5 m/s well within this
    assert abs(fleet.sim.fleet.vel[0]).max() < 0.2
    # DO_REPOSITION only as COMMAND_INT
    assert await gcs.command(192, -1, 1, 0, 0, 0, 0, 10) == UNSUPPORTED
    lat, lon = int(fleet.sim.vehicle(1).lla[0] * 1e7), int(fleet.sim.vehicle(1).lla[1] * 1e7)
    assert await gcs.command_int(192, 6, -1, 0, 0, 0, lat + 1000, lon, 10.0) == DENIED  # BRAKE, no CHANGE_MODE bit
    assert await gcs.command_int(192, 6, -1, 1, 0, 0, lat + 1000, lon, 10.0) == ACCEPTED
    hb = await gcs.wait_type("HEARTBEAT", custom_mode=GUIDED)
    assert hb.base_mode == 217


async def test_rtl_and_land_then_disarm(fleet: SimRunner, gcs: GcsLink) -> None:
    await _takeoff(gcs, 5.0)
    assert await gcs.command(178, 1, 3.0) == ACCEPTED  # GUIDED accepts DO_CHANGE_SPEED
    assert await gcs.command(178, 1, 0.0) == DENIED
    assert await gcs.command(20) == ACCEPTED
    await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 14_500, timeout=5.0)
    assert await gcs.command(176, 1, LOITER) == ACCEPTED
    assert await gcs.command(178, 1, 3.0) == FAILED  # not accepted in LOITER
    assert await gcs.command(21) == ACCEPTED  # NAV_LAND -> LAND mode
    await gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128, timeout=10.0)
    descent = [m.vz for m in gcs.of_type("GLOBAL_POSITION_INT") if m.relative_alt < 8000 and m.vz > 0]
    assert max(descent) <= 150 + 5  # WPNAV_SPEED_DN above LAND_ALT_LOW, LAND_SPEED below
    low = [m.vz for m in gcs.of_type("GLOBAL_POSITION_INT") if 200 < m.relative_alt < 5000 and m.vz > 0]
    assert max(low) <= 50 + 5


async def test_gcs_failsafe_triggers_rtl_only_for_the_gcs_sysid(fleet: SimRunner, gcs: GcsLink) -> None:
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 1, 2))
    await gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "FS_GCS_ENABLE")
    await _takeoff(gcs, 10.0)
    other = await GcsLink.open(fleet.endpoints[0].host, fleet.endpoints[0].port, sysid=200)
    try:
        gcs.heartbeats = False  # only sysid 200 keeps beating: it does not count
        t0 = fleet.sim_time_s
        await gcs.text("GCS Failsafe", timeout=5.0)
        assert fleet.sim_time_s - t0 >= 5.0 - 1.5  # FS_GCS_TIMEOUT after the last heartbeat (1 Hz)
        hb = await gcs.wait_type("HEARTBEAT", custom_mode=RTL)
        assert hb.system_status == 5  # CRITICAL while the failsafe is active
        gcs.heartbeats = True
        await gcs.text("GCS Failsafe Cleared")
    finally:
        await other.close()


async def test_injected_hold_freezes_the_vehicle(fleet: SimRunner, gcs: GcsLink) -> None:
    await _takeoff(gcs, 10.0)
    gcs.send(
        mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 3576, 200.0, 0, -10.0, 0, 0, 0, 0, 0, 0, 0, 0)
    )
    await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.vx > 300, timeout=5.0)
    assert await gcs.command(MAV_CMD_SIM_HOLD, 5.0) == ACCEPTED
    t0 = fleet.sim_time_s
    p0 = fleet.sim.fleet.pos[0].copy()
    await _sim_seconds(fleet, 3.0)  # counted in simulated time: a busy machine slows the simulator
    assert np.allclose(fleet.sim.fleet.pos[0], p0)
    stuck = gcs.of_type("GLOBAL_POSITION_INT")[-1]
    assert stuck.vx == 0 and stuck.vy == 0
    await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.vx > 100, timeout=5.0)
    assert fleet.sim_time_s - t0 >= 5.0 - 1e-9  # simulated seconds summed in float steps
