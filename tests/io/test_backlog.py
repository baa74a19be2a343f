"""No backlog on the MAVLink path: a flood of telemetry over real loopback UDP neither delays a command's
ack nor makes the ground station act on old positions; the queue recv() keeps is bounded."""

from __future__ import annotations

import asyncio
import socket

import pytest

from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.session import MavRouter
from utm_gcs.protocol import MavCodec, mavlink

pytestmark = pytest.mark.integration

VEHICLE = MavCodec(1, 1)


def _position(boot_ms: int) -> bytes:
    return VEHICLE.encode(mavlink.MAVLink_global_position_int_message(boot_ms, -353632610, 1491652300, 600000, 30000,
                                                                      0, 0, 0, 0))


def _heartbeat() -> bytes:
    return VEHICLE.encode(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3))


async def test_a_command_is_acked_and_the_newest_position_used_while_telemetry_floods_the_link() -> None:
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.setblocking(False)
    port = vehicle.getsockname()[1]
    loop = asyncio.get_running_loop()
    async with MavlinkConnection(f"udpout:127.0.0.1:{port}") as conn, MavRouter(conn) as router:
        gcs_addr = (await loop.sock_recvfrom(vehicle, 4096))[1]  # the GCS heartbeat: where the ground station is
        vehicle.sendto(_heartbeat(), gcs_addr)
        async with router.session(1) as v:
            seen: list[int] = []

            async def consume() -> None:  # a consumer slower than the telemetry: it must see only the newest
                async for p in v.positions(timeout=5.0):
                    seen.append(round(p.time_boot_s * 1e3))
                    await asyncio.sleep(0.02)

            consumer = loop.create_task(consume())
            await asyncio.sleep(0.05)
            command = loop.create_task(v.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, timeout=3.0))
            # 20,000 positions, 20 to a datagram, sent faster than the ground station reads them (the kernel
            # drops what its socket buffer cannot hold, as a radio link would), then the newest and the ack
            for burst in range(1000):
                vehicle.sendto(b"".join(_position(burst * 20 + i + 1) for i in range(20)), gcs_addr)
            await asyncio.sleep(0.05)
            last = 50_000
            vehicle.sendto(_position(last), gcs_addr)
            got_command = False
            while not got_command:
                frame, _ = await loop.sock_recvfrom(vehicle, 4096)
                got_command = any(m.get_type() == "COMMAND_LONG" for m in VEHICLE.decode(frame))
            vehicle.sendto(VEHICLE.encode(mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_DO_SET_MODE, 0)),
                           gcs_addr)
            await command  # matched to its command behind the flood, within its timeout
            await asyncio.sleep(0.1)
            assert v.position is not None and round(v.position.time_boot_s * 1e3) == last
            assert v.position_seq > 1000  # thousands were decoded ...
            assert seen[-1] == last and len(seen) < v.position_seq / 10  # ... the slow consumer got only the newest
            assert seen == sorted(seen)
            consumer.cancel()
            with pytest.raises(asyncio.CancelledError):
                await consumer
    vehicle.close()


async def test_recv_keeps_a_bounded_queue_and_counts_what_it_dropped() -> None:
    async with MavlinkConnection("udpin:127.0.0.1:0", max_queued=100) as conn:
        port = conn.local_address[1]
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for chunk in range(10):  # in chunks the socket buffer holds, so that every datagram reaches the reader
            for k in range(chunk * 100 + 1, chunk * 100 + 101):
                tx.sendto(_position(k), ("127.0.0.1", port))
            await asyncio.sleep(0.05)
        tx.close()
        assert conn.dropped == 900
        got = [(await conn.recv(timeout=1.0)).time_boot_ms for _ in range(100)]
        assert got == list(range(901, 1001))  # the newest, in order
