"""The asyncio runner: binds UDP/TCP endpoints on loopback and moves datagrams, nothing else.

Ports follow ArduPilot SITL multi-instance: vehicle ``i`` (system id ``i + 1``) listens on
``base_port + 10 * i`` for UDP and TCP (SITL uses TCP 5760 + 10·I). With ``shared=True`` one port
carries the whole fleet: every incoming message goes to every vehicle (each answers only what is
addressed to it) and every vehicle's output goes to every peer. A base port of 0 gives each
endpoint a free port chosen by the OS; read the real ones from :attr:`SimRunner.endpoints`.
UDP endpoints answer the addresses that have sent to them (like ArduPilot's UDP server); with
``udp_out=True`` they also send from the start to ``host:port + 10 * i`` (a GCS listening there).
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass
from typing import Any

from utm_gcs.protocol import MavCodec
from vehicle_sim.sim import SimConfig, Simulation

__all__ = ["Endpoint", "SimRunner"]

PORT_STRIDE = 10


@dataclass(frozen=True, slots=True)
class Endpoint:
    """Where to reach one vehicle (``sysid`` None for a shared endpoint)."""

    protocol: str
    host: str
    port: int
    sysid: int | None

    def __str__(self) -> str:
        who = "all" if self.sysid is None else f"sysid {self.sysid}"
        return f"{self.protocol}:{self.host}:{self.port} ({who})"


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, runner: SimRunner, index: int | None) -> None:
        self.runner, self.index = runner, index
        self.codec = MavCodec(255, 0)
        self.peers: dict[tuple[str, int], None] = {}
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.peers.pop(addr, None)
        self.peers[addr] = None
        while len(self.peers) > 4:
            self.peers.pop(next(iter(self.peers)))
        self.runner._incoming(self.index, self.codec.decode(data))

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable from a gone GCS
        pass

    def send(self, data: bytes) -> None:
        if self.transport is None or self.transport.is_closing():
            return
        for peer in self.peers:
            self.transport.sendto(data, peer)


class _TcpLink:
    def __init__(self, runner: SimRunner, index: int | None) -> None:
        self.runner, self.index = runner, index
        self.writers: set[asyncio.StreamWriter] = set()

    async def serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        codec = MavCodec(255, 0, datagram_mode=False)
        self.writers.add(writer)
        try:
            while data := await reader.read(4096):
                self.runner._incoming(self.index, codec.decode(data))
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self.writers.discard(writer)
            writer.close()

    def send(self, data: bytes) -> None:
        for w in list(self.writers):
            if w.is_closing():
                self.writers.discard(w)
            else:
                w.write(data)


_MAX_LAG_S = 0.25  # simulated seconds the runner may run behind its clock before it slips it


class SimRunner:
    """Run a :class:`Simulation` in real time × ``speedup`` behind loopback sockets.

    Use as ``async with SimRunner(SimConfig(count=3), speedup=10, udp=("127.0.0.1", 0)) as runner:``;
    ``runner.endpoints`` lists where each vehicle listens, ``runner.sim`` is the pure simulation
    (for instance ``runner.sim.inject_hold(sysid, seconds)``), ``runner.sim_time_s`` the clock.
    """

    def __init__(self, config: SimConfig, *, speedup: float = 1.0, udp: tuple[str, int] | None = ("127.0.0.1", 0),
                 tcp: tuple[str, int] | None = None, shared: bool = False, udp_out: bool = False) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.sim = Simulation(config)
        self.speedup = float(speedup)
        self._udp_spec, self._tcp_spec, self.shared, self.udp_out = udp, tcp, shared, udp_out
        self.endpoints: list[Endpoint] = []
        self._udp: list[_Udp] = []
        self._tcp: list[_TcpLink] = []
        self._servers: list[asyncio.base_events.Server] = []
        self._links: dict[int | None, list[Any]] = {}
        self._task: asyncio.Task[None] | None = None
        self._t0 = 0.0
        self.lag_s = 0.0

    @property
    def sim_time_s(self) -> float:
        return self.sim.time_s

    async def __aenter__(self) -> SimRunner:
        loop = asyncio.get_running_loop()
        indices: list[int | None] = [None] if self.shared else list(range(self.sim.config.count))
        for k, index in enumerate(indices):
            sysid = None if index is None else index + 1
            if self._udp_spec is not None:
                host, base = self._udp_spec
                port = base + PORT_STRIDE * k if base else 0
                proto = _Udp(self, index)
                if self.udp_out and base:
                    await loop.create_datagram_endpoint(lambda p=proto: p, local_addr=(host, 0))
                    proto.peers[(host, port)] = None
                else:
                    await loop.create_datagram_endpoint(lambda p=proto: p, local_addr=(host, port))
                    assert proto.transport is not None
                    port = proto.transport.get_extra_info("sockname")[1]
                self._udp.append(proto)
                self._links.setdefault(index, []).append(proto)
                self.endpoints.append(Endpoint("udpout" if self.udp_out and base else "udp", host, port, sysid))
            if self._tcp_spec is not None:
                host, base = self._tcp_spec
                link = _TcpLink(self, index)
                server = await asyncio.start_server(link.serve, host, base + PORT_STRIDE * k if base else 0)
                self._servers.append(server)
                self._tcp.append(link)
                self._links.setdefault(index, []).append(link)
                self.endpoints.append(Endpoint("tcp", host, server.sockets[0].getsockname()[1], sysid))
        self._t0 = loop.time()
        self._task = asyncio.create_task(self._run(), name="vehicle-sim")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for proto in self._udp:
            if proto.transport is not None:
                proto.transport.close()
        for server in self._servers:
            server.close()
        for link in self._tcp:
            for w in list(link.writers):
                w.close()
        for server in self._servers:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(server.wait_closed(), 1.0)

    def _incoming(self, index: int | None, messages: list[Any]) -> None:
        if messages:
            self._catch_up()
            self.sim.deliver(index, messages)
            self._flush()

    def _catch_up(self) -> None:
        loop = asyncio.get_running_loop()
        target = (loop.time() - self._t0) * self.speedup
        self.sim.advance_to(target, max_steps=max(1, int(_MAX_LAG_S / self.sim.config.dt_s)))
        self.lag_s = max(0.0, target - self.sim.time_s)
        if self.lag_s > _MAX_LAG_S:
            # behind (a stall of this process or the machine): slip the clock rather than burst
            # through the lost time, which would fly the vehicles blind for speedup × the stall
            # (at 10×, a 0.1 s stall was a second without setpoints and a missed cell in the demo)
            self._t0 += (self.lag_s - _MAX_LAG_S) / self.speedup

    def _flush(self) -> None:
        for index, data in self.sim.pop_datagrams():
            for link in self._links.get(None if self.shared else index, ()):
                link.send(data)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        dt_wall = self.sim.config.dt_s / self.speedup
        while True:
            self._catch_up()
            self._flush()
            next_sim = self.sim.time_s + self.sim.config.dt_s
            delay = self._t0 + next_sim / self.speedup - loop.time()
            await asyncio.sleep(max(delay, 0.0) if delay < dt_wall * 4 else dt_wall)
