"""Mission upload and download through a loopback UDP proxy that drops 20 % of datagrams both ways."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.session import MavRouter
from utm_gcs.protocol import MavCodec, MissionItem, MissionTimeout
from vehicle_sim import SimConfig, SimRunner, VehicleConfig

pytestmark = pytest.mark.integration


def _msgids(data: bytes) -> list[int]:
    """Message ids of the MAVLink 2 frames in one datagram (the simulator packs several)."""
    ids, k = [], 0
    while k + 12 <= len(data) and data[k] == 0xFD:
        ids.append(int.from_bytes(data[k + 7:k + 10], "little"))
        k += 12 + data[k + 1] + (13 if data[k + 2] & 1 else 0)
    return ids


class LossyProxy(asyncio.DatagramProtocol):
    """Listens on a loopback port for the GCS and relays to the vehicle, dropping ``drop`` of each way."""

    def __init__(
        self, vehicle: tuple[str, int], drop: float, seed: int = 0, drop_down_msgid: int | None = None
    ) -> None:
        self.vehicle, self.drop = vehicle, drop
        self.drop_down_msgid = drop_down_msgid  # also drop the first vehicle -> GCS message of this id
        self.rng = np.random.default_rng(seed)
        self.gcs: tuple[str, int] | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self.dropped = {"up": 0, "down": 0}
        self.passed = {"up": 0, "down": 0}

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        assert self.transport is not None
        way = "down" if addr == self.vehicle else "up"
        if way == "up":
            self.gcs = addr
        if way == "down" and self.drop_down_msgid is not None and self.drop_down_msgid in _msgids(data):
            self.drop_down_msgid = None
            self.dropped[way] += 1
            return
        if self.rng.random() < self.drop:
            self.dropped[way] += 1
            return
        self.passed[way] += 1
        target = self.vehicle if way == "up" else self.gcs
        if target is not None:
            self.transport.sendto(data, target)


async def test_mission_upload_survives_twenty_percent_loss_both_ways() -> None:
    lat, lon, alt = -35.363261, 149.165230, 584.0
    async with SimRunner(SimConfig(count=1, home=(lat, lon, alt), vehicle=VehicleConfig(boot_s=1.0)), speedup=20,
                         udp=("127.0.0.1", 0), shared=True) as sim:
        loop = asyncio.get_running_loop()
        proxy = LossyProxy(("127.0.0.1", sim.endpoints[0].port), drop=0.2, seed=7)
        transport, _ = await loop.create_datagram_endpoint(lambda: proxy, local_addr=("127.0.0.1", 0))
        port = transport.get_extra_info("sockname")[1]
        try:
            async with MavlinkConnection(f"udpout:127.0.0.1:{port}") as conn, MavRouter(conn) as router, \
                    router.session(1, heartbeat_timeout_s=10) as v:
                items = [MissionItem.at(16, lat, lon, 0.0, frame=0), MissionItem.at(22, lat, lon, 20.0, frame=6)]
                items += [MissionItem.at(16, lat + k * 2e-4, lon + (k % 3) * 1e-4, 20.0, frame=6) for k in range(1, 19)]
                items.append(MissionItem(21, frame=6))
                await v.upload_mission(items, timeout=60)
                back = await v.download_mission(timeout=60)
        finally:
            transport.close()
    assert [(b.command, b.x, b.y, b.z) for b in back[1:]] == [(a.command, a.x, a.y, a.z) for a in items[1:]]
    # the loss really happened, both ways, at about the rate asked for
    for way in ("up", "down"):
        total = proxy.dropped[way] + proxy.passed[way]
        assert proxy.dropped[way] > 0 and 0.1 < proxy.dropped[way] / total < 0.3, (way, proxy.dropped, proxy.passed)


async def test_a_lost_final_mission_ack_is_recovered_by_uploading_again() -> None:
    """The vehicle has every item but its MISSION_ACK is lost: a repeated last item only gets ERROR
    from ArduPilot (GCS_Common.cpp, not receiving), so the session uploads the mission afresh."""
    lat, lon, alt = -35.363261, 149.165230, 584.0
    async with SimRunner(SimConfig(count=1, home=(lat, lon, alt), vehicle=VehicleConfig(boot_s=1.0)), speedup=10,
                         udp=("127.0.0.1", 0), shared=True) as sim:
        loop = asyncio.get_running_loop()
        proxy = LossyProxy(("127.0.0.1", sim.endpoints[0].port), drop=0.0, drop_down_msgid=47)  # MISSION_ACK
        transport, _ = await loop.create_datagram_endpoint(lambda: proxy, local_addr=("127.0.0.1", 0))
        port = transport.get_extra_info("sockname")[1]
        try:
            async with MavlinkConnection(f"udpout:127.0.0.1:{port}") as conn, MavRouter(conn) as router, \
                    router.session(1, heartbeat_timeout_s=10) as v:
                items = [MissionItem.at(16, lat, lon, 0.0, frame=0), MissionItem.at(22, lat, lon, 20.0, frame=6),
                         MissionItem.at(16, lat + 2e-4, lon, 20.0, frame=6), MissionItem(21, frame=6)]
                t0 = loop.time()
                await v.upload_mission(items, timeout=30)
                took = loop.time() - t0
                with pytest.raises(MissionTimeout):  # one attempt only: the lost ACK is the outcome
                    proxy.drop_down_msgid = 47
                    await v.upload_mission(items, timeout=30, attempts=1)
                back = await v.download_mission(timeout=30)
        finally:
            transport.close()
    assert proxy.dropped["down"] == 2 and proxy.drop_down_msgid is None
    assert 2.0 < took < 10.0  # one wait for the ACK (2 × retry_s = 3 s), then a clean second upload
    assert [(b.command, b.x, b.y, b.z) for b in back[1:]] == [(a.command, a.x, a.y, a.z) for a in items[1:]]


class _DropItems(LossyProxy):
    """Drops the GCS's first ``n`` MISSION_ITEM_INT datagrams."""

    def __init__(self, vehicle: tuple[str, int], n: int) -> None:
        super().__init__(vehicle, drop=0.0)
        self.left = n
        self.codec = MavCodec(255, 190)
        self.cancelled = 0  # MISSION_ACK OPERATION_CANCELLED the vehicle sent

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if addr == self.vehicle:
            self.cancelled += sum(1 for m in self.codec.decode(data) if m.get_type() == "MISSION_ACK" and m.type == 15)
        if addr != self.vehicle and self.left > 0 and 73 in _msgids(data):
            self.left -= 1
            self.dropped["up"] += 1
            self.gcs = addr
            return
        super().datagram_received(data, addr)


