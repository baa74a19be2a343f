"""VehicleSession against the simulator over real loopback UDP: the operations a ground station needs."""

from __future__ import annotations

import asyncio
import math
import socket

import pytest

from utm_gcs.io.connection import IoTimeout, MavlinkConnection
from utm_gcs.io.session import MavRouter, NoHeartbeat, VehicleLost
from utm_gcs.protocol import CommandDenied, CommandFailed, MavCodec, MissionInvalidParam, MissionItem, mavlink
from vehicle_sim import SimConfig, SimRunner, VehicleConfig

pytestmark = pytest.mark.integration

HOME = (-35.363261, 149.165230, 584.0)


def _fleet(count: int = 1, boot_s: float = 1.0) -> SimRunner:
    return SimRunner(SimConfig(count=count, home=HOME, vehicle=VehicleConfig(boot_s=boot_s)), speedup=20,
                     udp=("127.0.0.1", 0), shared=True)


async def _ekf_ready(v) -> None:
    """Until the vehicle reports a position (ArduPilot sends 0, 0 before its EKF has an origin)."""
    await v.request_streams(10)
    async for p in v.positions(timeout=10.0):
        if (p.lat_deg, p.lon_deg) != (0.0, 0.0):
            return


async def test_arm_takeoff_guided_target_and_telemetry() -> None:
    async with _fleet() as sim, MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
            MavRouter(conn) as router, router.session(1) as v:
        assert v.mode == "STABILIZE" and not v.armed
        await v.request_streams(10)
        assert await v.param_get("WPNAV_SPEED") == 1000.0
        assert await v.param_set("WPNAV_SPEED", 800) == 800.0
        await _ekf_ready(v)
        await v.set_mode("GUIDED")
        await v.arm()
        assert v.armed
        await v.takeoff(10.0, timeout=20)
        assert v.position is not None and v.position.relative_alt_m >= 9.5
        # fly 30 m north with a position target and watch the telemetry stream
        lat, lon = v.position.lat_deg + 30 / 111_132.0, v.position.lon_deg
        v.send_position_target(lat, lon, 10.0, use_velocity=False)
        speeds = []
        async for p in v.positions(timeout=2.0):
            speeds.append(math.hypot(p.vn_m_s, p.ve_m_s))
            if abs(p.lat_deg - lat) * 111_132.0 < 1.0:
                break
        assert max(speeds) <= 8.0 + 0.3  # WPNAV_SPEED as we set it (8 m/s)
        await v.land()
        assert v.mode == "LAND"


async def test_refusals_carry_the_vehicles_reason() -> None:
    async with _fleet(boot_s=1000.0) as sim, MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
            MavRouter(conn) as router, router.session(1) as v:
        await v.set_mode("GUIDED")  # while disarmed ArduCopter takes any mode (checks are skipped)
        with pytest.raises((CommandFailed, CommandDenied), match=r"MAV_CMD_COMPONENT_ARM_DISARM: COMMAND_ACK \w+ "
                                                                 r"\(.*Need Position Estimate"):
            await v.arm()
        with pytest.raises(ValueError, match="unknown ArduCopter mode 'WARP'"):
            await v.set_mode("WARP")
    async with _fleet() as sim, MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
            MavRouter(conn) as router, router.session(1) as v:
        await _ekf_ready(v)
        await v.set_mode("LAND")
        with pytest.raises((CommandFailed, CommandDenied), match="LAND mode not armable"):
            await v.arm()
        assert not v.armed


async def test_mission_round_trip_and_rejection() -> None:
    async with _fleet() as sim, MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
            MavRouter(conn) as router, router.session(1) as v:
        lat, lon, _ = HOME
        items = [MissionItem.at(16, lat, lon, 0.0, frame=0), MissionItem.at(22, lat, lon, 10.0, frame=6)]
        items += [MissionItem.at(16, lat + k * 1e-4, lon, 10.0, frame=6) for k in range(1, 19)]
        items.append(MissionItem(21, frame=6))
        await v.upload_mission(items)
        back = await v.download_mission()
        assert len(back) == len(items) == 21
        assert [(b.command, b.x, b.y, b.z) for b in back[1:]] == [(a.command, a.x, a.y, a.z) for a in items[1:]]
        bad = items[:2] + [MissionItem(16, frame=6, x=95 * 10**7, y=0, z=10.0)]
        with pytest.raises(MissionInvalidParam):
            await v.upload_mission(bad)


