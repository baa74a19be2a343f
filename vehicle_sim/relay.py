"""A bad radio between a ground station and vehicles: a loopback UDP relay that drops, duplicates,
delays (and so reorders) datagrams, and can go silent (a blackhole, a link fade).

``python -m vehicle_sim.relay --to 127.0.0.1:14550 --drop 0.3 --dup 0.05 --jitter 0.05`` listens on
``--listen`` (default 127.0.0.1:0, the port is printed as ``relay udp:127.0.0.1:PORT``) for the
ground station and relays each datagram to ``--to`` (a ``vehicle-sim --shared`` endpoint) and back:
each way a datagram is dropped with probability ``drop``, else sent, and sent a second time with
probability ``dup``; each copy is delayed by a uniform 0..``jitter`` s (so copies overtake each
other, as on a real radio). SIGUSR1 starts a blackhole of ``--blackhole-s`` seconds: nothing passes
either way. Counters are printed on SIGTERM/exit as one JSON line.

:class:`LossyRelay` is the same relay for use inside an event loop (tests).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
from collections.abc import Sequence

import numpy as np

from vehicle_sim.cli import host_port

__all__ = ["LossyRelay", "main"]


class LossyRelay(asyncio.DatagramProtocol):
    """Relay between ``vehicle`` and the ground station: the latest peer heard that is not ``vehicle``."""

    def __init__(self, vehicle: tuple[str, int], *, drop: float = 0.0, dup: float = 0.0, jitter_s: float = 0.0,
                 seed: int | None = None) -> None:
        for name, p in (("drop", drop), ("dup", dup)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {p}")
        if not jitter_s >= 0:
            raise ValueError(f"jitter must be >= 0 s, got {jitter_s}")
        self.vehicle = vehicle
        self.drop, self.dup, self.jitter_s = float(drop), float(dup), float(jitter_s)
        self.rng = np.random.default_rng(seed)
        self.gcs: tuple[str, int] | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self.counts = {f"{way}_{what}": 0 for way in ("up", "down") for what in ("in", "dropped", "sent", "dup")}
        self._blackhole_until = -1.0

    # -- control -----------------------------------------------------------------------------------
    def blackhole(self, seconds: float) -> None:
        """Pass nothing either way for ``seconds`` (wall) from now."""
        self._blackhole_until = asyncio.get_running_loop().time() + seconds

    @property
    def in_blackhole(self) -> bool:
        return asyncio.get_running_loop().time() < self._blackhole_until

    # -- asyncio -----------------------------------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable from a peer that went away
        pass

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        way = "down" if addr == self.vehicle else "up"
        if way == "up":
            self.gcs = addr
        self.counts[f"{way}_in"] += 1
        target = self.vehicle if way == "up" else self.gcs
        if target is None or self.in_blackhole or self.rng.random() < self.drop:
            self.counts[f"{way}_dropped"] += 1
            return
        copies = 2 if self.rng.random() < self.dup else 1
        self.counts[f"{way}_sent"] += 1
        self.counts[f"{way}_dup"] += copies - 1
        loop = asyncio.get_running_loop()
        for _ in range(copies):
            delay = float(self.rng.uniform(0.0, self.jitter_s)) if self.jitter_s else 0.0
            if delay:
                loop.call_later(delay, self._send, data, target)
            else:
                self._send(data, target)

    def _send(self, data: bytes, target: tuple[str, int]) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.sendto(data, target)


async def _serve(args: argparse.Namespace) -> int:
    loop = asyncio.get_running_loop()
    relay = LossyRelay(args.to, drop=args.drop, dup=args.dup, jitter_s=args.jitter, seed=args.seed)
    transport, _ = await loop.create_datagram_endpoint(lambda: relay, local_addr=args.listen)
    host, port = transport.get_extra_info("sockname")[:2]
    print(f"relay udp:{host}:{port} -> {args.to[0]}:{args.to[1]}", flush=True)
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    loop.add_signal_handler(signal.SIGINT, stop.set)
    loop.add_signal_handler(signal.SIGUSR1, lambda: (relay.blackhole(args.blackhole_s),
                                                     print(f"blackhole {args.blackhole_s:g} s", flush=True)))
    try:
        await stop.wait()
    finally:
        transport.close()
        print(json.dumps(relay.counts), flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vehicle_sim.relay", description=__doc__.split("\n\n")[0])
    p.add_argument("--to", type=host_port, required=True, help="the vehicles' UDP endpoint, HOST:PORT")
    p.add_argument("--listen", type=host_port, default=("127.0.0.1", 0), help="where the GCS connects (HOST:PORT)")
    p.add_argument("--drop", type=float, default=0.0, help="probability a datagram is dropped, each way")
    p.add_argument("--dup", type=float, default=0.0, help="probability a passed datagram is sent twice")
    p.add_argument("--jitter", type=float, default=0.0, help="each copy is delayed by uniform 0..JITTER s")
    p.add_argument("--blackhole-s", type=float, default=10.0, help="length of the blackhole SIGUSR1 starts (s)")
    p.add_argument("--seed", type=int, default=None)
    args = p.parse_args(argv)
    try:
        return asyncio.run(_serve(args))
    except ValueError as exc:
        print(f"relay: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