async def test_an_upload_the_vehicle_cancelled_is_uploaded_afresh() -> None:
    """Eight seconds without the item it asked for and ArduPilot cancels the upload (OPERATION_CANCELLED,
    MissionItemProtocol::update, upload_timeout_ms): the session starts the upload again."""
    lat, lon, alt = -35.363261, 149.165230, 584.0
    async with SimRunner(SimConfig(count=1, home=(lat, lon, alt), vehicle=VehicleConfig(boot_s=1.0)), speedup=10,
                         udp=("127.0.0.1", 0), shared=True) as sim:
        loop = asyncio.get_running_loop()
        proxy = _DropItems(("127.0.0.1", sim.endpoints[0].port), n=12)  # > 8 s of re-requests at 1 s
        transport, _ = await loop.create_datagram_endpoint(lambda: proxy, local_addr=("127.0.0.1", 0))
        port = transport.get_extra_info("sockname")[1]
        try:
            async with MavlinkConnection(f"udpout:127.0.0.1:{port}") as conn, MavRouter(conn) as router, \
                    router.session(1, heartbeat_timeout_s=10) as v:
                items = [MissionItem.at(16, lat, lon, 0.0, frame=0), MissionItem.at(22, lat, lon, 20.0, frame=6),
                         MissionItem(21, frame=6)]
                await v.upload_mission(items, timeout=60)
                back = await v.download_mission(timeout=30)
        finally:
            transport.close()
    assert proxy.left == 0 and proxy.cancelled == 1  # the first upload really was cancelled by the vehicle
    assert [(b.command, b.z) for b in back[1:]] == [(a.command, a.z) for a in items[1:]]
