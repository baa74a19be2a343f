"""The ANSP service on a bus: a pipelined sequencer.

Three stages run at once, joined by lists in memory:

1. *decide*: each request read from ``requests/+`` is decided at once, in arrival order, against
   the in-memory ledger (:meth:`AnspService.decide`; the decision order and the stale rule are
   those of :class:`~utm_gcs.ansp.machine.Ansp`). Reading never waits for the disk or the broker.
2. *commit*: everything decided since the last commit is made durable in one store transaction
   (one fsync for the batch, sqlite or PostgreSQL), in a worker thread while stage 1 goes on deciding.
3. *publish*: only then do its events (to ``/events``, in seq order), replies (``/replies/<op>``)
   and any due snapshot (retained) enter the outbox. The publisher sends the whole outbox at
   once and waits for the PUBACKs together (QoS 1); an entry leaves the outbox only when
   acknowledged, so a lost connection re-sends it after reconnecting (replicas drop duplicate
   events by seq, operators duplicate replies by request id).

So no reply leaves before its events are on disk, and a dead broker is noticed by the reader at
once, whatever is in flight. A store failure stops :meth:`AnspRunner.run` with
:class:`~utm_gcs.ansp.errors.StoreError` at once (the memory is then ahead of the disk: a
supervisor restarts the ANSP from what is on disk), except a database out of reach
(:class:`~utm_gcs.ansp.errors.StoreUnavailable`), whose commit is retried for ``store_retry_s``;
so does a broker that refuses the ANSP's credentials (:class:`~utm_gcs.io.errors.BusRefused`).
After every (re)connect the retained snapshot is refreshed, which tells replicas the latest seq
so they can resync. Retained requests (left on a request topic by a client) are ignored: they
would be re-run at every reconnect.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
import time
from collections.abc import Callable
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field

from utm_gcs.ansp.errors import StoreError, StoreUnavailable
from utm_gcs.io.errors import BusClosed, BusRefused, BusTimeout
from utm_gcs.ansp.machine import Outcome
from utm_gcs.ansp.messages import ErrorReply, encode
from utm_gcs.ansp.service import AnspService
from utm_gcs.io.bus import Transport, cancel_and_wait
from utm_gcs.io.topics import Topics

__all__ = ["AnspRunner"]

log = logging.getLogger("utm_gcs.ansp")


@dataclass
class _Decided:
    """What stage 1 produced and stage 2 must make durable: the outcomes, the store's due
    snapshot, the bus snapshot to publish, and futures waiting for it to be durable."""

    outcomes: list[Outcome] = field(default_factory=list)
    stored: tuple[int, bytes] | None = None
    published: bytes | None = None
    waiters: list[asyncio.Future[None]] = field(default_factory=list)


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
    publish_timeout_s : float
        A batch of publications not acknowledged within this many seconds ends the connection
        (it is then re-sent on the next one).
    store_retry_s : float
        How long a commit is retried while the store's database is unreachable
        (:class:`StoreUnavailable`) before the runner stops with :class:`StoreError`. Meanwhile
        requests are still decided, but nothing is answered until its events are stored.
    """

    def __init__(self, service: AnspService, connect: Callable[[], AbstractAsyncContextManager[Transport]],
                 topics: Topics, *, snapshot_every: int = 200, reconnect_s: float = 0.2,
                 publish_timeout_s: float = 10.0, store_retry_s: float = 30.0) -> None:
        self.service = service
        self.connect = connect
        self.topics = topics
        self.snapshot_every = int(snapshot_every)
        self.reconnect_s = float(reconnect_s)
        self.publish_timeout_s = float(publish_timeout_s)
        self.store_retry_s = float(store_retry_s)
        self.store_outages = 0  # times the store's database was unreachable (then back)
        self.ready = asyncio.Event()
        self.connections = 0
        self.errors = 0
        #: payload bytes received (requests) and published, by kind: events, replies, snapshot
        self.bytes_in = 0
        self.bytes_out: dict[str, int] = {"events": 0, "replies": 0, "snapshot": 0}
        self.messages_in = 0
        self.commits = 0  # transactions (fsyncs) of stage 2
        self.retained_ignored = 0
        self._decided = _Decided()
        self._wake_commit = asyncio.Event()
        self._wake_publish = asyncio.Event()
        self._outbox: collections.deque[tuple[str, bytes, bool]] = collections.deque()
        self._snap_seq = -1
        self._bus: Transport | None = None

    async def run(self) -> None:
        """Serve forever (reconnecting); cancel the task to stop. Raises :class:`StoreError` when
        the disk fails and :class:`BusRefused` when the broker refuses our credentials."""
        committer = asyncio.create_task(self._commit_loop(), name="ansp-commit")
        connection: asyncio.Task[None] | None = None
        try:
            while True:
                connection = asyncio.create_task(self._connection(), name="ansp-connection")
                done, _ = await asyncio.wait({connection, committer}, return_when=asyncio.FIRST_COMPLETED)
                if committer in done:
                    await _cancel(connection)
                    committer.result()  # raises the store's error
                    raise StoreError("the ANSP's commit stage stopped")
                self.ready.clear()
                self._bus = None
                exc = connection.exception()
                if exc is None or isinstance(exc, (StoreError, BusRefused)):
                    raise exc or BusClosed("the ANSP's connection ended")
                if not isinstance(exc, (BusClosed, BusTimeout, OSError)):
                    raise exc
                log.warning("ANSP bus connection lost (%s); reconnecting", exc)
                await asyncio.sleep(self.reconnect_s)
        finally:
            if connection is not None:
                await _cancel(connection)
            await _cancel(committer)

    # -- stage 1: read and decide -----------------------------------------------------------------
    async def _connection(self) -> None:
        async with self.connect() as bus:
            await bus.subscribe(self.topics.all_requests)
            self._snap_seq = -1  # a fresh retained snapshot tells every replica where we are
            snapshot_durable: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self._decide(Outcome()).waiters.append(snapshot_durable)
            publisher = asyncio.create_task(self._publish_loop(bus, snapshot_durable), name="ansp-publish")
            reader = asyncio.create_task(self._read(bus), name="ansp-read")
            self._bus = bus
            self.connections += 1
            try:
                done, _ = await asyncio.wait({publisher, reader}, return_when=asyncio.FIRST_COMPLETED)
                for task in done:
                    task.result()
            finally:
                self._bus = None
                self.ready.clear()
                await _cancel(publisher)
                await _cancel(reader)

    async def _read(self, bus: Transport) -> None:
        async for topic, payload, retained in bus.messages(with_retain=True):
            sender = self.topics.sender_of(topic)
            if sender is None:
                continue
            if retained:  # left on the topic by a client: a stale copy, re-delivered at every connect
                self.retained_ignored += 1
                continue
            self.bytes_in += len(payload)
            self.messages_in += 1
            self._decide(self.service.decide(sender, payload, time.monotonic()))

    def _decide(self, out: Outcome) -> _Decided:
        d = self._decided
        d.outcomes.append(out)
        stored = self.service.snapshot_due()
        if stored is not None:
            d.stored = stored
        if self.service.seq - self._snap_seq >= self.snapshot_every or self._snap_seq < 0:
            d.published = stored[1] if stored is not None else self.service.snapshot()
            self._snap_seq = self.service.seq
        self._wake_commit.set()
        return d

    # -- stage 2: commit ------------------------------------------------------------------------
    async def _commit_loop(self) -> None:
        while True:
            await self._wake_commit.wait()
            self._wake_commit.clear()
            d, self._decided = self._decided, _Decided()
            events = [ev for out in d.outcomes for ev in out.events]
            if events or d.stored is not None:
                try:
                    await self._commit(events, d.stored)
                except BaseException as exc:
                    for w in d.waiters + self._decided.waiters:
                        if not w.done():
                            w.set_exception(exc if isinstance(exc, Exception) else StoreError("commit cancelled"))
                    raise
                self.commits += 1
            for out in d.outcomes:
                self._enqueue(out)
            if d.published is not None:
                self._outbox.append((self.topics.snapshot, d.published, True))
            for w in d.waiters:
                if not w.done():
                    w.set_result(None)
            self._wake_publish.set()

    async def _commit(self, events: list, stored: tuple[int, bytes] | None) -> None:
        """Commit one batch, retrying (bounded by ``store_retry_s``, pauses from 50 ms doubling to
        1 s) while the database is unreachable."""
        deadline: float | None = None
        pause = 0.05
        while True:
            try:
                await asyncio.to_thread(self.service.commit, events, stored)
            except StoreUnavailable as exc:
                now = time.monotonic()
                if deadline is None:
                    deadline = now + self.store_retry_s
                    self.store_outages += 1
                    log.error("%s; nothing is answered until it is stored: retrying for up to %g s", exc,
                              self.store_retry_s)
                if now >= deadline:
                    raise StoreError(f"{exc}; still unreachable after {self.store_retry_s:g} s of retries: the ANSP "
                                     "stops (every answer it gave is stored)") from exc
                await asyncio.sleep(min(pause, max(deadline - now, 0.0)))
                pause = min(pause * 2, 1.0)
                continue
            if deadline is not None:
                log.warning("the event store is back: events %s committed", f"{events[0].seq}..{events[-1].seq}"
                            if events else "(none, a snapshot)")
            return

    def _enqueue(self, out: Outcome) -> None:
        for ev in out.events:
            self._outbox.append((self.topics.events, encode(ev), False))
        for who, reply in out.replies:
            if isinstance(reply, ErrorReply):
                self.errors += 1
                log.warning("bad message from %s: %s %s", who, reply.code, reply.detail)
            self._outbox.append((self.topics.replies(who), encode(reply), False))

    # -- stage 3: publish -----------------------------------------------------------------------
    async def _publish_loop(self, bus: Transport, snapshot_durable: asyncio.Future[None]) -> None:
        while True:
            if not self._outbox:
                if not self.ready.is_set() and snapshot_durable.done():
                    self.ready.set()  # the snapshot of this connection is out
                self._wake_publish.clear()
                await self._wake_publish.wait()
                continue
            # The client sends the packets in call order (so events stay in seq order) and we wait
            # for all the PUBACKs together; only acknowledged entries leave the outbox, and on
            # failure the whole batch is sent again on the next connection (receivers drop
            # duplicates by seq and request id).
            batch = [self._outbox[n] for n in range(min(len(self._outbox), 2000))]
            try:
                # asyncio.timeout, not wait_for: on Python 3.11 wait_for can swallow a cancellation
                # that meets the gather's end, and this task then never stops
                async with asyncio.timeout(self.publish_timeout_s):
                    await asyncio.gather(*(bus.publish(t, p, retain=r, timeout=None) for t, p, r in batch))
            except TimeoutError:
                raise BusTimeout(
                    f"{len(batch)} publications not acknowledged within {self.publish_timeout_s:g} s"
                ) from None
            for topic, payload, retain in batch:
                self._outbox.popleft()
                kind = "snapshot" if retain else ("events" if topic == self.topics.events else "replies")
                self.bytes_out[kind] += len(payload)

    # -- local inputs ---------------------------------------------------------------------------
    async def update_zones(self, boxes) -> int:
        """Apply the zone ``boxes`` of a local SDSP update; returns its seq once it is durable (it is
        published now, or after reconnecting)."""
        await self._local(self.service.ansp.update_zones(tuple(boxes)))
        return self.service.seq

    async def expire(self, now_step: int) -> int:
        """Release the operations that ended before ``now_step``; returns how many."""
        return len((await self._local(self.service.ansp.expire(now_step))).events)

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
        durable: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._decide(out).waiters.append(durable)
        await durable
        return out


async def _cancel(task: asyncio.Task) -> None:
    """Cancel ``task`` and wait for it (its own error, if it already failed, is left to the caller)."""
    await cancel_and_wait(task)
