"""VehicleSession against the simulator over real loopback UDP: the operations a ground station needs."""

from __future__ import annotations

import asyncio
import math

import pytest

from utm_gcs.io.connection import IoTimeout, MavlinkConnection
from utm_gcs.io.session import MavRouter, NoHeartbeat, VehicleLost
from utm_gcs.protocol import CommandDenied, CommandFailed, MissionInvalidParam, MissionItem, mavlink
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
