"""MAVLink forwarding as MAVProxy's --out: a vehicle-sim fleet watched and commanded by a second
MAVLink client (pymavlink's mavutil, as MAVProxy and many scripts use it) through the forward.

- ``vehicle-sim --forward udpout:...`` (a real process): the client sees every system's heartbeat
  and positions and changes a vehicle's mode;
- the ground station's :class:`MavForward` (what ``demo``/``fly --forward`` run) over the per-vehicle
  links of an in-process fleet: the same, while the ground station's own sessions carry on;
- signing: on a signed link the vehicle's signed frames reach the peer with their signature, and
  the peer's unsigned commands reach the vehicle re-signed (while the same unsigned frame sent to the
  vehicle directly is refused).
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from utm_gcs.io.connection import MavlinkConnection
from utm_gcs.io.forward import FORWARD_LINK_ID, MavForward
from utm_gcs.io.session import COPTER_MODES, MavRouter
from utm_gcs.protocol import LinkSigning, MavCodec, mavlink
from vehicle_sim.runner import SimRunner
from vehicle_sim.sim import SimConfig

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
GUARD_S = 120.0  # against a hang only: the waits are for messages
KEY = hashlib.sha256(b"utm-gcs forward passphrase").digest()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _watch_and_command(port: int, sysids: set[int], target: int, mode: str) -> dict[str, Any]:
    """A pymavlink ground station on udpin:127.0.0.1:PORT: ask every system for its streams, wait
    for each one's heartbeat and position, then put ``target`` in ``mode`` and wait for its
    heartbeat to show it. Returns what it saw."""
    from pymavlink import mavutil

    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254, source_component=190)
    seen: dict[str, Any] = {"heartbeat": set(), "position": {}, "mode_seen": False, "asked": set()}
    try:
        end = time.monotonic() + GUARD_S  # a hang guard: streaming vehicles are never silent for a second
        while time.monotonic() < end:
            m = gcs.recv_match(blocking=True, timeout=1.0)
            if m is None:
                continue
            src = m.get_srcSystem()
            kind = m.get_type()
            if kind == "HEARTBEAT" and src in sysids:
                seen["heartbeat"].add(src)
                if src not in seen["asked"]:  # MAVProxy asks for the streams the same way
                    gcs.mav.request_data_stream_send(src, 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 4, 1)
                    seen["asked"].add(src)
                if src == target and m.custom_mode == COPTER_MODES[mode]:
                    seen["mode_seen"] = True
                    break
            elif kind == "GLOBAL_POSITION_INT" and src in sysids:
                seen["position"][src] = (m.lat / 1e7, m.lon / 1e7)
            # once it has seen them all, on each of the target's heartbeats until it shows the mode (a
            # vehicle refuses a position mode until its EKF is ready, as ArduPilot does)
            if (kind == "HEARTBEAT" and src == target and seen["heartbeat"] == sysids
                    and set(seen["position"]) == sysids):
                gcs.mav.command_long_send(target, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                          mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODES[mode],
                                          0, 0, 0, 0, 0)
    finally:
        gcs.close()
    return seen


async def test_vehicle_sim_forward_is_watched_and_commanded_by_a_second_client() -> None:
    port = _free_udp_port()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(":"))
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "vehicle_sim", "--count", "3", "--udp", "127.0.0.1:0", "--speedup", "5",
        "--boot-time", "1", "--forward", f"udpout:127.0.0.1:{port}", "--exit-with-parent",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, env=env)
    assert proc.stdout is not None
    try:
        lines = []
        while not (lines and lines[-1].startswith("ready")):
            lines.append((await asyncio.wait_for(proc.stdout.readline(), GUARD_S)).decode())
            assert lines[-1], "vehicle-sim exited:\n" + "".join(lines)
        assert f"forward udpout:127.0.0.1:{port} (all)\n" in lines
        seen = await asyncio.to_thread(_watch_and_command, port, {1, 2, 3}, 2, "LOITER")
    finally:
        proc.terminate()
        await proc.wait()
    assert seen["heartbeat"] == {1, 2, 3} and set(seen["position"]) == {1, 2, 3}
    assert seen["mode_seen"], "vehicle 2 did not show LOITER after the client's DO_SET_MODE"


async def test_the_ground_stations_forward_carries_the_fleet_both_ways_beside_its_own_sessions() -> None:
    port = _free_udp_port()
    async with SimRunner(SimConfig(count=2, home=(-35.36, 149.16, 584.0)), speedup=5, udp=("127.0.0.1", 0)) as sim:
        async with (
            MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[0].port}") as c1,
            MavlinkConnection(f"udpout:127.0.0.1:{sim.endpoints[1].port}") as c2,
            MavRouter(c1) as r1, MavRouter(c2) as r2,
            MavForward([c1, c2], [f"udpout:127.0.0.1:{port}"]) as fwd,
            r1.session(1) as s1, r2.session(2) as s2,
        ):
            assert s1.mode == s2.mode == "STABILIZE"
            seen = await asyncio.to_thread(_watch_and_command, port, {1, 2}, 2, "GUIDED")
            # the ground station's own session of vehicle 2 sees the mode the other client set
            async with asyncio.timeout(GUARD_S):
                while s2.mode != "GUIDED":
                    await s2.wait_message(lambda m: m.get_type() == "HEARTBEAT", timeout=None)
            assert s1.mode == "STABILIZE"  # the command went to vehicle 2 only
            assert fwd.to_peers > 0 and fwd.from_peers > 0
    assert seen["heartbeat"] == {1, 2} and set(seen["position"]) == {1, 2} and seen["mode_seen"]


async def _recv_type(conn: MavlinkConnection, kind: str) -> Any:
    async with asyncio.timeout(GUARD_S):
        while True:
            m = await conn.recv()
            if m.get_type() == kind:
                return m


async def test_on_a_signed_link_signatures_are_kept_and_the_peers_commands_re_signed() -> None:
    hb = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    async with MavlinkConnection("udpin:127.0.0.1:0", system_id=7, component_id=1, signing_key=KEY) as vehicle:
        async with (
            MavlinkConnection("udpin:127.0.0.1:0") as peer,  # a ground station without the key
            MavlinkConnection(f"udpout:127.0.0.1:{vehicle.local_address[1]}", signing_key=KEY) as gcs,
        ):
            async with MavForward([gcs], [f"udpout:127.0.0.1:{peer.local_address[1]}"]):
                gcs.send(hb)  # the vehicle now knows where the ground station is
                await _recv_type(vehicle, "HEARTBEAT")
                vehicle.send(hb)
                got = await _recv_type(peer, "HEARTBEAT")
                # forwarded with its signature: a peer holding the key finds it good
                assert got.get_srcSystem() == 7 and got.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED
                checked = MavCodec(254, 190, signing=LinkSigning(KEY)).decode(bytes(got.get_msgbuf()))
                assert [m.get_signed() for m in checked] == [True]
                # the peer answers (unsigned): a command for vehicle 7 through the forward
                peer.send(mavlink.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
                cmd = await _recv_type(vehicle, "COMMAND_LONG")
                assert cmd.get_srcSystem() == 255 and cmd.get_signed()
                assert cmd.get_link_id() == FORWARD_LINK_ID
                assert vehicle.signing_counts.rejected == 0
            # the same unsigned command sent to the vehicle directly is refused by its signing
            async with MavlinkConnection(f"udpout:127.0.0.1:{vehicle.local_address[1]}") as direct:
                before = vehicle.signing_counts.rejected
                direct.send(mavlink.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
                async with asyncio.timeout(GUARD_S):
                    while vehicle.signing_counts.rejected == before:
                        await asyncio.sleep(0.01)
