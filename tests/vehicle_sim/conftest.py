from __future__ import annotations

from collections.abc import AsyncIterator

import pytest
from gcs_link import GcsLink

from vehicle_sim import SimConfig, SimRunner, VehicleConfig

SPEEDUP = 20.0


@pytest.fixture
async def fleet() -> AsyncIterator[SimRunner]:
    config = SimConfig(count=2, vehicle=VehicleConfig(boot_s=2.0))
    async with SimRunner(config, speedup=SPEEDUP, udp=("127.0.0.1", 0)) as runner:
        yield runner


@pytest.fixture
async def gcs(fleet: SimRunner) -> AsyncIterator[GcsLink]:
    ep = fleet.endpoints[0]
    link = await GcsLink.open(ep.host, ep.port)
    await link.wait_type("HEARTBEAT")
    yield link
    await link.close()
