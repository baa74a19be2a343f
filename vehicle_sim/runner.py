"""The asyncio runner: binds UDP/TCP endpoints on loopback and moves datagrams, nothing else.

Ports follow ArduPilot SITL multi-instance: vehicle ``i`` (system id ``i + 1``) listens on
``base_port + 10 * i`` for UDP and TCP (SITL uses TCP 5760 + 10·I). With ``shared=True`` one port
carries the whole fleet: every incoming message goes to every vehicle (each answers only what is
addressed to it) and every vehicle's output goes to every peer. A base port of 0 gives each
endpoint a free port chosen by the OS; read the real ones from :attr:`SimRunner.endpoints`.
UDP endpoints answer the addresses that have sent to them (like ArduPilot's UDP server); with
``udp_out=True`` they also send from the start to ``host:port + 10 * i`` (a GCS listening there).

``forward`` (``vehicle-sim --forward URL``, as MAVProxy's ``--out``) adds links that carry the whole
fleet, like a shared endpoint: every vehicle's output goes to each, and what comes in goes to every
vehicle (each answers what is addressed to it). ``("udpout", host, port)`` sends to a ground station
listening there (QGroundControl's 14550), ``udpin`` listens, ``tcp`` connects, ``tcpin`` listens.

Pacing
------
Free-running, simulated time follows the wall clock × ``speedup``; when this process
falls behind by more than 0.25 s of simulated time it slips its clock rather than burst through
the lost time. Paced (``paced=True``, the default) it also keeps from running away from its
ground station: a
simulator at 10× on a busy machine otherwise flies its vehicles blind for ten times every stall
of the ground station. Two things hold the clock back, once a ground station has shown that it paces on vehicle time
(sent an echo, below; MAVProxy, QGroundControl and MAVSDK do not, and fly a free-running clock):

- the *echo*: a GUIDED setpoint (SET_POSITION_TARGET_*) carries in ``time_boot_ms`` the vehicle
  time of the position it was computed from (it counts only if it is the time of a position the
  vehicle did send); while setpoints come, simulated time may run at most ``pace_slack_s`` ahead
  of the newest echo (all vehicles share one clock). 0.3 s, here as in the ``vehicle-sim``
  command: a round trip costs the ground station a wake-up even in this process, and 0.15 s held
  the clock for a fifth of a fig1 flight (docs/benchmarks.md, "The test suite");
- the *dead man*: at most ``pace_deadman_s`` of simulated time past the last message of any kind
  from the ground station (its 1 Hz heartbeat keeps AUTO flights and idle vehicles going).

A ground station silent for ``pace_release_s`` of wall time releases the clock (so the GCS
failsafe of a vehicle whose ground station went away still happens). :attr:`SimRunner.paced_s` is
the wall time the clock was held (the ``vehicle-sim`` command prints it with the speed-up it
achieved). With real SITL or a real vehicle none of this exists: their clock is the truth.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass
from typing import Any

from utm_gcs.protocol import MavCodec
from vehicle_sim.sim import SimConfig, Simulation

__all__ = ["FORWARD_KINDS", "Endpoint", "SimRunner"]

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


#: the connection kinds a --forward takes (pymavlink's and MAVProxy's names)
FORWARD_KINDS = ("udpout", "udpin", "udp", "tcp", "tcpin")

_PEER_TIMEOUT_S = 30.0  # wall seconds a UDP peer is served after its last datagram
_MAX_PEERS = 256


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, runner: SimRunner, index: int | None, fixed: tuple[str, int] | None = None) -> None:
        self.runner, self.index = runner, index
        self.codec = MavCodec(255, 0)
        self.fixed = fixed  # udpout: the address always sent to, whoever else is heard
        self.peers: dict[tuple[str, int], float] = {}  # learned: address -> when last heard (loop time), oldest first
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        # Every peer heard within _PEER_TIMEOUT_S is served, as a router's UDP server endpoint keeps its
        # clients: a burst of other senders must not evict a ground station that is quiet for a moment.
        now = asyncio.get_running_loop().time()
        if addr != self.fixed:
            self.peers.pop(addr, None)
            self.peers[addr] = now
        while self.peers and (len(self.peers) > _MAX_PEERS or now - next(iter(self.peers.values())) > _PEER_TIMEOUT_S):
            self.peers.pop(next(iter(self.peers)))
        self.runner._incoming(self.index, self.codec.decode(data))

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable from a gone GCS
        pass

    def send(self, data: bytes) -> None:
        if self.transport is None or self.transport.is_closing():
            return
        if self.fixed is not None:
            self.transport.sendto(data, self.fixed)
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
_SETPOINTS = frozenset(("SET_POSITION_TARGET_GLOBAL_INT", "SET_POSITION_TARGET_LOCAL_NED"))
_STEER_GAP_S = 0.5  # wall seconds of other messages after the last setpoint: no longer steering


class SimRunner:
    """Run a :class:`Simulation` in real time × ``speedup`` behind loopback sockets.

    Use as ``async with SimRunner(SimConfig(count=3), speedup=10, udp=("127.0.0.1", 0)) as runner:``;
    ``runner.endpoints`` lists where each vehicle listens, ``runner.sim`` is the pure simulation
    (for instance ``runner.sim.inject_hold(sysid, seconds)``), ``runner.sim_time_s`` the clock.
    """

    def __init__(self, config: SimConfig, *, speedup: float = 1.0, udp: tuple[str, int] | None = ("127.0.0.1", 0),
                 tcp: tuple[str, int] | None = None, shared: bool = False, udp_out: bool = False,
                 paced: bool = True, pace_slack_s: float = 0.3, pace_deadman_s: float = 2.0,
                 pace_release_s: float = 3.0, forward: tuple[tuple[str, str, int], ...] = ()) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        for name, value in (("pace_slack_s", pace_slack_s), ("pace_deadman_s", pace_deadman_s),
                            ("pace_release_s", pace_release_s)):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a positive number, got {value}")
        self.paced = bool(paced)
        self.pace_slack_s, self.pace_deadman_s, self.pace_release_s = pace_slack_s, pace_deadman_s, pace_release_s
        self._echo_s = -math.inf  # the newest echo: vehicle time the ground station has acted on
        self._echo_wall_s = -math.inf  # wall time it came
        self._gcs_sim_s: float | None = None  # sim time of the last ground-station message
        self._gcs_wall_s = -math.inf
        self.paced_s = 0.0  # wall seconds the clock was held for the ground station
        self._alive_wall_s = self._alive_sim_s = 0.0
        self._wake = asyncio.Event()
        self._held_since: float | None = None
        self.sim = Simulation(config)
        self.speedup = float(speedup)
        self._udp_spec, self._tcp_spec, self.shared, self.udp_out = udp, tcp, shared, udp_out
        self.endpoints: list[Endpoint] = []
        self._udp: list[_Udp] = []
        self._tcp: list[_TcpLink] = []
        self._servers: list[asyncio.base_events.Server] = []
        self._links: dict[int | None, list[Any]] = {}
        self._forward_spec = tuple(forward)
        self._forward: list[Any] = []  # links that carry the whole fleet (module notes)
        self.forwards: list[str] = []  # each as "kind:host:port" (the real port of port 0)
        self._forward_tasks: list[asyncio.Task[None]] = []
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
                proto = _Udp(self, index, (host, port) if self.udp_out and base else None)
                if proto.fixed is not None:
                    await loop.create_datagram_endpoint(lambda p=proto: p, local_addr=(host, 0))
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
        for kind, host, port in self._forward_spec:
            await self._open_forward(kind, host, port)
        self._t0 = loop.time()
        self._task = asyncio.create_task(self._run(), name="vehicle-sim")
        return self

    async def _open_forward(self, kind: str, host: str, port: int) -> None:
        loop = asyncio.get_running_loop()
        if kind in ("udpout", "udpin", "udp"):
            proto = _Udp(self, None, (host, port) if kind == "udpout" else None)
            if proto.fixed is not None:
                await loop.create_datagram_endpoint(lambda: proto, local_addr=(host, 0))
            else:
                await loop.create_datagram_endpoint(lambda: proto, local_addr=(host, port))
                assert proto.transport is not None
                port = proto.transport.get_extra_info("sockname")[1]
            self._udp.append(proto)
            self._forward.append(proto)
        elif kind in ("tcp", "tcpin"):
            link = _TcpLink(self, None)
            if kind == "tcp":
                reader, writer = await asyncio.open_connection(host, port)
                self._forward_tasks.append(loop.create_task(link.serve(reader, writer)))
            else:
                server = await asyncio.start_server(link.serve, host, port)
                self._servers.append(server)
                port = server.sockets[0].getsockname()[1]
            self._tcp.append(link)
            self._forward.append(link)
        else:
            raise ValueError(f"cannot forward to {kind}: one of {', '.join(FORWARD_KINDS)}")
        self.forwards.append(f"{kind}:{host}:{port}")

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
        for task in self._forward_tasks:  # a tcp: forward's reader, ended by its writer's close above
            task.cancel()
        await asyncio.gather(*self._forward_tasks, return_exceptions=True)

    def _incoming(self, index: int | None, messages: list[Any]) -> None:
        # delivered at the current simulated time (the clock advances in _run, not per datagram)
        if messages:
            wall = asyncio.get_running_loop().time()
            self._gcs_sim_s, self._gcs_wall_s = self.sim.time_s, wall
            for m in messages:
                if m.get_type() in _SETPOINTS and m.time_boot_ms:
                    self._take_echo(int(m.target_system), int(m.time_boot_ms), wall)
            self.sim.deliver(index, messages)
            self._flush()
            if self._held_since is not None:
                self._wake.set()  # the clock waits for this ground station: let it go on at once

    def _take_echo(self, sysid: int, time_boot_ms: int, wall: float) -> None:
        """A setpoint's time_boot_ms counts as an echo only if it is the time of a position this
        vehicle sent lately (another ground station's own clock in that field is not one)."""
        if 1 <= sysid <= len(self.sim.sent_position_ms) and time_boot_ms in self.sim.sent_position_ms[sysid - 1]:
            self._echo_s = max(self._echo_s, time_boot_ms / 1e3)
            self._echo_wall_s = wall

    def _pace_limit(self, wall: float) -> float:
        """How far simulated time may go for the ground station (inf: free-running); see the notes."""
        if (not self.paced or self._gcs_sim_s is None or self._echo_wall_s == -math.inf
                or wall - self._gcs_wall_s > self.pace_release_s):
            return math.inf  # no ground station that paces on vehicle time (or it went away)
        limit = self._gcs_sim_s + self.pace_deadman_s
        # steering: its setpoints still come (a ground station that goes on sending other messages
        # for _STEER_GAP_S of wall time after its last setpoint has stopped steering; one that
        # sends nothing at all has stalled, and the clock waits for it)
        if self._gcs_wall_s - self._echo_wall_s <= _STEER_GAP_S:
            limit = min(limit, self._echo_s + self.pace_slack_s)
        return limit

    def _catch_up(self) -> None:
        loop = asyncio.get_running_loop()
        wall = loop.time()
        target = (wall - self._t0) * self.speedup
        limit = self._pace_limit(wall)
        if target > limit:
            # held for the ground station: slip the clock, but keep up to pace_slack_s of credit, so that
            # when the ground station's next echo raises the limit the clock moves on at once instead of
            # waiting for wall time (a round trip would otherwise cost slack/speedup of wall time more)
            excess = target - (limit + self.pace_slack_s)
            if excess > 0:
                self._t0 += excess / self.speedup
            target = limit
            if self._held_since is None:
                self._held_since = wall
        elif self._held_since is not None:
            self.paced_s += wall - self._held_since
            self._held_since = None
        self.sim.advance_to(target, max_steps=max(1, int(_MAX_LAG_S / self.sim.config.physics_dt_s)))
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
            for link in self._forward:
                link.send(data)

    def _keep_alive(self, wall: float) -> None:
        """At least one HEARTBEAT per wall second from every vehicle while the clock runs slower than
        real time (held for the ground station, or starved): a slow clock is not a dead link."""
        if wall - self._alive_wall_s < 1.0:
            return
        if self.sim.time_s - self._alive_sim_s < 1.0:
            for v in self.sim.vehicles:
                v.outbox.append(v._heartbeat())
        self._alive_wall_s, self._alive_sim_s = wall, self.sim.time_s

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        dt_wall = self.sim.config.physics_dt_s / self.speedup
        self._alive_wall_s, self._alive_sim_s = loop.time(), self.sim.time_s
        while True:
            self._catch_up()
            self._keep_alive(loop.time())
            self._flush()
            next_sim = self.sim.time_s + self.sim.config.physics_dt_s
            delay = self._t0 + next_sim / self.speedup - loop.time()
            if self._held_since is not None:
                delay = dt_wall  # held: the ground station's next message wakes us, or we look again
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(delay, 0.0) if delay < dt_wall * 4 else dt_wall):
                    await self._wake.wait()
