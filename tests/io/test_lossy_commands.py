"""Commands that are not safe to repeat, through a loopback UDP proxy that loses their ack (issue 18.1)."""

from __future__ import annotations

import asyncio

import pytest
from test_lossy_upload import LossyProxy

from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.session import MavRouter
from utm_gcs.protocol import MavCodec
from vehicle_sim import SimConfig, SimRunner, VehicleConfig

pytestmark = pytest.mark.integration


class AckWatch(LossyProxy):
    """The proxy, also noting every COMMAND_ACK (command, result) it lets through to the GCS; with
    ``drop_ack_of`` set, the first COMMAND_ACK of that command is lost (not any other command's: a
    retried ARM's second ack may come late on a busy machine)."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.codec = MavCodec(255, 190)
        self.acks: list[tuple[int, int]] = []
        self.drop_ack_of: int | None = None

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if addr == self.vehicle and self.drop_ack_of is not None and any(
                m.get_type() == "COMMAND_ACK" and m.command == self.drop_ack_of for m in self.codec.decode(data)):
            self.drop_ack_of = None
            self.dropped["down"] += 1
            return
        before = self.passed["down"]
        super().datagram_received(data, addr)
        if addr == self.vehicle and self.passed["down"] > before:
            self.acks += [(int(m.command), int(m.result)) for m in self.codec.decode(data)
                          if m.get_type() == "COMMAND_ACK"]


async def test_a_takeoff_whose_ack_is_lost_is_judged_by_the_climb_not_by_the_refused_retry() -> None:
    """The vehicle runs the first NAV_TAKEOFF, its ACCEPTED is lost, the retry is FAILED ("can't takeoff
    again", Copter::do_user_takeoff: no longer landed): the session sees the climb and takes it as done."""
    async with SimRunner(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0)), speedup=10, udp=("127.0.0.1", 0),
                         shared=True) as sim:
        loop = asyncio.get_running_loop()
        proxy = AckWatch(("127.0.0.1", sim.endpoints[0].port), drop=0.0)
        transport, _ = await loop.create_datagram_endpoint(lambda: proxy, local_addr=("127.0.0.1", 0))
        port = transport.get_extra_info("sockname")[1]
        try:
            async with MavlinkConnection(f"udpout:127.0.0.1:{port}") as conn, MavRouter(conn) as router, \
                    router.session(1, heartbeat_timeout_s=10) as v:
                await v.request_streams(10.0)
                async for p in v.positions(timeout=10.0):  # booted (its EKF has an origin): a mode set now holds
                    if (p.lat_deg, p.lon_deg) != (0.0, 0.0):
                        break
                await v.set_mode("GUIDED")
                await v.arm_when_ready(timeout=30)
                proxy.drop_ack_of = 22  # the takeoff's COMMAND_ACK
                await v.takeoff(10.0, wait=True, timeout=60)
                assert v.position is not None and v.position.relative_alt_m >= 9.5 and v.armed
        finally:
            transport.close()
    assert proxy.dropped["down"] == 1 and proxy.drop_ack_of is None
    assert (22, 4) in proxy.acks  # the retry really was refused with FAILED, and arrived
