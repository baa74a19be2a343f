"""The ``vehicle-sim`` command line: a fleet of simulated ArduCopters behind loopback endpoints.

``main(argv, stdout, stderr)`` returns an :class:`ExitStatus`; ``run()`` is the console script.
"""

from __future__ import annotations

import argparse
import asyncio
import enum
import os
import signal
import sys
from typing import TextIO

from vehicle_sim.autopilot import VehicleConfig
from vehicle_sim.runner import FORWARD_KINDS, SimRunner
from vehicle_sim.sim import SimConfig

__all__ = ["ExitStatus", "build_parser", "main", "run"]


class ExitStatus(enum.IntEnum):
    SUCCESS = 0
    ERROR = 1
    USAGE = 2
    INTERRUPTED = 130


def host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (an empty host is 127.0.0.1) for argparse; the port in 0..65535."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def _forward_url(text: str) -> tuple[str, str, int]:
    kind, _, rest = text.partition(":")
    if kind not in FORWARD_KINDS:
        raise argparse.ArgumentTypeError(f"expected {'|'.join(FORWARD_KINDS)}:HOST:PORT, got {text!r}")
    host, port = host_port(rest)
    return kind, host, port


def _floats(n: int):  # type: ignore[no-untyped-def]
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
        return values
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vehicle-sim", description="Simulated ArduCopter fleet speaking MAVLink 2.")
    p.add_argument("--count", type=int, default=1, help="number of vehicles (system ids 1..N)")
    p.add_argument("--udp", type=host_port, default=None,
                   help="UDP HOST:PORT; vehicle i listens on PORT+10*i (PORT 0: free ports)")
    p.add_argument("--udp-out", action="store_true", help="also send to HOST:PORT+10*i from the start")
    p.add_argument("--tcp", type=host_port, default=None, help="TCP HOST:PORT; vehicle i on PORT+10*i")
    p.add_argument("--shared", action="store_true", help="one endpoint (the base port) for the whole fleet")
    p.add_argument("--forward", type=_forward_url, action="append", default=[], metavar="URL",
                   help="also carry the whole fleet on this link, as MAVProxy's --out: udpout:HOST:PORT sends to a "
                        "ground station there (QGroundControl: udpout:127.0.0.1:14550), udpin:/tcpin: listen, tcp: "
                        "connects; what it sends goes to the vehicles; repeatable")
    p.add_argument("--home", type=_floats(3), default=(-35.363261, 149.165230, 584.0), help="LAT,LON,ALT (AMSL m)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per wall-clock second (at most)")
    p.add_argument("--exit-with-parent", action="store_true",
                   help="stop when the process that started this one exits (for ground stations that run it)")
    p.add_argument("--pace-slack", type=float, default=0.3, metavar="S",
                   help="paced: simulated seconds the clock may run past the ground station's last echo (default "
                        "0.3; each round trip to a ground station in another process costs it a wake-up)")
    p.add_argument("--no-pace", dest="paced", action="store_false",
                   help="run the clock free: do not hold it for a ground station that stamps its setpoints "
                        "with vehicle time (utm-gcs does) when that ground station falls behind")
    p.add_argument("--seed", type=int, default=0, help="seed of the disturbance generator")
    p.add_argument("--wind", type=_floats(2), default=(0.0, 0.0), help="SPEED,DIR: m/s and degrees (from)")
    p.add_argument("--gust", type=float, default=0.0, help="gust standard deviation, m/s")
    p.add_argument("--noise", type=float, default=0.0, help="control noise, m/s^2 standard deviation")
    p.add_argument("--boot-time", type=float, default=10.0, help="simulated seconds until the EKF is ready")
    p.add_argument("--param-names", choices=("classic", "2026"), default="classic",
                   help="ArduPilot parameter naming set (2026: WP_SPD, WP_ACC, ... in SI units)")
    return p


async def _serve(args: argparse.Namespace, stdout: TextIO) -> None:
    config = SimConfig(count=args.count, home=tuple(args.home), seed=args.seed, wind_m_s=args.wind[0],
                       wind_from_deg=args.wind[1], gust_m_s=args.gust, noise_m_s2=args.noise,
                       vehicle=VehicleConfig(boot_s=args.boot_time, naming=args.param_names))
    udp = args.udp if args.udp is not None or args.tcp is not None else ("127.0.0.1", 14550)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        async with SimRunner(config, speedup=args.speedup, udp=udp, tcp=args.tcp, shared=args.shared,
                             udp_out=args.udp_out, paced=args.paced, pace_slack_s=args.pace_slack,
                             forward=tuple(args.forward)) as runner:
            for ep in runner.endpoints:
                print(f"endpoint {ep}", file=stdout)
            for fw in runner.forwards:
                print(f"forward {fw} (all)", file=stdout)
            print(f"ready: {args.count} vehicles, speedup {args.speedup:g}{' (paced)' if args.paced else ''}",
                  file=stdout, flush=True)
            wall0, sim0 = loop.time(), runner.sim_time_s
            if args.exit_with_parent:
                loop.create_task(_watch_parent(os.getppid(), stop))
            await stop.wait()
            wall = loop.time() - wall0
            if wall >= 1.0:
                print(f"achieved speed-up {(runner.sim_time_s - sim0) / wall:.2f} over {wall:.1f} s "
                      f"(held {runner.paced_s:.1f} s for the ground station)", file=stdout, flush=True)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print("stopped", file=stdout, flush=True)


async def _watch_parent(parent: int, stop: asyncio.Event) -> None:
    while os.getppid() == parent:
        await asyncio.sleep(0.5)
    stop.set()  # the parent is gone (killed, or it crashed): nobody will stop us otherwise


def main(argv: list[str] | None = None, stdout: TextIO | None = None, stderr: TextIO | None = None) -> ExitStatus:
    stdout, stderr = stdout or sys.stdout, stderr or sys.stderr
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return ExitStatus.SUCCESS if exc.code == 0 else ExitStatus.USAGE
    try:
        asyncio.run(_serve(args, stdout))
    except (ValueError, OSError) as exc:
        print(f"vehicle-sim: {exc}", file=stderr)
        return ExitStatus.ERROR
    except KeyboardInterrupt:
        return ExitStatus.INTERRUPTED
    return ExitStatus.SUCCESS


def run() -> None:
    sys.exit(int(main()))
