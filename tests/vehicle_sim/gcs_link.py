"""A minimal ground station for tests: pymavlink's codec over a real loopback UDP socket."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

from utm_gcs.protocol import MavCodec, mavlink


class GcsLink(asyncio.DatagramProtocol):
    """Talks to one vehicle endpoint; records every message with its arrival (wall) time."""

    def __init__(self, sysid: int = 255, compid: int = 190) -> None:
        self.codec = MavCodec(sysid, compid)
        self.reader = MavCodec(sysid, compid)
        self.log: list[tuple[float, Any]] = []
        self.transport: asyncio.DatagramTransport | None = None
        self._waiters: list[tuple[Callable[[Any], bool], asyncio.Future[Any]]] = []
        self._hb_task: asyncio.Task[None] | None = None
        self.heartbeats = True
        self.last_command_t = 0.0

    @classmethod
    async def open(cls, host: str, port: int, **kw: Any) -> GcsLink:
        loop = asyncio.get_running_loop()
        link = cls(**kw)
        await loop.create_datagram_endpoint(lambda: link, remote_addr=(host, port))
        link._hb_task = asyncio.create_task(link._beat())
        return link

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Any) -> None:
        now = time.monotonic()
        for msg in self.reader.decode(data):
            self.log.append((now, msg))
            for pred, fut in list(self._waiters):
                if not fut.done() and pred(msg):
                    fut.set_result(msg)

    def error_received(self, exc: Exception) -> None:
        pass

    async def _beat(self) -> None:
        while True:
            if self.heartbeats:
                self.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            await asyncio.sleep(0.05)  # 1 Hz of simulated time at 20x

    def send(self, msg: Any) -> None:
        assert self.transport is not None
        self.transport.sendto(self.codec.encode(msg))

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None
        self.transport.sendto(data)

    async def close(self) -> None:
        if self._hb_task:
            self._hb_task.cancel()
        if self.transport:
            self.transport.close()

    async def wait_for(self, pred: Callable[[Any], bool], timeout: float = 5.0) -> Any:
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        entry = (pred, fut)
        self._waiters.append(entry)
        try:
            return await asyncio.wait_for(fut, timeout)
        finally:
            self._waiters.remove(entry)

    async def wait_type(self, kind: str, timeout: float = 5.0, after: float | None = None, **fields: Any) -> Any:
        """The next ``kind`` message with these field values; with ``after`` (a wall time) one already
        received since then counts too."""
        pred = lambda m: m.get_type() == kind and all(getattr(m, k) == v for k, v in fields.items())  # noqa: E731
        if after is not None:
            for t, m in self.log:
                if t >= after and pred(m):
                    return m
        return await self.wait_for(pred, timeout)

    async def command(self, command: int, *params: float, target: int = 1, timeout: float = 3.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        waiter = asyncio.ensure_future(self.wait_type("COMMAND_ACK", timeout, command=command))
        await asyncio.sleep(0)
        self.last_command_t = time.monotonic()
        self.send(mavlink.MAVLink_command_long_message(target, 1, command, 0, *p))
        return int((await waiter).result)

    async def command_int(self, command: int, frame: int, p1: float = 0, p2: float = 0, p3: float = 0,
                          p4: float = 0, x: int = 0, y: int = 0, z: float = 0, target: int = 1) -> int:
        waiter = asyncio.ensure_future(self.wait_type("COMMAND_ACK", 3.0, command=command))
        await asyncio.sleep(0)
        self.send(mavlink.MAVLink_command_int_message(target, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z))
        return int((await waiter).result)

    async def text(self, fragment: str, timeout: float = 5.0) -> Any:
        """A STATUSTEXT containing ``fragment``, already received (replies share datagrams) or coming."""
        for _, m in self.log:
            if m.get_type() == "STATUSTEXT" and fragment in m.text:
                return m
        return await self.wait_for(lambda m: m.get_type() == "STATUSTEXT" and fragment in m.text, timeout)

    def texts(self) -> list[str]:
        return [m.text for _, m in self.log if m.get_type() == "STATUSTEXT"]

    def of_type(self, kind: str, since: float = 0.0) -> list[Any]:
        return [m for t, m in self.log if m.get_type() == kind and t >= since]

    async def run_machine(self, machine: Any, timeout: float = 20.0) -> None:
        """Drive a sans-I/O GCS-role mission machine over this link (wall clock as ``now``)."""
        loop = asyncio.get_running_loop()
        start = len(self.log)
        machine.start(loop.time())
        seen = start
        deadline = loop.time() + timeout
        while not machine.finished and loop.time() < deadline:
            for msg in machine.pop_outgoing():
                self.send(msg)
            await asyncio.sleep(0.005)
            while seen < len(self.log):
                machine.receive(self.log[seen][1], loop.time())
                seen += 1
            d = machine.next_deadline()
            if d is not None and loop.time() >= d:
                machine.handle_timeout(loop.time())
        for msg in machine.pop_outgoing():
            self.send(msg)
