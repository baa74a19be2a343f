"""How many simulated copters keep >= 10x real time with 10 Hz telemetry each? Prints JSON.

Each vehicle is armed, airborne and flying a GUIDED velocity target (so the path, guidance and
body arrays all work), streams POSITION (GLOBAL_POSITION_INT + LOCAL_POSITION_NED) at 10 Hz of
simulated time plus HEARTBEAT at 1 Hz, and every datagram is really sent over loopback UDP to a
sink socket after every physics step (as SimRunner flushes). The clock is free-running (as fast as possible), so the ratio simulated/wall seconds
is the largest speed-up the machine sustains for that fleet size.

    python bench/sim_scale.py [--sim-seconds 20] [--sizes 10,25,50,100,150,200]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from utm_gcs.protocol import MavCodec, mavlink  # noqa: E402
from vehicle_sim import SimConfig, Simulation, VehicleConfig  # noqa: E402


def _fleet(n: int) -> Simulation:
    sim = Simulation(SimConfig(count=n, vehicle=VehicleConfig(boot_s=1.0), wind_m_s=3.0, gust_m_s=0.5,
                               noise_m_s2=0.05))
    gcs = MavCodec(255, 190)
    sim.advance_to(1.5)
    for sysid in range(1, n + 1):
        for msg in (mavlink.MAVLink_command_long_message(sysid, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0),
                    mavlink.MAVLink_command_long_message(sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                    mavlink.MAVLink_command_long_message(sysid, 1, 22, 0, 0, 0, 0, 0, 0, 0, 10),
                    mavlink.MAVLink_request_data_stream_message(sysid, 1, 6, 10, 1)):
            sim.deliver(sysid - 1, gcs.decode(gcs.encode(msg)))
    sim.advance_to(12.0)
    for sysid in range(1, n + 1):
        msg = mavlink.MAVLink_set_position_target_local_ned_message(0, sysid, 1, 1, 3527, 0, 0, 0, 2.0, 1.0, 0, 0, 0,
                                                                    0, 0, 0)
        sim.deliver(sysid - 1, gcs.decode(gcs.encode(msg)))
    sim.pop_datagrams()
    return sim


def measure(n: int, sim_seconds: float) -> dict[str, float]:
    sim = _fleet(n)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = sink.getsockname()
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    start = sim.time_s
    frames = 0
    while sim.time_s < start + sim_seconds:
        sim.advance_to(sim.time_s + sim.config.dt_s)  # one step, then flush: what SimRunner does
        for _, data in sim.pop_datagrams():
            out.sendto(data, addr)
            frames += 1
        try:
            while True:
                sink.recv(65536)
        except BlockingIOError:
            pass
    wall = time.perf_counter() - t_wall
    cpu = time.process_time() - t_cpu
    sink.close()
    out.close()
    return {"vehicles": n, "sim_s": sim_seconds, "wall_s": round(wall, 3), "speedup": round(sim_seconds / wall, 2),
            "cpu_ms_per_vehicle_per_sim_s": round(1000.0 * cpu / sim_seconds / n, 3), "datagrams": frames,
            "guided_speed_m_s": 2.24}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sim-seconds", type=float, default=20.0)
    parser.add_argument("--sizes", default="10,25,50,100,150,200")
    args = parser.parse_args()
    rows = [measure(int(n), args.sim_seconds) for n in args.sizes.split(",")]
    ok = [r["vehicles"] for r in rows if r["speedup"] >= 10.0]
    print(json.dumps({"telemetry_hz_per_vehicle": 10, "dt_s": 0.05, "results": rows,
                      "largest_fleet_at_10x": max(ok) if ok else 0}, indent=1))


if __name__ == "__main__":
    main()