async def test_no_heartbeat_and_link_loss() -> None:
    sim = _fleet()
    await sim.__aenter__()
    try:
        async with MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
                MavRouter(conn, link_timeout_s=1.0) as router:
            with pytest.raises(NoHeartbeat, match="system 7: no HEARTBEAT within 0.5 s"):
                async with router.session(7, heartbeat_timeout_s=0.5):
                    pass
            async with router.session(1) as v:
                await v.request_streams(10)
                await sim.__aexit__(None, None, None)  # the vehicle stops talking
                with pytest.raises((VehicleLost, IoTimeout)):
                    async for _ in v.positions(timeout=3.0):
                        pass
                assert v.lost
    finally:
        await sim.__aexit__(None, None, None)


async def test_one_router_many_vehicles() -> None:
    async with _fleet(count=3) as sim, MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
            MavRouter(conn) as router:
        conn.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        assert await router.wait_systems(3, timeout=5) == [1, 2, 3]
        async with router.session(1) as a, router.session(3) as c:
            await asyncio.gather(a.param_set("WPNAV_SPEED", 600), c.param_set("WPNAV_SPEED", 700))
            assert await a.param_get("WPNAV_SPEED") == 600.0 and await c.param_get("WPNAV_SPEED") == 700.0


async def test_a_judgement_in_vehicle_seconds_waits_for_a_vehicle_whose_clock_slowed_down() -> None:
    """A simulator paced down by a busy machine after the router measured its rate: wall_s converts
    at the old rate (3 vehicle seconds = 0.3 s of wall time at 10x), so a takeoff judged by it gave
    up before the vehicle had run its 3 seconds (seen in the lossy AUTO flight beside two CPU hogs).
    position_within counts the vehicle's own time_boot_ms. The vehicle is a plain UDP socket here: its
    clock runs at 10x, then at 1x; 2 of its seconds after the slow-down it is 0.5 m up."""
    loop = asyncio.get_running_loop()
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.setblocking(False)
    codec = MavCodec(1, 1)
    clock = {"rate": 10.0, "boot_s": 100.0, "at": 0.0, "up_at_s": math.inf}

    def boot_s() -> float:
        return clock["boot_s"] + (loop.time() - clock["at"]) * clock["rate"]

    def set_rate(rate: float) -> None:
        clock["boot_s"], clock["at"], clock["rate"] = boot_s(), loop.time(), rate

    async def fly(gcs: tuple) -> None:
        next_beat = 0.0
        while True:
            now = boot_s()
            if now >= next_beat:
                vehicle.sendto(codec.encode(mavlink.MAVLink_heartbeat_message(2, 3, 209, 4, 4, 3)), gcs)
                next_beat = now + 1.0
            alt_mm = 500 if now >= clock["up_at_s"] else 0
            vehicle.sendto(codec.encode(mavlink.MAVLink_global_position_int_message(
                int(now * 1000), -353632610, 1491652300, 584000 + alt_mm, alt_mm, 0, 0, 0, 0)), gcs)
            await asyncio.sleep(0.01)

    set_rate(10.0)
    async with MavlinkConnection(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}") as conn, MavRouter(conn) as router:
        gcs = (await loop.sock_recvfrom(vehicle, 4096))[1]  # the GCS heartbeat: where the ground station is
        task = loop.create_task(fly(gcs))
        try:
            async with router.session(1) as v:
                while router.monitor.time_scale < 8.0:  # measured from time_boot_ms
                    await v.wait_position(lambda p: True, timeout=5.0)
                old_wall_s = v.wall_s(3.0)
                set_rate(1.0)
                clock["up_at_s"] = boot_s() + 2.0
                t0 = loop.time()
                p = await v.position_within(lambda p: p.relative_alt_m > 0.3, 3.0)
                assert p is not None and p.relative_alt_m == 0.5
                assert old_wall_s < 0.4 and loop.time() - t0 > 1.5  # 2 s of the slowed clock, not 0.3 s
                clock["up_at_s"] = math.inf  # down again: a second of its clock passes without it
                await v.wait_position(lambda p: p.relative_alt_m == 0.0)  # past what was already on the way
                assert await v.position_within(lambda p: p.relative_alt_m > 0.3, 1.0) is None
        finally:
            task.cancel()
            vehicle.close()
