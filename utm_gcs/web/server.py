"""The web page's server (aiohttp), run inside the process that flies (``demo``, ``fly``) or replays.

Routes: ``/`` the page, ``/static/...`` its vendored files (Leaflet, with its licence), ``/api/scene``
the grid and zones, ``/api/kappa?step=N&demand=auto|planned|flown`` κ of one step, and ``/ws`` the
WebSocket: one ``full`` message, then at most ``rate_hz`` (5) ``frame`` messages a second, built once
per tick for every page. The server never reads what a page sends (the socket is read only to
notice it closing): it has no way to command a vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from importlib import resources
from typing import Any

from aiohttp import WSMsgType, web

__all__ = ["WebServer", "parse_address"]

MAX_RATE_HZ = 5.0


def parse_address(text: str | None) -> tuple[str, int]:
    """``--web [HOST:PORT]``: ``None``/empty gives 127.0.0.1 and a free port; ``PORT`` or ``HOST:PORT``."""
    if not text:
        return "127.0.0.1", 0
    host, sep, port = text.rpartition(":")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--web takes HOST:PORT or PORT, got {text!r}")
    return (host or "127.0.0.1") if sep else "127.0.0.1", int(port)


class WebServer:
    """``async with WebServer(source, ("127.0.0.1", 0)) as w: print(w.url)``; see the module notes."""

    def __init__(self, source: Any, address: tuple[str, int] = ("127.0.0.1", 0), *, tiles: str | None = None,
                 rate_hz: float = MAX_RATE_HZ) -> None:
        if not 0 < rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ:g}], got {rate_hz}")
        self.source = source
        self.host, self.port = address
        self.tiles = tiles
        self.period_s = 1.0 / rate_hz
        self._static = resources.files("utm_gcs.web") / "static"
        self._clients: set[web.WebSocketResponse] = set()
        self._runner: web.AppRunner | None = None
        self._task: asyncio.Task[None] | None = None
        self._lock = asyncio.Lock()  # one frame at a time, so every page gets them in order
        self.frames = 0  # frames built
        # CPU seconds of this thread (bench/web_cost.py): building and encoding frames, answering κ, and
        # the whole of the sends (an upper bound: a send that waits for a slow page lets other tasks run)
        self.build_cpu_s = 0.0
        self.kappa_cpu_s = 0.0
        self.cpu_s = 0.0
        self.sent_bytes = 0

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    async def __aenter__(self) -> WebServer:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/api/scene", self._scene)
        app.router.add_get("/api/kappa", self._kappa)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static", str(self._static))
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            raise OSError(exc.errno, f"--web {self.host}:{self.port}: {exc.strerror or exc}") from None
        server = site._server  # aiohttp keeps the listening socket there; the real port of port 0
        assert server is not None
        self.port = server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
        self._task = asyncio.create_task(self._push(), name="web-push")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        with contextlib.suppress(Exception):
            await self._tick()  # the last events and states (a flight's end) before the pages are let go
        for ws in list(self._clients):
            with contextlib.suppress(Exception):
                await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    # -- handlers ----------------------------------------------------------------------------
    async def _index(self, request: web.Request) -> web.Response:
        return web.Response(text=(self._static / "index.html").read_text(encoding="utf-8"), content_type="text/html")

    async def _scene(self, request: web.Request) -> web.Response:
        return web.json_response({**self.source.scene(), "tiles": self.tiles})

    async def _kappa(self, request: web.Request) -> web.Response:
        cpu0 = time.thread_time()
        try:
            step = int(request.query.get("step", "0"))
            body = self.source.kappa(step, request.query.get("demand", "auto"))
        except ValueError as exc:
            return web.json_response({"error": str(exc)}, status=400)
        finally:
            self.kappa_cpu_s += time.thread_time() - cpu0
            self.cpu_s += time.thread_time() - cpu0
        return web.json_response(body)

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0, compress=False)  # loopback or a LAN: deflate would cost the loop
        await ws.prepare(request)
        await self._tick()  # the others get what changed up to now; this one gets it all at once
        async with self._lock:
            await ws.send_str(json.dumps(self.source.full(), separators=(",", ":")))
            self._clients.add(ws)
        try:
            async for msg in ws:  # read only to see it close: a page cannot ask anything of the flight
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            self._clients.discard(ws)
        return ws

    # -- pushing -----------------------------------------------------------------------------
    async def _tick(self) -> None:
        async with self._lock:
            if not self._clients:
                return
            cpu0 = time.thread_time()
            try:
                frame = self.source.frame()
                if frame is None:
                    return
                self.frames += 1
                text = json.dumps(frame, separators=(",", ":"))
                self.build_cpu_s += time.thread_time() - cpu0
                for ws in list(self._clients):
                    try:
                        await ws.send_str(text)  # a write to the socket; it waits only when a page is slow to read
                        self.sent_bytes += len(text)
                    except (ConnectionError, RuntimeError):
                        self._clients.discard(ws)
            finally:
                self.cpu_s += time.thread_time() - cpu0

    async def _push(self) -> None:
        while True:
            await asyncio.sleep(self.period_s)
            await self._tick()
