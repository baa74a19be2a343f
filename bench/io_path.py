"""The ground station's receive path against raw pymavlink, per message, in CPU time.

Both read the same pre-encoded datagrams (GLOBAL_POSITION_INT, ATTITUDE, HEARTBEAT and SYS_STATUS of
``--vehicles`` systems, several frames a datagram as ArduPilot packs them) from a loopback UDP socket,
sent in bursts by a separate process:

- raw: a non-blocking socket read in a loop, each datagram parsed by pymavlink's ``MAVLink.parse_buffer``;
- stack: ``MavlinkConnection`` (socket drained on each wake-up, MavCodec) + ``MavRouter`` (link monitor,
  dispatch) + one ``VehicleSession`` per system whose newest position a watcher reads, as the flight
  loop does.

Prints JSON: messages, CPU and wall per message for each, the ratio (target: stack <= 2x raw), and the
machine load. ``python bench/io_path.py [--messages 200000] [--vehicles 10]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from utm_gcs.io.connection import MavlinkConnection  # noqa: E402
from utm_gcs.io.session import MavRouter  # noqa: E402
from utm_gcs.protocol import MavCodec  # noqa: E402

SENDER = """
import socket, sys, time
port, burst, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
data = open(path, 'rb').read().split(b'\\x00SPLIT\\x00')
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for i in range(0, len(data), burst):
    for d in data[i:i + burst]:
        s.sendto(d, ('127.0.0.1', port))
    time.sleep(0.002)
for _ in range(50):
    s.sendto(b'END', ('127.0.0.1', port)); time.sleep(0.01)
"""


def _datagrams(n_messages: int, vehicles: int) -> tuple[list[bytes], int]:
    codecs = [MavCodec(k + 1, 1) for k in range(vehicles)]
    out, count, t = [], 0, 0
    while count < n_messages:
        t += 100
        for c in codecs:
            frames = [c.encode(mavlink.MAVLink_global_position_int_message(t, -353632610, 1491652300, 600000, 30000,
                                                                           120, -40, 0, 9000)),
                      c.encode(mavlink.MAVLink_attitude_message(t, 0.01, -0.02, 1.5, 0.0, 0.0, 0.0))]
            if t % 1000 == 0:
                frames += [c.encode(mavlink.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)),
                           c.encode(mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 1000, 90, 0, 0, 0, 0,
                                                                       0, 0))]
            out.append(b"".join(frames))
            count += len(frames)
    return out, count


def _send(port: int, data_path: str, burst: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", SENDER, str(port), str(burst), data_path])


def _raw(datagrams_path: str, burst: int) -> tuple[int, float, float]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    proc = _send(sock.getsockname()[1], datagrams_path, burst)
    n = 0
    cpu0 = wall0 = None
    while True:
        data = sock.recv(65535)
        if data == b"END":
            break
        if cpu0 is None:
            cpu0, wall0 = time.process_time(), time.perf_counter()
        n += len(parser.parse_buffer(data) or [])
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    proc.wait()
    sock.close()
    return n, cpu, wall


async def _stack(datagrams_path: str, burst: int, vehicles: int) -> tuple[int, float, float]:
    async with MavlinkConnection("udpin:127.0.0.1:0") as conn, MavRouter(conn, heartbeat_period_s=None) as router:
        conn._udp.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # type: ignore[union-attr]
        sessions = [router.session(k + 1) for k in range(vehicles)]
        for s in sessions:
            router._attach(s)  # attached without waiting for a heartbeat
        wake = asyncio.Event()
        for s in sessions:
            s.watch_positions(wake)
        end = asyncio.Event()
        orig = conn._incoming

        def incoming(data, addr, codec=None):  # the END marker is not MAVLink
            if data == b"END":
                end.set()
                wake.set()
            else:
                orig(data, addr, codec)

        conn._incoming = incoming  # type: ignore[method-assign]
        count = [0]
        dispatch = router._dispatch

        def counted(msg):
            count[0] += 1
            dispatch(msg)

        conn.set_sink(counted, router._link_closed)
        proc = _send(conn.local_address[1], datagrams_path, burst)
        seen = [0] * vehicles
        started = False
        cpu0 = wall0 = 0.0
        while not end.is_set():
            wake.clear()
            if not started and any(s.position_seq for s in sessions):
                started, cpu0, wall0 = True, time.process_time(), time.perf_counter()
            for k, s in enumerate(sessions):  # what the flight loop does with each wake-up
                if s.position_seq != seen[k]:
                    seen[k] = s.position_seq
            await wake.wait()
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        proc.wait()
        return count[0], cpu, wall


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--messages", type=int, default=200_000)
    p.add_argument("--vehicles", type=int, default=10)
    p.add_argument("--burst", type=int, default=20, help="datagrams per burst of the sender (2 ms apart)")
    args = p.parse_args()
    datagrams, count = _datagrams(args.messages, args.vehicles)
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"io_path_{os.getpid()}.bin"
    path.write_bytes(b"\x00SPLIT\x00".join(datagrams))
    try:
        load0 = os.getloadavg()
        n_raw, cpu_raw, wall_raw = _raw(str(path), args.burst)
        n_stack, cpu_stack, wall_stack = asyncio.run(_stack(str(path), args.burst, args.vehicles))
    finally:
        path.unlink(missing_ok=True)
    us = lambda x, n: round(1e6 * x / max(n, 1), 2)  # noqa: E731
    print(json.dumps({
        "messages_sent": count, "vehicles": args.vehicles, "load_avg": [load0, os.getloadavg()],
        "raw_pymavlink": {"messages": n_raw, "cpu_us_per_message": us(cpu_raw, n_raw),
                          "wall_us_per_message": us(wall_raw, n_raw)},
        "ground_station": {"messages": n_stack, "cpu_us_per_message": us(cpu_stack, n_stack),
                           "wall_us_per_message": us(wall_stack, n_stack)},
        "ratio_cpu": round((cpu_stack / max(n_stack, 1)) / (cpu_raw / max(n_raw, 1)), 2),
        "target_ratio": 2.0,
    }, indent=1))


if __name__ == "__main__":
    main()
