"""Conformance with an independent MAVLink stack: MAVSDK (native C++ library in the mavsdk wheel)."""

from __future__ import annotations

import asyncio
import math

import pytest
from gcs_link import GcsLink

from utm_gcs.protocol import mavlink
from vehicle_sim import SimConfig, SimRunner, VehicleConfig

pytestmark = pytest.mark.integration

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem  # noqa: E402


async def _first(gen, pred, timeout):  # type: ignore[no-untyped-def]
    async def scan():  # type: ignore[no-untyped-def]
        async for value in gen:
            if pred(value):
                return value
    try:
        return await asyncio.wait_for(scan(), timeout)
    finally:
        await gen.aclose()


@pytest.mark.slow
async def test_mavsdk_connect_arm_takeoff_mission_raw_land() -> None:
    config = SimConfig(count=1, vehicle=VehicleConfig(boot_s=2.0))
    async with SimRunner(config, speedup=10.0, udp=("127.0.0.1", 0)) as runner:
        ep = runner.endpoints[0]
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        async with mavsdk.Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpout://{ep.host}:{ep.port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None and await system.get_system_id() == 1
            telemetry, action, mission = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)
            await telemetry.set_rate_position(5.0)
            pos = await _first(telemetry.subscribe_position(), lambda p: abs(p.latitude_deg) > 1, 10.0)
            assert abs(pos.latitude_deg - config.home[0]) < 1e-3
            # Copter streams nothing by default and MAVSDK does not ask for SYS_STATUS/EKF; request every
            # group at 4 Hz as MAVProxy does. MAVSDK's takeoff does not switch an ArduCopter to GUIDED:
            # set it with DO_SET_MODE first (docs/ardupilot.md §9). Both through a second GCS link.
            gcs = await GcsLink.open(ep.host, ep.port, sysid=246)
            try:
                gcs.send(mavlink.MAVLink_request_data_stream_message(1, 1, 0, 4, 1))
                await _first(telemetry.subscribe_health_all_ok(), bool, 15.0)
                assert await gcs.command(176, 1, 4) == 0
            finally:
                await gcs.close()
            await action.arm()
            await action.set_takeoff_altitude(10.0)
            await action.takeoff()
            await _first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 9.5, 20.0)

            lat, lon = pos.latitude_deg, pos.longitude_deg
            m_lat = 111_320.0
            m_lon = m_lat * math.cos(math.radians(lat))

            def wp(seq: int, e: float, n: float, current: int = 0) -> MissionItem:
                return MissionItem(seq, 3, 16, current, 1, 0.0, 0.0, 0.0, 0.0,
                                   round((lat + n / m_lat) * 1e7), round((lon + e / m_lon) * 1e7), 10.0, 0)

            items = [wp(0, 0, 0, current=1), MissionItem(1, 3, 22, 0, 1, 0, 0, 0, 0, 0, 0, 10.0, 0),
                     wp(2, 30, 0), wp(3, 30, 30), wp(4, 0, 30), MissionItem(5, 3, 21, 0, 1, 0, 0, 0, 0, 0, 0, 0.0, 0)]
            await mission.upload_mission(items)
            downloaded = await mission.download_mission()
            assert [(i.command, i.x, i.y) for i in downloaded[1:]] == [(i.command, i.x, i.y) for i in items[1:]]
            await mission.start_mission()
            await _first(mission.subscribe_mission_progress(), lambda p: p.current >= 4, 40.0)
            await _first(telemetry.subscribe_armed(), lambda armed: not armed, 40.0)
            final = await telemetry.position()
            assert final.relative_altitude_m < 0.3
            assert math.hypot((final.latitude_deg - lat) * m_lat, (final.longitude_deg - lon) * m_lon - 0) < 32
