"""The router's GCS heartbeat runs on the vehicles' clock: vehicle_sim at speed-up 8 with its GCS
failsafe on (FS_GCS_ENABLE=1, FS_GCS_TIMEOUT 5 s) over real loopback UDP, ~20 simulated seconds."""

from __future__ import annotations

import asyncio

import pytest

from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.session import MavRouter
from vehicle_sim import SimConfig, SimRunner, VehicleConfig

pytestmark = pytest.mark.integration

SPEEDUP = 8.0


@pytest.mark.parametrize(("time_scale", "streams", "trips"), [
    (None, False, False),  # measured from the vehicle's 1 Hz heartbeats
    (None, True, False),  # measured from time_boot_ms
    (1.0, True, True),  # pinned to wall time: one heartbeat per 8 simulated seconds
])
async def test_gcs_failsafe_at_speedup_8(time_scale: float | None, streams: bool, trips: bool) -> None:
    config = SimConfig(count=1, home=(-35.363261, 149.165230, 584.0), vehicle=VehicleConfig(boot_s=1.0))
    async with SimRunner(config, speedup=SPEEDUP, udp=("127.0.0.1", 0)) as sim, \
            MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as conn, \
            MavRouter(conn, time_scale=time_scale, link_timeout_s=5.0) as router, router.session(1) as v:
        assert await v.param_set("FS_GCS_ENABLE", 1) == 1.0
        if streams:
            await v.request_streams(4)
        start = sim.sim_time_s
        critical = False
        while sim.sim_time_s < start + 20.0:
            await asyncio.sleep(0.05)
            critical |= v.heartbeat.system_status == 5  # MAV_STATE_CRITICAL: a failsafe is active
        failsafes = [text for _, text in v.statustexts if text.startswith("GCS Failsafe")]
        assert bool(failsafes) is trips and critical is trips, (failsafes, router.monitor.time_scale)
        if not trips:
            assert router.monitor.time_scale == pytest.approx(SPEEDUP, rel=0.15)
