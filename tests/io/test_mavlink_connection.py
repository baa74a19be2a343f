"""MAVLink connections over real loopback sockets and a real pseudo-terminal, against the simulator."""

from __future__ import annotations

import asyncio
import os
import socket
from pathlib import Path

import pytest

from utm_gcs.io.connection import (ConnectionError_, ConnectionStringError, IoTimeout, LinkClosed,
                                   MavlinkConnection, parse_connection)
from utm_gcs.protocol import MavCodec, mavlink
from vehicle_sim.runner import SimRunner
from vehicle_sim.sim import SimConfig


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin:0.0.0.0:14550", ("udpin", "0.0.0.0", 14550)),
        ("udp:127.0.0.1:14551", ("udpin", "127.0.0.1", 14551)),
        ("udpout:127.0.0.1:14560", ("udpout", "127.0.0.1", 14560)),
        ("tcp:127.0.0.1:5760", ("tcp", "127.0.0.1", 5760)),
        ("tcpin:0.0.0.0:5762", ("tcpin", "0.0.0.0", 5762)),
        ("udpin:[::1]:14550", ("udpin", "::1", 14550)),
    ],
)
def test_network_connection_strings(text, expected) -> None:
    spec = parse_connection(text)
    assert (spec.kind, spec.host, spec.port) == expected


def test_serial_connection_strings() -> None:
    spec = parse_connection("/dev/ttyUSB0,115200")
    assert (spec.kind, spec.device, spec.baud) == ("serial", "/dev/ttyUSB0", 115200)
    assert parse_connection("/dev/ttyACM0").baud == 57600


@pytest.mark.parametrize(("text", "message"), [
    ("udp://127.0.0.1:14550", "is not a connection string"),
    ("tcp:127.0.0.1:99999", "out of range"),
    ("/dev/ttyUSB0,fast", "not a number"),
    ("/dev/ttyUSB0,12345", "unsupported baud rate"),
    ("ttyUSB0", "a serial device is a path"),
])
def test_bad_connection_strings_say_why(text, message) -> None:
    with pytest.raises(ConnectionStringError, match=message):
        parse_connection(text)


async def _heartbeat_from(conn: MavlinkConnection, sysid: int, timeout: float = 5.0):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while True:
        msg = await conn.recv(timeout=max(0.01, end - loop.time()))
        if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == sysid:
            return msg


async def _ack(conn: MavlinkConnection, sysid: int, command: int, timeout: float = 5.0):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while True:
        msg = await conn.recv(timeout=max(0.01, end - loop.time()))
        if msg.get_type() == "COMMAND_ACK" and msg.get_srcSystem() == sysid and msg.command == command:
            return msg


@pytest.mark.integration
async def test_udpout_to_a_listening_vehicle_with_tlog(tmp_path: Path) -> None:
    async with SimRunner(SimConfig(count=1), speedup=10, udp=("127.0.0.1", 0)) as sim:
        port = sim.endpoints[0].port
        tlog = tmp_path / "flight.tlog"
        async with MavlinkConnection(f"udpout:127.0.0.1:{port}", tlog=tlog) as conn:
            conn.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # the vehicle learns our address
            hb = await _heartbeat_from(conn, 1)
            assert hb.autopilot == 3 and conn.systems == [1]
            conn.send(mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0), target_system=1)
            ack = await _ack(conn, 1, 512)
            assert ack.result == 0
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    kinds = []
    while (m := log.recv_match()) is not None:
        kinds.append((m.get_srcSystem(), m.get_type()))
    log.close()
    assert (255, "COMMAND_LONG") in kinds and (1, "HEARTBEAT") in kinds and (1, "COMMAND_ACK") in kinds


@pytest.mark.integration
async def test_udpin_carries_many_systems_and_addresses_each() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    async with MavlinkConnection(f"udpin:127.0.0.1:{port}") as conn:
        async with SimRunner(SimConfig(count=3), speedup=10, udp=("127.0.0.1", port), shared=True, udp_out=True):
            for sysid in (1, 2, 3):
                await _heartbeat_from(conn, sysid)
            assert sorted(conn.systems) == [1, 2, 3]
            conn.send(mavlink.MAVLink_command_long_message(2, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0), target_system=2)
            ack = await _ack(conn, 2, 512)
            assert ack.get_srcSystem() == 2


@pytest.mark.integration
async def test_tcp_client_and_link_loss() -> None:
    sim = SimRunner(SimConfig(count=1), speedup=10, udp=None, tcp=("127.0.0.1", 0))
    await sim.__aenter__()
    try:
        async with MavlinkConnection(f"tcp:127.0.0.1:{sim.endpoints[0].port}") as conn:
            conn.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            await _heartbeat_from(conn, 1)
            await sim.__aexit__(None, None, None)  # the vehicle goes away mid-session
            with pytest.raises(LinkClosed):
                while True:  # drain what was already received, then the closed link raises
                    await conn.recv(timeout=5.0)
            with pytest.raises(LinkClosed):
                conn.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    finally:
        await sim.__aexit__(None, None, None)


@pytest.mark.integration
async def test_serial_over_a_pseudo_terminal() -> None:
    master, slave = os.openpty()
    device = os.ttyname(slave)
    vehicle = MavCodec(7, 1)
    try:
        async with MavlinkConnection(f"{device},115200") as conn:
            os.write(master, vehicle.encode(mavlink.MAVLink_heartbeat_message(2, 3, 81, 0, 3, 3)))
            hb = await _heartbeat_from(conn, 7, timeout=2.0)
            assert hb.base_mode == 81
            conn.send(mavlink.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            await asyncio.sleep(0.05)
            got = MavCodec(7, 1, datagram_mode=False).decode(os.read(master, 4096))
            assert [m.get_type() for m in got] == ["COMMAND_LONG"] and got[0].param1 == 1
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.integration
async def test_port_in_use_and_timeouts_are_clear_errors() -> None:
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    try:
        with pytest.raises(ConnectionError_, match=f"udpin:127.0.0.1:{port}: port in use"):
            async with MavlinkConnection(f"udpin:127.0.0.1:{port}"):
                pass
    finally:
        busy.close()
    async with MavlinkConnection("udpin:127.0.0.1:0") as quiet:
        with pytest.raises(IoTimeout, match="nothing received within 0.2 s"):
            await quiet.recv(timeout=0.2)
    with pytest.raises(ConnectionError_, match="No such file"):
        async with MavlinkConnection("/dev/does-not-exist,57600"):
            pass
