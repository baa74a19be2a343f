"""The ANSP service on a bus: receive requests, persist, broadcast events, reply.

For each request the order is: :class:`~utm_gcs.ansp.service.AnspService` decides and commits
the events to disk, then the events go to ``/events`` and the replies to ``/replies/<op>``.
Publications wait in an outbox until the broker acknowledged them (QoS 1), so a lost connection
re-sends them after reconnecting (replicas drop duplicates by seq). After every (re)connect the
retained snapshot is refreshed, which tells replicas the latest seq so they can resync.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
from collections.abc import Callable
from contextlib import AbstractAsyncContextManager

from utm_gcs.ansp.errors import BusClosed, BusTimeout, StoreError
from utm_gcs.ansp.machine import Outcome
from utm_gcs.ansp.messages import ErrorReply, encode
from utm_gcs.ansp.service import AnspService
from utm_gcs.io.bus import Transport
from utm_gcs.io.topics import Topics

__all__ = ["AnspRunner"]

log = logging.getLogger("utm_gcs.ansp")


class AnspRunner:
    """Runs an :class:`AnspService` on a bus until cancelled.

    Parameters
    ----------
    service : AnspService
    connect : callable returning a transport (an async context manager)
    topics : Topics
    snapshot_every : int
        Refresh the retained snapshot after this many events.
    reconnect_s : float
        Pause before reconnecting after the link dropped.
    """

    def __init__(self, service: AnspService, connect: Callable[[], AbstractAsyncContextManager[Transport]],
                 topics: Topics, *, snapshot_every: int = 200, reconnect_s: float = 0.2) -> None:
        self.service = service
        self.connect = connect
        self.topics = topics
        self.snapshot_every = int(snapshot_every)
        self.reconnect_s = float(reconnect_s)
        self.ready = asyncio.Event()
        self.connections = 0
        self.errors = 0
        #: payload bytes received (requests) and published, by kind: events, replies, snapshot
        self.bytes_in = 0
        self.bytes_out: dict[str, int] = {"events": 0, "replies": 0, "snapshot": 0}
        self.messages_in = 0
        self._outbox: collections.deque[tuple[str, bytes, bool]] = collections.deque()
        self._snap_seq = -1
        self._bus: Transport | None = None
        self._lock = asyncio.Lock()

    async def run(self) -> None:
        """Serve forever (reconnecting); cancel the task to stop."""
        while True:
            try:
                async with self.connect() as bus:
                    await self._serve(bus)
            except StoreError:
                raise  # the disk failed: stop (a supervisor restarts us from what is on disk)
            except (BusClosed, BusTimeout, OSError) as exc:
                self.ready.clear()
                self._bus = None
                log.warning("ANSP bus connection lost (%s); reconnecting", exc)
                await asyncio.sleep(self.reconnect_s)

    async def _serve(self, bus: Transport) -> None:
        await bus.subscribe(self.topics.all_requests)
        self._snap_seq = -1
        self._queue_snapshot()
        await self._flush(bus)
        self._bus = bus
        self.connections += 1
        self.ready.set()
        async for topic, payload in bus.messages():
            sender = self.topics.sender_of(topic)
            if sender is None:
                continue
            self.bytes_in += len(payload)
            self.messages_in += 1
            self._enqueue(self.service.receive(sender, payload))
            await self._flush(bus)

    def _enqueue(self, out: Outcome) -> None:
        for ev in out.events:
            self._outbox.append((self.topics.events, encode(ev), False))
        for who, reply in out.replies:
            if isinstance(reply, ErrorReply):
                self.errors += 1
                log.warning("bad message from %s: %s %s", who, reply.code, reply.detail)
            self._outbox.append((self.topics.replies(who), encode(reply), False))
        if self.service.seq - self._snap_seq >= self.snapshot_every:
            self._queue_snapshot()

    def _queue_snapshot(self) -> None:
        self._outbox.append((self.topics.snapshot, self.service.snapshot(), True))
        self._snap_seq = self.service.seq

    async def _flush(self, bus: Transport) -> None:
        async with self._lock:  # one flusher at a time, so nothing is published twice
            while self._outbox:
                # Publish the whole batch at once: the client sends the packets in call order (so
                # events stay in seq order) and we wait for all the PUBACKs together. Only after all
                # were acknowledged do they leave the outbox; on failure all are sent again later
                # (receivers drop duplicates by seq and request id).
                batch = list(self._outbox)
                await asyncio.gather(*(bus.publish(t, p, retain=r, timeout=10.0) for t, p, r in batch))
                for topic, payload, retain in batch:
                    self._outbox.popleft()
                    kind = "snapshot" if retain else ("events" if topic == self.topics.events else "replies")
                    self.bytes_out[kind] += len(payload)

    async def update_zones(self, boxes) -> int:
        """Apply the zone ``boxes`` of a local SDSP update; returns its seq (published now, or after reconnecting)."""
        await self._local(self.service.update_zones(tuple(boxes)))
        return self.service.seq

    async def expire(self, now_step: int) -> int:
        """Release the operations that ended before ``now_step``; returns how many."""
        return len((await self._local(self.service.expire(now_step))).events)

    async def expire_loop(self, plan_clock: Callable[[], float], *, every_s: float = 5.0) -> None:
        """Every ``every_s`` seconds release (reason ``expired``) the operations whose last step is
        before the current step of the plan clock: ``plan_clock()`` returns plan-clock seconds
        (``grid.epoch_s + k * dt_s`` is step k). Runs until cancelled."""
        grid = self.service.ansp.scenario.grid
        while True:
            await asyncio.sleep(every_s)
            now_step = int(math.floor(float(grid.time_to_step(plan_clock()))))
            n = await self.expire(now_step)
            if n:
                log.info("released %d operations that ended before step %d", n, now_step)

    async def _local(self, out: Outcome) -> Outcome:
        self._enqueue(out)
        if self._bus is not None:
            await self._flush(self._bus)
        return out
