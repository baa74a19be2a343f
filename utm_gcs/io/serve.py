"""What the ``utm-gcs ansp`` and ``utm-gcs operator`` commands run (asyncio entry points)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import secrets
import signal
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field
from typing import Any, TextIO

from mission.errors import PlanningError
from mission.metrics import airspace_metrics
from mission.planners import Operation
from mission.scenario import Scenario
from utm_gcs.ansp.errors import AnspError, Fenced, StoreError, StoreUnavailable
from utm_gcs.io.errors import BusError, BusTimeout
from utm_gcs.ansp.ledger import checksum, fingerprint
from utm_gcs.ansp.machine import AnspConfig
from utm_gcs.ansp.service import AnspService
from utm_gcs.ansp.store import open_store
from utm_gcs.io.ansp_runner import AnspRunner
from utm_gcs.io.bus import InProcessBroker, Transport, cancel_and_wait
from utm_gcs.io.mqtt import MqttSettings, MqttTransport
from utm_gcs.io.operator import OperatorClient
from utm_gcs.io.topics import Topics, acl_allows

__all__ = ["serve_ansp", "run_operators", "OperatorsResult", "failure_reason", "LeaseTimes"]

log = logging.getLogger("utm_gcs.ansp")

Connect = Callable[[str], Callable[[], AbstractAsyncContextManager[Transport]]]


def mqtt_connector(settings: MqttSettings, password: str | None) -> Connect:
    """``connect(user)`` for MQTT: each identity logs in as itself."""
    def for_user(user: str):
        s = MqttSettings(settings.host, settings.port, user, password if password is not None else settings.password,
                         settings.keepalive_s)
        # An unguessable client id per connection: the broker drops an older connection with the
        # same id, so a predictable one (utm-ansp) would let any operator kick the ANSP off.
        return lambda: MqttTransport(s, client_id=f"utm-{user}-{secrets.token_hex(8)}")
    return for_user


async def _until_signalled() -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    await stop.wait()


@dataclass(frozen=True)
class LeaseTimes:
    """Leadership timings of ANSP processes sharing a PostgreSQL log (seconds).

    The leader renews its ``lease_s`` lease every ``renew_s`` from a thread of its own (not the
    event loop, which a long decision may hold), so a renewal may be late by ``lease_s - renew_s``
    (1.2 s by default: far beyond the scheduling delays of a loaded machine) before the lease
    lapses. A standby polls the log and the lease every ``poll_s``, so it leads at most about
    ``lease_s + poll_s`` after the leader died, plus its bus connection.
    """

    lease_s: float = 1.5
    renew_s: float = 0.3
    poll_s: float = 0.2

    def __post_init__(self) -> None:
        if not 0 < self.renew_s < self.lease_s or self.poll_s <= 0:
            raise ValueError(f"lease timings need 0 < renew ({self.renew_s:g} s) < lease ({self.lease_s:g} s) and "
                             f"poll > 0 ({self.poll_s:g} s)")


async def serve_ansp(scenario: Scenario, connect: Connect, *, airspace: str, store_dir: str, config: AnspConfig,
                     user: str = "ansp", out: TextIO | None = None, snapshot_every: int = 200,
                     stop: Callable[[], Any] | None = None, plan_clock: Callable[[], float] | None = None,
                     expire_every_s: float = 5.0, ready_timeout_s: float = 30.0,
                     lease: LeaseTimes = LeaseTimes(), store_retry_s: float = 30.0,
                     on_service: Callable[[AnspService], None] | None = None) -> int:
    """Run the ANSP of ``scenario`` for ``airspace`` (log in ``store_dir``, a folder or a
    ``postgresql://`` URL; machine ``config``) as ``user`` on the bus of ``connect(user)`` until
    SIGINT/SIGTERM (or until ``stop()`` returns).

    Prints a ready line and, at the end, a JSON line of traffic counters to ``out``; refreshes the
    retained snapshot every ``snapshot_every`` events. With ``plan_clock`` (plan-clock seconds now),
    operations that ended are released as ``expired`` every ``expire_every_s`` seconds. Returns the
    last seq. Raises the runner's error (:class:`~utm_gcs.ansp.errors.StoreError`,
    :class:`~utm_gcs.io.errors.BusRefused`) as soon as it stops, and
    :class:`~utm_gcs.io.errors.BusTimeout` when not connected within ``ready_timeout_s``.

    On a PostgreSQL log several such processes serve one airspace: each starts as a standby that
    follows the log, the one that takes the lease (:class:`LeaseTimes`) leads, connects to the bus
    and announces itself with a fresh retained snapshot. A leader that loses its lease (deposed,
    or fenced on append) stops serving at once and becomes a standby again, rebuilt from the log.
    An unreachable database is retried for ``store_retry_s`` seconds. ``on_service`` is told of each
    service as it is made (``ansp --web`` reads the airspace of the newest).
    """
    with open_store(store_dir, airspace, fingerprint(scenario)) as store:
        while True:
            service = AnspService(scenario, store, config)
            if on_service is not None:
                on_service(service)
            runner = AnspRunner(service, connect(user), Topics(airspace), snapshot_every=snapshot_every,
                                store_retry_s=store_retry_s)
            tasks = [asyncio.create_task(runner.run(), name="ansp-runner")] if not store.shared else []
            stopper = asyncio.ensure_future(stop() if stop is not None else _until_signalled())
            keeper: _LeaseKeeper | None = None
            try:
                if store.shared:
                    waiting = asyncio.ensure_future(_standby(store, service, lease, airspace, out))
                    await asyncio.wait({stopper, waiting}, return_when=asyncio.FIRST_COMPLETED)
                    if not waiting.done():
                        await cancel_and_wait(waiting)
                        break  # stopped while a standby: nothing to resign
                    waiting.result()
                    keeper = _LeaseKeeper(store, lease)
                    tasks = [asyncio.create_task(runner.run(), name="ansp-runner"),
                             asyncio.create_task(keeper.lost(), name="ansp-lease")]
                if plan_clock is not None:
                    tasks.append(asyncio.create_task(runner.expire_loop(plan_clock, every_s=expire_every_s)))
                # the runner's own failure (a dead store, refused credentials) ends the service at
                # once, with that error: never a process that is up but no longer answers
                await _first(tasks, runner.ready.wait(), ready_timeout_s, f"the ANSP did not connect to the bus "
                             f"within {ready_timeout_s:g} s")
                if out is not None:
                    term = f" term={store.term}" if store.shared else ""
                    print(f"ansp ready airspace={airspace} seq={service.seq}{term}", file=out, flush=True)
                await _first(tasks, stopper)
            except Fenced as exc:  # fenced on append, or a renewal found the lease taken over
                log.warning("ANSP deposed (%s): back to standby", exc)
                if out is not None:
                    print(f"ansp deposed airspace={airspace} term={store.term}: {exc}", file=out, flush=True)
                continue
            finally:
                if not stopper.done():
                    stopper.cancel()
                for task in tasks:
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError, Exception):  # its error was raised by _first
                        await task
                if keeper is not None:
                    await keeper.stop()
            if store.shared and store.term is not None:
                with contextlib.suppress(StoreError):
                    await asyncio.to_thread(store.resign)  # a clean stop: the standby need not wait
            break
        if out is not None:
            print(json.dumps({"seq": service.seq, "messages_in": runner.messages_in, "bytes_in": runner.bytes_in,
                              "bytes_out": runner.bytes_out, "errors": runner.errors,
                              "connections": runner.connections, "store_outages": runner.store_outages}),
                  file=out, flush=True)
        return service.seq


async def _standby(store, service: AnspService, lease: LeaseTimes, airspace: str, out: TextIO | None) -> None:
    """Follow the shared log until this process takes the lease; then read the log to its end
    (the fence guarantees the deposed leader appends nothing more) and return."""
    if out is not None:
        print(f"ansp standby airspace={airspace} seq={service.seq} holder={store.holder}", file=out, flush=True)
    complained = False
    while True:
        try:
            await asyncio.to_thread(service.follow)
            term = await asyncio.to_thread(store.acquire, lease.lease_s)
            if term is not None:
                while await asyncio.to_thread(service.follow):
                    pass
                log.info("ANSP leads airspace %s from seq %d in term %d", airspace, service.seq, term)
                if out is not None:
                    print(f"ansp leading airspace={airspace} seq={service.seq} term={term}", file=out, flush=True)
                return
            complained = False
        except StoreUnavailable as exc:
            if not complained:
                log.error("standby: %s; still trying every %g s", exc, lease.poll_s)
                complained = True
        await asyncio.sleep(lease.poll_s)


class _LeaseKeeper:
    """Renews the lease every ``renew_s`` in a thread of its own; :meth:`lost` raises
    :class:`~utm_gcs.ansp.errors.Fenced` once another ANSP took it over.

    A database that cannot be reached deposes nobody: the commit stage's bounded retry stops the
    ANSP if it stays away, and should another ANSP take the lease meanwhile, the fence refuses
    every append of ours."""

    def __init__(self, store, lease: LeaseTimes) -> None:
        self.store = store
        self.lease = lease
        self.loop = asyncio.get_running_loop()
        self.failed: asyncio.Future[None] = self.loop.create_future()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._renew, name="ansp-lease", daemon=True)
        self._thread.start()

    def _renew(self) -> None:
        while not self._stop.wait(self.lease.renew_s):
            try:
                if self.store.renew(self.lease.lease_s):
                    continue
            except StoreError as exc:
                log.warning("cannot renew the lease now: %s", exc)
                continue
            self.loop.call_soon_threadsafe(self._fail, f"the lease of term {self.store.term} was taken over by "
                                                       "another ANSP")
            return

    def _fail(self, why: str) -> None:
        if not self.failed.done():
            self.failed.set_exception(Fenced(why))

    async def lost(self) -> None:
        await self.failed

    async def stop(self) -> None:
        """Stop renewing; the wait for a renewal in flight (an unreachable server: its connect
        timeout) is off the event loop."""
        self._stop.set()
        await asyncio.to_thread(self._thread.join, 5)


async def _first(tasks: list[asyncio.Task], aw, timeout: float | None = None, what: str = "") -> None:
    """Await ``aw`` unless one of ``tasks`` ends first: then raise its error (a service task that
    returns has stopped too). Past ``timeout`` seconds raise :class:`BusTimeout` saying ``what``."""
    waiting = asyncio.ensure_future(aw)
    try:
        done, _ = await asyncio.wait({waiting, *tasks}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
    finally:
        if not waiting.done():
            waiting.cancel()
    for task in tasks:
        if task in done:
            task.result()
            raise AnspError(f"the ANSP task {task.get_name()} stopped")
    if waiting not in done:
        raise BusTimeout(what)
    waiting.result()


@dataclass
class OperatorsResult:
    """What a group of operator clients did: the ``accepted`` plans (op, operator, seq, cells), the
    ``failed`` ones (op, operator, reason, detail), ``stale_rejections`` and watchdog ``nudges``,
    the ``replica_seq`` and ``replica_checksums`` they ended on, the ``overload`` count of the final
    state, and the wall-clock ``t_start`` / ``t_end`` of the planning."""

    accepted: list[dict[str, Any]] = field(default_factory=list)
    failed: list[dict[str, Any]] = field(default_factory=list)
    stale_rejections: int = 0
    nudges: int = 0
    replica_seq: int = 0
    replica_checksums: list[str] = field(default_factory=list)
    overload: int | None = None
    t_start: float = 0.0  # wall clock (time.time) when planning began, after every client synced
    t_end: float = 0.0    # ... and when the last plan was accepted

    def to_dict(self) -> dict[str, Any]:
        return {
            "accepted": self.accepted,
            "failed": self.failed,
            "stale_rejections": self.stale_rejections,
            "nudges": self.nudges,
            "replica_seq": self.replica_seq,
            "replica_checksums": sorted(set(self.replica_checksums)),
            "overload": self.overload,
            "t_start": self.t_start,
            "t_end": self.t_end,
        }


def failure_reason(exc: PlanningError | AnspError | BusError) -> str:
    """The short why of ``exc``, a plan that was not accepted: the ANSP's reason, the planner's cause, or its kind."""
    return getattr(exc, "reason", None) or getattr(exc, "cause", None) or type(exc).__name__


async def run_operators(scenario: Scenario, connect: Connect, names: Sequence[str], ops: Sequence[Operation], *,
                        airspace: str, planner: str = "exact", until_seq: int | None = None,
                        max_retries: int = 30, timeout_s: float = 300.0,
                        connect_timeout_s: float = 15.0) -> OperatorsResult:
    """Operators ``names`` (each on ``connect(name)``) plan ``ops`` of ``scenario`` (dealt round-robin)
    concurrently in ``airspace`` with ``planner``, replanning stale plans up to ``max_retries`` times
    and giving each plan ``timeout_s``; then every replica waits for ``until_seq``.

    Raises :class:`~utm_gcs.io.errors.BusTimeout` when no ANSP answered a client's first sync
    within ``connect_timeout_s``, and a client's own failure (refused credentials, a replica
    that cannot follow the ANSP) as soon as it happens."""
    topics = Topics(airspace)
    result = OperatorsResult()
    async with contextlib.AsyncExitStack() as stack:
        clients = [await stack.enter_async_context(
            OperatorClient(connect(n), scenario, n, topics, planner=planner, max_retries=max_retries)) for n in names]

        async def fly(c: OperatorClient, mine: Sequence[Operation]) -> None:
            for op in mine:
                try:
                    plan = await c.plan(op.start, op.goal, op.t0, op_id=op.op_id, timeout=timeout_s)
                    result.accepted.append({"op": op.op_id, "operator": c.name,
                                            "seq": c.replica.ledger.ops[op.op_id].seq, "cells": plan.cells.tolist()})
                except (PlanningError, AnspError, BusError) as exc:
                    result.failed.append({"op": op.op_id, "operator": c.name, "reason": failure_reason(exc),
                                          "detail": str(exc)})

        for c in clients:
            try:
                await c.wait_synced(0, timeout=connect_timeout_s)
            except BusTimeout:
                raise BusTimeout(f"no ANSP answered {c.name} on airspace {airspace!r} within {connect_timeout_s:g} s "
                                 "(is it running, on this broker and airspace?)") from None
        result.t_start = time.time()
        await asyncio.gather(*(fly(c, ops[n::len(clients)]) for n, c in enumerate(clients)))
        result.t_end = time.time()
        target = max([until_seq or 0] + [a["seq"] for a in result.accepted])
        for c in clients:
            await c.wait_synced(target, timeout=timeout_s)
            result.stale_rejections += c.stale_rejections
            result.nudges += c.nudges
            result.replica_checksums.append(checksum(c.replica.ledger.d, c.replica.ledger.q))
        result.replica_seq = clients[0].replica.seq if clients else 0
        if clients:
            result.overload = airspace_metrics(clients[0].replica.ledger.airspace).overload
    return result


async def run_embedded(scenario: Scenario, names: Sequence[str], ops: Sequence[Operation], *, store_dir: str,
                       planner: str = "exact") -> OperatorsResult:
    """ANSP and operators in one process on the in-process bus (the default without a broker)."""
    broker = InProcessBroker(acl=acl_allows)
    done = asyncio.Event()
    connect: Connect = lambda user: (lambda: broker.client(user))  # noqa: E731
    ansp = asyncio.create_task(serve_ansp(scenario, connect, airspace="local", store_dir=store_dir,
                                          config=AnspConfig(), stop=done.wait))
    try:
        await asyncio.sleep(0)
        return await run_operators(scenario, connect, names, ops, airspace="local", planner=planner)
    finally:
        done.set()
        await ansp
