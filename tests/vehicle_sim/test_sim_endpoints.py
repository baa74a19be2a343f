"""Endpoint layouts: per-vehicle UDP/TCP ports (SITL offsets), a shared UDP port, UDP-out."""

from __future__ import annotations

import asyncio
import socket

import pytest
from gcs_link import GcsLink

from utm_gcs.protocol import MavCodec, mavlink
from vehicle_sim import SimConfig, SimRunner, VehicleConfig
from vehicle_sim.runner import PORT_STRIDE

pytestmark = pytest.mark.integration


def _free_base(count: int) -> int:
    """A base port whose base + 10*i (i < count) are all free for TCP and UDP right now."""
    for _ in range(50):
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            base = probe.getsockname()[1]
        if base + PORT_STRIDE * count > 65535:
            continue
        try:
            socks = []
            for i in range(count):
                for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                    s = socket.socket(socket.AF_INET, kind)
                    socks.append(s)
                    s.bind(("127.0.0.1", base + PORT_STRIDE * i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port range")


async def test_per_vehicle_ports_follow_sitl_offsets_over_udp_and_tcp() -> None:
    base = _free_base(3)
    config = SimConfig(count=3, vehicle=VehicleConfig(boot_s=1.0))
    async with SimRunner(config, speedup=20, udp=("127.0.0.1", base), tcp=("127.0.0.1", base)) as runner:
        udp = [ep for ep in runner.endpoints if ep.protocol == "udp"]
        tcp = [ep for ep in runner.endpoints if ep.protocol == "tcp"]
        assert [(ep.port, ep.sysid) for ep in udp] == [(base + 10 * i, i + 1) for i in range(3)]
        assert [(ep.port, ep.sysid) for ep in tcp] == [(base + 10 * i, i + 1) for i in range(3)]
        reader, writer = await asyncio.open_connection("127.0.0.1", tcp[2].port)
        codec = MavCodec(255, 190, datagram_mode=False)
        frame = codec.encode(mavlink.MAVLink_command_long_message(3, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
        writer.write(frame[:7])  # a frame split across TCP segments is reassembled
        await writer.drain()
        await asyncio.sleep(0.01)
        writer.write(frame[7:])
        await writer.drain()
        got: list[object] = []
        while not any(m.get_type() == "AUTOPILOT_VERSION" for m in got):
            got += codec.decode(await asyncio.wait_for(reader.read(4096), 3.0))
        assert {m.get_srcSystem() for m in got} == {3}
        acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
        assert acks[0].result == 0 and acks[0].target_system == 255
        writer.close()
        await writer.wait_closed()


async def test_shared_endpoint_carries_the_whole_fleet() -> None:
    config = SimConfig(count=3, vehicle=VehicleConfig(boot_s=1.0))
    async with SimRunner(config, speedup=20, udp=("127.0.0.1", 0), shared=True) as runner:
        (ep,) = runner.endpoints
        assert ep.sysid is None
        gcs = await GcsLink.open(ep.host, ep.port)
        try:
            for sysid in (1, 2, 3):
                await gcs.wait_for(lambda m, s=sysid: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == s)
            assert await gcs.command(400, 1, 2989, target=2) == 0  # only vehicle 2 arms
            await asyncio.sleep(0.1)
            assert [v.armed for v in runner.sim.vehicles] == [False, True, False]
        finally:
            await gcs.close()


async def test_udp_out_sends_to_a_listening_gcs_and_serves_a_second_sender_too() -> None:
    loop = asyncio.get_running_loop()
    received: asyncio.Queue[tuple[bytes, object]] = asyncio.Queue()

    class Listener(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: object) -> None:
            received.put_nowait((data, addr))

    transport, _ = await loop.create_datagram_endpoint(Listener, local_addr=("127.0.0.1", 0))
    port = transport.get_extra_info("sockname")[1]
    try:
        async with SimRunner(SimConfig(count=1), speedup=20, udp=("127.0.0.1", port), udp_out=True) as runner:
            assert runner.endpoints[0].protocol == "udpout"
            data, sim_addr = await asyncio.wait_for(received.get(), 3.0)
            assert [m.get_type() for m in MavCodec(255, 190).decode(data)][0] in ("HEARTBEAT", "STATUSTEXT")
            # another ground station talks to the simulator's socket: it is answered, and the fixed
            # target keeps getting everything (a learned peer is kept beside it, never instead of it)
            other = await GcsLink.open(*sim_addr)
            try:
                other.send(mavlink.MAVLink_param_request_read_message(1, 1, b"WPNAV_SPEED", -1))
                pv = await other.wait_type("PARAM_VALUE", timeout=5.0)
                assert pv.param_id == "WPNAV_SPEED"
                while not received.empty():
                    received.get_nowait()
                await asyncio.wait_for(received.get(), 3.0)
            finally:
                await other.close()
    finally:
        transport.close()
