"""How many simulated copters keep >= 10x real time with 10 Hz telemetry each? Prints JSON.

Each vehicle is armed, airborne and flying GUIDED velocity targets the whole time: a new target
every simulated second (its heading turning 30 degrees a second), well inside GUID_TIMEOUT (3 s),
after which ArduCopter stops and hovers. Each streams POSITION (GLOBAL_POSITION_INT +
LOCAL_POSITION_NED) at 10 Hz of simulated time plus HEARTBEAT at 1 Hz, and every datagram is
really sent over loopback UDP after every physics step (as SimRunner flushes) to a sink in a process
of its own (its CPU, the reading of the datagrams, is printed apart: it is the ground station's;
so is making the targets: they are encoded and decoded before the clock starts, and only their
delivery to the vehicles is timed).
The clock is free-running (as fast as possible), so the ratio simulated/wall seconds is the
largest speed-up the machine sustains for that fleet size. Printed per fleet: CPU and wall time,
CPU milliseconds per vehicle per simulated second (target <= 0.5), how many vehicles were
airborne and moving at each simulated second (least and last), and the machine's load.

The arming, mode and takeoff commands are delivered at once, in simulated time. Over a real link
they are not: a takeoff that reaches a vehicle more than DISARM_DELAY (10 s simulated, 1 s of
wall time at 10x) after its arming finds it auto-disarmed ("Auto disarm") and is refused. That
is why, driven through the ground station at 5-10x with 200 vehicles, only some took off.

    python bench/sim_scale.py [--sim-seconds 20] [--sizes 10,25,50,100,150,200]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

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
    _targets(sim, _target_messages(n, gcs, 0))
    sim.pop_datagrams()
    return sim


_SPEED_M_S = 2.0


def _target_messages(n: int, gcs: MavCodec, second: int) -> list[list[object]]:
    """A GUIDED velocity target for each of ``n`` vehicles, its heading turned 30 degrees a second,
    as the simulator receives it (decoded). Made before the clock starts: it is the GCS's work."""
    heading = math.radians(30.0 * second)
    vn, ve = _SPEED_M_S * math.cos(heading), _SPEED_M_S * math.sin(heading)
    return [gcs.decode(gcs.encode(mavlink.MAVLink_set_position_target_local_ned_message(
        0, sysid, 1, 1, 3527, 0, 0, 0, vn, ve, 0, 0, 0, 0, 0, 0))) for sysid in range(1, n + 1)]


def _targets(sim: Simulation, messages: list[list[object]]) -> None:
    for index, decoded in enumerate(messages):
        sim.deliver(index, decoded)


def _flying(sim: Simulation) -> int:
    """Vehicles armed, above 1 m and moving faster than half the commanded speed."""
    f = sim.fleet
    speed = np.hypot(f.vel[:, 0], f.vel[:, 1])
    return int(sum(v.armed and f.pos[v.index, 2] > 1.0 and speed[v.index] > _SPEED_M_S / 2 for v in sim.vehicles))


# The receiving end runs in a process of its own: what it costs to read the datagrams is the ground
# station's CPU, not the simulator's (it is reported apart, as sink_cpu_s).
_SINK = """
import resource, socket
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
s.settimeout(60.0)
n, t0 = 0, cpu()
try:
    while s.recv(65536):  # until the empty datagram that ends the run
        n += 1
except TimeoutError:
    pass
print(n, cpu() - t0, flush=True)
"""


def measure(n: int, sim_seconds: float) -> dict[str, float]:
    sim = _fleet(n)
    gcs = MavCodec(255, 190)
    targets = [_target_messages(n, gcs, second) for second in range(1, math.ceil(sim_seconds) + 2)]
    sink = subprocess.Popen([sys.executable, "-c", _SINK], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
    assert sink.stdout is not None
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = ("127.0.0.1", int(sink.stdout.readline()))
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    start = sim.time_s
    frames = 0
    flying: list[int] = []
    second = 0
    while sim.time_s < start + sim_seconds:
        if sim.time_s >= start + second:  # a new target every simulated second
            second += 1
            flying.append(_flying(sim))
            _targets(sim, targets[second - 1])
        sim.advance_to(sim.time_s + sim.config.physics_dt_s)  # one step, then flush: what SimRunner does
        for _, data in sim.pop_datagrams():
            out.sendto(data, addr)
            frames += 1
    wall = time.perf_counter() - t_wall
    cpu = time.process_time() - t_cpu
    out.sendto(b"", addr)
    out.close()
    received, sink_cpu = sink.stdout.readline().split()
    sink.wait()
    flying.append(_flying(sim))
    return {"vehicles": n, "sim_s": sim_seconds, "cpu_s": round(cpu, 3), "wall_s": round(wall, 3),
            "speedup_wall": round(sim_seconds / wall, 2), "speedup_cpu": round(sim_seconds / cpu, 2),
            "cpu_ms_per_vehicle_per_sim_s": round(1000.0 * cpu / sim_seconds / n, 3), "target_cpu_ms": 0.5,
            "flying_least": min(flying[1:]), "flying_last": flying[-1], "datagrams": frames,
            "datagrams_received": int(received), "sink_cpu_s": round(float(sink_cpu), 3),
            "guided_speed_m_s": _SPEED_M_S, "errors": sim.errors, "load": [round(x, 2) for x in os.getloadavg()]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sim-seconds", type=float, default=20.0)
    parser.add_argument("--sizes", default="10,25,50,100,150,200")
    args = parser.parse_args()
    rows = [measure(int(n), args.sim_seconds) for n in args.sizes.split(",")]
    ok = [r["vehicles"] for r in rows if r["speedup_wall"] >= 10.0]
    ok_cpu = [r["vehicles"] for r in rows if r["speedup_cpu"] >= 10.0]
    print(json.dumps({"telemetry_hz_per_vehicle": 10, "physics_dt_s": 0.05, "cpus": os.cpu_count(), "results": rows,
                      "largest_fleet_at_10x_wall": max(ok) if ok else 0,
                      "largest_fleet_at_10x_cpu": max(ok_cpu) if ok_cpu else 0}, indent=1))


if __name__ == "__main__":
    main()
