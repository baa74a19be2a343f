"""The transport interface and the in-process bus (the embedded default when no broker is given).

A transport is an async context manager that owns one connection; :meth:`publish` and
:meth:`subscribe` take ``timeout=`` and raise :class:`~utm_gcs.io.errors.BusTimeout`;
:meth:`messages` is an async iterator of ``(topic, payload)`` that raises
:class:`~utm_gcs.io.errors.BusClosed` when the connection is lost. The in-process bus carries
exactly the bytes MQTT would (the same encoded messages), keeps retained messages, and can
apply the same ACL rule as the broker.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from typing import Protocol

from utm_gcs.io.errors import BusClosed, BusTimeout
from utm_gcs.io.topics import topic_matches

__all__ = ["Transport", "InProcessBroker", "InProcessTransport", "with_timeout", "cancel_and_wait"]


async def with_timeout(aw, timeout: float | None, what: str):
    """Await ``aw``; past ``timeout`` seconds raise :class:`BusTimeout` naming ``what``.

    Only this deadline is relabelled: a :class:`BusTimeout` (or any other error) raised inside
    ``aw`` propagates as it is, so an inner publish timeout is not mistaken for the caller's.
    """
    task = asyncio.ensure_future(aw)
    try:
        done, _ = await asyncio.wait({task}, timeout=timeout)
    except BaseException:
        task.cancel()
        raise
    if not done:
        await cancel_and_wait(task)
        raise BusTimeout(f"{what} did not finish within {timeout} s")
    return task.result()


async def cancel_and_wait(task: asyncio.Future) -> None:
    """Cancel ``task`` and wait until it is done, cancelling again if it swallowed the request
    (an ``asyncio.wait_for`` inside it can, on Python 3.11); its own error is not raised."""
    while not task.done():
        task.cancel()
        await asyncio.wait({task}, timeout=1.0)
    with contextlib.suppress(asyncio.CancelledError, Exception):
        task.result()


class Transport(Protocol):
    """One connection to a bus (a Protocol: implementations take their own constructor ``args``
    and ``kwargs``).

    ``publish(topic, payload, retain=, timeout=)`` sends bytes (QoS 1, ``retain`` keeps the last
    one on the topic, past ``timeout`` seconds :class:`BusTimeout`), ``subscribe(*topics,
    timeout=)`` adds topic filters, ``messages()`` yields ``(topic, payload)``.
    """

    async def __aenter__(self) -> Transport: ...

    async def __aexit__(self, *exc: object) -> None: ...

    async def publish(self, topic: str, payload: bytes, *, retain: bool = False,
                      timeout: float | None = 10.0) -> None:
        """Send ``payload`` to ``topic`` (``retain`` keeps it for later subscribers) within ``timeout``."""

    async def subscribe(self, *topics: str, timeout: float | None = 10.0) -> None:
        """Add the filters ``topics`` within ``timeout``."""

    def messages(self, *, with_retain: bool = False) -> AsyncIterator[tuple]:
        """``(topic, payload)`` as they arrive (``(topic, payload, retained)`` with ``with_retain``:
        whether the broker delivered a retained copy); raises :class:`BusClosed` when the link is lost."""


class InProcessBroker:
    """Topics, retained messages and subscribers inside one event loop.

    ``acl(user, topic, write) -> bool`` refuses a publish or a subscription (silently dropped,
    as mosquitto does for a denied publish); ``None`` allows everything.
    """

    def __init__(self, *, acl: Callable[[str, str, bool], bool] | None = None) -> None:
        self.acl = acl
        self.retained: dict[str, bytes] = {}
        self._clients: set[InProcessTransport] = set()
        self.dropped = 0

    def client(self, user: str) -> InProcessTransport:
        """A new (unconnected) transport that acts as ``user``."""
        return InProcessTransport(self, user)

    def disconnect_all(self) -> None:
        """Drop every connection (a broker restart, for tests)."""
        for c in list(self._clients):
            c._lost()

    def _allowed(self, user: str, topic: str, write: bool) -> bool:
        ok = self.acl is None or self.acl(user, topic, write)
        if not ok:
            self.dropped += 1
        return ok

    def _route(self, sender: str, topic: str, payload: bytes, retain: bool) -> None:
        if not self._allowed(sender, topic, True):
            return
        if retain:
            self.retained[topic] = payload
        for c in list(self._clients):
            if any(topic_matches(p, topic) for p in c._subs):
                c._queue.put_nowait((topic, payload, False))


class InProcessTransport:
    """A connection to the :class:`InProcessBroker` ``broker`` as ``user``."""

    def __init__(self, broker: InProcessBroker, user: str) -> None:
        self.broker = broker
        self.user = user
        self._subs: list[str] = []
        self._queue: asyncio.Queue[tuple[str, bytes, bool] | None] = asyncio.Queue()
        self._open = False

    async def __aenter__(self) -> InProcessTransport:
        if self._open:
            raise RuntimeError("this transport is already connected (it is not re-entrant)")
        self._open = True
        self.broker._clients.add(self)
        return self

    async def __aexit__(self, *exc: object) -> None:
        self._open = False
        self.broker._clients.discard(self)

    def _lost(self) -> None:
        self._open = False
        self.broker._clients.discard(self)
        self._queue.put_nowait(None)

    def _check(self) -> None:
        if not self._open:
            raise BusClosed("in-process transport is not connected")

    async def publish(self, topic: str, payload: bytes, *, retain: bool = False, timeout: float | None = 10.0) -> None:
        """Route ``payload`` to the subscribers of ``topic`` (kept if ``retain``); ``timeout`` is unused."""
        self._check()
        self.broker._route(self.user, topic, bytes(payload), retain)
        await asyncio.sleep(0)

    async def subscribe(self, *topics: str, timeout: float | None = 10.0) -> None:
        """Add the filters ``topics`` (retained matches are delivered at once); ``timeout`` is unused."""
        self._check()
        for t in topics:
            if self.broker._allowed(self.user, t, False):
                self._subs.append(t)
                for rt, payload in self.broker.retained.items():
                    if topic_matches(t, rt):
                        self._queue.put_nowait((rt, payload, True))

    async def messages(self, *, with_retain: bool = False) -> AsyncIterator[tuple]:
        """``(topic, payload)`` as routed, or ``(topic, payload, retained)`` ``with_retain``."""
        while True:
            item = await self._queue.get()
            if item is None:
                raise BusClosed("in-process connection lost")
            yield item if with_retain else item[:2]
