"""An operator on the bus: a replica of the ANSP state, its RFTT cost map, and the planner.

``async with OperatorClient(...) as op: plan = await op.plan(start, goal, t0)`` plans on the
replica, asks the ANSP to accept the plan (naming the seq it was planned on), and replans
automatically when the ANSP says the plan is stale, up to ``max_retries`` times.

A background task owns the connection: it applies events to the replica (dropping duplicates,
holding events behind a gap and asking the ANSP for the missing ones), resolves replies by
request id, and after a reconnect resynchronises and re-sends the requests still in flight
(the ANSP answers a repeated request idempotently).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
from collections.abc import Callable
from contextlib import AbstractAsyncContextManager

from mission.params import PlannerParams
from mission.planners import Operation, Plan, plan_operation
from mission.scenario import Scenario
from utm_gcs.ansp.errors import LedgerError, PlanRejected, SchemaError, StoreError
from utm_gcs.io.errors import BusClosed, BusRefused, BusTimeout
from utm_gcs.ansp.ledger import snapshot_origin
from utm_gcs.ansp.messages import (Accepted, ErrorReply, EventBatch, Marked, PlanRequest, Rejected, Released,
                                   ReleaseRequest, Reply, SyncRequest, decode_reply, encode)
from utm_gcs.ansp.replica import Replica
from utm_gcs.io.bus import Transport, with_timeout
from utm_gcs.io.topics import Topics

__all__ = ["OperatorClient"]

log = logging.getLogger("utm_gcs.operator")

_RETRY = ("stale", "too-old", "future")


class OperatorClient:
    """A planning client of one ANSP.

    Parameters
    ----------
    connect : callable returning a transport (an async context manager)
    scenario : Scenario
        The airspace configuration (must match the ANSP's).
    name : str
        The operator identity (its request and reply topics).
    topics : Topics
    planner : {"exact", "greedy"}
    planner_params : PlannerParams or None
        Default: the scenario's.
    max_retries : int
        How many times a stale plan is replanned before :class:`PlanRejected` is raised.
    checksum_every : int
        The ANSP's checksum period.
    reconnect_s : float
        Pause before reconnecting.
    nudge_s : float
        Re-send a request (or a sync) that got no answer within this many seconds.
    """

    def __init__(self, connect: Callable[[], AbstractAsyncContextManager[Transport]], scenario: Scenario, name: str,
                 topics: Topics, *, planner: str = "exact", planner_params: PlannerParams | None = None,
                 max_retries: int = 30, checksum_every: int = 10, reconnect_s: float = 0.2,
                 nudge_s: float = 3.0) -> None:
        self.connect = connect
        self.scenario = scenario
        self.name = name
        self.topics = topics
        self.planner = planner
        self.pp = planner_params or scenario.planner
        self.max_retries = int(max_retries)
        self.reconnect_s = float(reconnect_s)
        self.nudge_s = float(nudge_s)
        self.replica = Replica(scenario, checksum_every=checksum_every)
        self.marked: asyncio.Queue[Marked] = asyncio.Queue()
        # error replies to raw messages and to syncs (the newest 1000; the watchdog re-asks a sync)
        self.errors: asyncio.Queue[ErrorReply] = asyncio.Queue(maxsize=1000)
        self.stale_rejections = 0
        self.nudges = 0  # requests or syncs repeated by the watchdog
        self.connections = 0
        self._ids = itertools.count(1)
        self._pending: dict[str, tuple[asyncio.Future[Reply], bytes]] = {}
        self._changed = asyncio.Condition()
        self._bus: Transport | None = None
        self._connected = asyncio.Event()
        self._caught_up = asyncio.Event()  # the first sync after (re)connecting has been answered
        self._task: asyncio.Task[None] | None = None
        self._failure: BaseException | None = None
        self._sync_sent_for = -1
        self._abandoned: set[str] = set()  # ops whose plan() gave up while a request was out

    # -- lifecycle ------------------------------------------------------------------------------
    async def __aenter__(self) -> OperatorClient:
        if self._task is not None:
            raise RuntimeError("OperatorClient is already running (not re-entrant)")
        self._task = asyncio.create_task(self._run(), name=f"operator-{self.name}")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            except (LedgerError, StoreError, BusRefused) as failure:
                if failure is not self._failure:
                    raise
                # already raised to every caller that waited on this client
            finally:
                self._task = None

    async def wait_synced(self, seq: int = 0, *, timeout: float | None = 30.0) -> None:
        """Wait until connected and the replica has applied every event up to ``seq`` (no gap open);
        past ``timeout`` seconds raise :class:`BusTimeout`."""
        async def synced() -> None:
            if self._failure is not None:
                raise self._failure
            await self._caught_up.wait()
            async with self._changed:
                await self._changed.wait_for(lambda: self._failure is not None or
                                             (self.replica.seq >= seq and self.replica.gap is None))
            if self._failure is not None:
                raise self._failure
        await with_timeout(synced(), timeout, f"{self.name}: sync to seq {seq}")

    # -- the API --------------------------------------------------------------------------------
    async def plan(self, start: tuple[int, int], goal: tuple[int, int], t0: int, *, op_id: str | None = None,
                   timeout: float | None = 60.0) -> Plan:
        """Plan an operation from cell ``start`` at step ``t0`` to cell ``goal`` and have the ANSP
        accept it as ``op_id`` (default ``<name>-<n>``); returns the accepted plan.

        ``timeout`` is the one deadline of the whole request: re-sends (same request id, so the
        same answer) and stale replans included. Past it :class:`BusTimeout` is raised, and if the
        ANSP accepts the plan later anyway, this client releases it (``aborted``) as soon as its
        replica shows it. An operation the replica already holds as ours (accepted before a
        restart) is returned as it is, planner ``"resumed"`` (its cost is not known: NaN).

        Raises :class:`~mission.errors.PlanningError` when no plan exists on the replica,
        :class:`PlanRejected` when the ANSP refuses it (or it stayed stale ``max_retries``
        times), :class:`BusTimeout` past ``timeout``.
        """
        op = Operation(op_id or f"{self.name}-{next(self._ids)}", t0, start, goal)
        try:
            return await with_timeout(self._plan(op), timeout, f"{self.name}: plan {op.op_id}")
        except BusTimeout:
            # The ANSP may still accept a request we sent: once our replica shows it as ours, we
            # release it (reason aborted) rather than leave a reservation nobody flies.
            self._abandoned.add(op.op_id)
            await self._release_abandoned()
            raise

    def _resumed(self, op_id: str) -> Plan | None:
        """Our own live operation ``op_id`` as the replica holds it (accepted before a restart)."""
        rec = self.replica.ledger.ops.get(op_id)
        if rec is None or rec.owner != self.name:
            return None
        # the cost (6) it had on the map it was planned on is not known here
        return Plan(op_id, rec.cells.copy(), float("nan"), "resumed")

    async def _plan(self, op: Operation) -> Plan:
        need = 0
        for attempt in range(1, self.max_retries + 2):
            await self._catch_up(need)
            resumed = self._resumed(op.op_id)
            if resumed is not None:
                return resumed
            plan = plan_operation(self.replica.ledger.costmap, op, self.planner, self.pp)
            reply = await self._request(PlanRequest(self._req_id(), op.op_id, self.replica.seq, plan.cells))
            if isinstance(reply, Accepted):
                await self._catch_up(reply.seq)  # the replica then holds our own plan
                return plan
            if isinstance(reply, Rejected) and reply.reason in _RETRY:
                self.stale_rejections += 1
                need = reply.seq
                continue
            if isinstance(reply, Rejected) and reply.reason == "duplicate-op":
                await self._catch_up(reply.seq)  # ours after all (accepted before a restart)?
                resumed = self._resumed(op.op_id)
                if resumed is not None:
                    return resumed
            raise _rejection(reply, op.op_id, attempt)
        raise PlanRejected(f"{op.op_id}: still stale after {self.max_retries} replans", reason="stale",
                           attempts=self.max_retries + 1)

    async def release(self, op_id: str, reason: str = "completed", *, timeout: float | None = 30.0) -> int:
        """Release our operation ``op_id`` (``reason`` completed or aborted); returns the seq of its
        release event. Raises :class:`PlanRejected` if refused, :class:`BusTimeout` past ``timeout``."""
        reply = await with_timeout(self._request(ReleaseRequest(self._req_id(), op_id, reason)), timeout,
                                   f"{self.name}: release {op_id}")
        if not isinstance(reply, Released):
            raise _rejection(reply, op_id, 1)
        return reply.seq

    async def send_raw(self, payload: bytes, *, topic: str | None = None, timeout: float | None = 10.0) -> None:
        """Publish ``payload`` as it is to ``topic`` (default: our request topic) within ``timeout``;
        for tests of the ANSP's input checks and of the broker's ACL."""
        await with_timeout(self._connected.wait(), timeout, f"{self.name}: connect")
        assert self._bus is not None
        await self._bus.publish(topic or self.topics.requests(self.name), payload, timeout=timeout)

    def _req_id(self) -> str:
        return f"{self.name}.{next(self._ids)}"

    async def _request(self, req: PlanRequest | ReleaseRequest | SyncRequest) -> Reply:
        fut: asyncio.Future[Reply] = asyncio.get_running_loop().create_future()
        payload = encode(req)
        self._pending[req.req_id] = (fut, payload)
        try:
            while True:
                await self._connected.wait()
                if self._bus is not None:
                    # a lost link re-sends after the reconnect, a slow PUBACK on the next nudge:
                    # neither ends the request (only the caller's deadline does)
                    with contextlib.suppress(BusClosed, BusTimeout):
                        await self._bus.publish(self.topics.requests(self.name), payload)
                try:
                    # shield: a slow answer must not cancel the future we keep waiting on;
                    # asyncio.timeout, not wait_for, which can swallow a cancellation on 3.11
                    async with asyncio.timeout(self.nudge_s):
                        return await asyncio.shield(fut)
                except TimeoutError:
                    self.nudges += 1
                    log.info("%s: no answer to %s within %.1f s; asking again", self.name, req.req_id, self.nudge_s)
        finally:
            self._pending.pop(req.req_id, None)

    async def _catch_up(self, seq: int) -> None:
        """Wait until the replica reaches ``seq``; ask the ANSP for the events again if that takes long
        (a watchdog: nothing should be lost on QoS 1, but waiting forever is never the answer)."""
        while True:
            try:
                await self.wait_synced(seq, timeout=self.nudge_s)
                return
            except BusTimeout:
                self.nudges += 1
                if self._bus is not None:
                    self._sync_sent_for = -1
                    with contextlib.suppress(BusClosed):
                        await self._sync(self._bus)

    # -- the connection ---------------------------------------------------------------------------
    async def _run(self) -> None:
        while True:
            try:
                async with self.connect() as bus:
                    await bus.subscribe(self.topics.events, self.topics.snapshot, self.topics.replies(self.name))
                    self._bus = bus
                    self.connections += 1
                    self._connected.set()
                    self._sync_sent_for = -1
                    await self._sync(bus)
                    for _, payload in list(self._pending.values()):
                        await bus.publish(self.topics.requests(self.name), payload)
                    async for topic, payload in bus.messages():
                        await self._dispatch(bus, topic, payload)
            except (LedgerError, StoreError, BusRefused) as exc:
                # a replica that cannot follow the log must not plan; a broker that refuses our
                # credentials will refuse them again. Both before OSError: StoreError is one.
                self._failure = exc
                async with self._changed:
                    self._changed.notify_all()
                for fut, _ in self._pending.values():
                    if not fut.done():
                        fut.set_exception(exc)
                raise
            except (BusClosed, BusTimeout, OSError) as exc:
                log.info("%s: bus connection lost (%s); reconnecting", self.name, exc)
            finally:
                self._connected.clear()
                if self._failure is None:
                    self._caught_up.clear()
                else:
                    self._caught_up.set()  # let every waiter through to see the failure
                self._bus = None
            await asyncio.sleep(self.reconnect_s)

    async def _sync(self, bus: Transport) -> None:
        since = self.replica.seq
        if since != self._sync_sent_for:
            self._sync_sent_for = since
            await bus.publish(self.topics.requests(self.name), encode(SyncRequest(self._req_id(), since)))

    async def _dispatch(self, bus: Transport, topic: str, payload: bytes) -> None:
        rep = self.replica
        before = rep.seq
        if topic == self.topics.events:
            try:
                rep.receive_event(payload)
            except SchemaError as exc:
                log.warning("%s: unreadable event dropped: %s", self.name, exc)
            if rep.gap is not None:
                await self._sync(bus)
        elif topic == self.topics.snapshot:
            # A fresh snapshot also says "the ANSP is (re)connected at seq": what we sent while it
            # was away is lost, so ask again (a repeated request gets the same answer).
            try:
                snapshot_origin(payload)
            except StoreError as exc:
                log.warning("%s: unreadable snapshot ignored: %s", self.name, exc)
                return
            # another configuration (StoreError) or an ANSP restarted on another log
            # (IncarnationChanged) stops this operator, loudly
            seq = rep.follow(payload)
            if rep.seq == 0 and seq > 0:
                rep.load_snapshot(payload)
            # caught up is only ever said by a sync reply (the retained snapshot may be old), so
            # ask again unless already caught up to it; a sync sent before the ANSP was there is lost
            if seq > rep.seq or rep.gap is not None or not self._caught_up.is_set():
                self._sync_sent_for = -1
                await self._sync(bus)
            for _, pending in list(self._pending.values()):
                await bus.publish(self.topics.requests(self.name), pending)
        else:
            try:
                reply = decode_reply(payload)
            except SchemaError as exc:
                log.warning("%s: unreadable reply dropped: %s", self.name, exc)
                return
            if isinstance(reply, EventBatch):
                for ev in reply.events:
                    rep.receive_event(ev)
                if not reply.more and rep.drop_beyond(reply.last_seq):
                    log.warning("%s: dropped held-back events after seq %d, the ANSP's last", self.name,
                                reply.last_seq)
                self._sync_sent_for = -1
                if reply.more or rep.gap is not None or rep.seq < reply.last_seq:
                    await self._sync(bus)
                else:
                    self._caught_up.set()
                    async with self._changed:
                        self._changed.notify_all()
            elif isinstance(reply, Marked):
                self.marked.put_nowait(reply)
            else:
                entry = self._pending.get(reply.req_id or "")
                if entry is not None and not entry[0].done():
                    entry[0].set_result(reply)
                elif isinstance(reply, ErrorReply):
                    if self.errors.full():
                        self.errors.get_nowait()
                    self.errors.put_nowait(reply)
        if rep.seq != before:
            async with self._changed:
                self._changed.notify_all()
            if self._abandoned:
                await self._release_abandoned()

    async def _release_abandoned(self) -> None:
        """Send a release (aborted) for each abandoned operation the replica shows as ours."""
        for op_id in [op for op in self._abandoned if self._resumed(op) is not None]:
            if self._bus is None:
                return  # after the reconnect's sync the replica changes again and we come back here
            log.warning("%s: releasing %s, accepted after its plan() gave up", self.name, op_id)
            try:
                await self._bus.publish(self.topics.requests(self.name),
                                        encode(ReleaseRequest(self._req_id(), op_id, "aborted")))
            except (BusClosed, BusTimeout):
                return
            self._abandoned.discard(op_id)


def _rejection(reply: Reply, op_id: str, attempts: int) -> PlanRejected:
    if isinstance(reply, Rejected):
        return PlanRejected(f"{op_id}: rejected by the ANSP ({reply.reason}): {reply.detail}", reason=reply.reason,
                            detail=reply.detail, attempts=attempts)
    if isinstance(reply, ErrorReply):
        return PlanRejected(f"{op_id}: the ANSP could not read the request ({reply.code}): {reply.detail}",
                            reason=reply.code, detail=reply.detail, attempts=attempts)
    return PlanRejected(f"{op_id}: unexpected reply {reply!r}", reason="unexpected", attempts=attempts)
