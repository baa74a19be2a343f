"""Failures of issue 12 on the in-process bus (the same messages and runner as on MQTT): each
fault is scripted on a real part (a transport that times out once, a disk that is slow, a store
whose table is dropped), and the test waits for the outcome, never for a fixed time."""

from __future__ import annotations

import asyncio
import contextlib
import sqlite3
import time

import numpy as np
import pytest

from mission.scenario import load_scenario
from utm_gcs.ansp import AnspConfig, AnspService, EventStore, PlanRequest, StoreError, encode, fingerprint
from utm_gcs.ansp.errors import IncarnationChanged
from utm_gcs.io.errors import BusTimeout
from utm_gcs.ansp.messages import OperationAccepted
from utm_gcs.io import InProcessBroker, OperatorClient, Topics
from utm_gcs.io.bus import InProcessTransport, with_timeout
from utm_gcs.io.serve import serve_ansp

T = Topics("test")


def _client(broker, sc, name, **kw) -> OperatorClient:
    return OperatorClient(lambda: broker.client(name), sc, name, T, **kw)


class _TimesOutOnce(InProcessTransport):
    """A connection whose first request publish never gets its PUBACK in time."""

    failed = 0

    async def publish(self, topic: str, payload: bytes, *, retain: bool = False, timeout: float | None = 10.0) -> None:
        if "/requests/" in topic and b'"kind":"plan"' in payload and not _TimesOutOnce.failed:
            _TimesOutOnce.failed += 1
            raise BusTimeout(f"publish to {topic} timed out after {timeout} s")
        await super().publish(topic, payload, retain=retain, timeout=timeout)


async def test_with_timeout_does_not_relabel_an_inner_timeout() -> None:
    async def inner() -> None:
        raise BusTimeout("the inner publish timed out")

    with pytest.raises(BusTimeout, match="inner publish"):
        await with_timeout(inner(), 5, "the plan")
    with pytest.raises(BusTimeout, match="the plan did not finish within 0.01 s"):
        await with_timeout(asyncio.sleep(10), 0.01, "the plan")


async def test_one_publish_timeout_does_not_end_a_plan(small, tmp_path, run_ansp) -> None:
    broker = InProcessBroker()
    async with run_ansp(small, lambda: broker.client("ansp"), tmp_path) as runner:
        _TimesOutOnce.failed = 0
        alice = OperatorClient(lambda: _TimesOutOnce(broker, "alice"), small, "alice", T, nudge_s=0.3)
        async with alice:
            plan = await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=20)
        assert _TimesOutOnce.failed == 1 and runner.service.ansp.ledger.ops["a1"].owner == "alice"
        assert plan.cells.tolist() == runner.service.ansp.ledger.ops["a1"].cells.tolist()


class _SlowDisk(AnspService):
    """A store whose commits take ``delay_s`` (a slow or busy disk)."""

    delay_s = 0.0

    def commit(self, events, snapshot=None) -> None:
        time.sleep(self.delay_s if events else 0.0)
        super().commit(events, snapshot)


async def test_a_plan_accepted_after_its_owner_gave_up_is_released(small, tmp_path) -> None:
    from utm_gcs.io import AnspRunner

    broker = InProcessBroker()
    store = EventStore(tmp_path, "test", fingerprint(small))
    service = _SlowDisk(small, store)
    runner = AnspRunner(service, lambda: broker.client("ansp"), T)
    serving = asyncio.create_task(runner.run())
    try:
        async with _client(broker, small, "alice") as alice:
            await alice.wait_synced(0, timeout=10)
            service.delay_s = 1.0
            with pytest.raises(BusTimeout, match="plan a1"):
                await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=0.3)
            service.delay_s = 0.0
            await alice.wait_synced(2, timeout=10)  # accepted (1), then released by alice (2)
            ansp = runner.service.ansp
            assert "a1" not in ansp.ledger.ops and ansp.ledger.released["a1"] == 2
            with EventStore(tmp_path, "test", fingerprint(small)) as on_disk:
                assert [type(e).__name__ for e in on_disk.events()] == ["OperationAccepted", "OperationReleased"]
    finally:
        serving.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await serving
        store.close()


async def test_a_restarted_operator_resumes_its_accepted_operation(small, tmp_path, run_ansp) -> None:
    broker = InProcessBroker()
    async with run_ansp(small, lambda: broker.client("ansp"), tmp_path) as runner:
        async with _client(broker, small, "alice") as alice:
            first = await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=10)
        async with _client(broker, small, "alice") as again:  # a new process: an empty replica
            resumed = await again.plan((0, 0), (4, 0), 0, op_id="a1", timeout=10)
        assert resumed.planner == "resumed" and resumed.cells.tolist() == first.cells.tolist()
        assert runner.service.seq == 1


async def test_an_operator_of_another_configuration_stops_loudly(small, tmp_path, run_ansp) -> None:
    broker = InProcessBroker()
    async with run_ansp(small, lambda: broker.client("ansp"), tmp_path) as runner:
        async with _client(broker, load_scenario("fig1"), "alice") as alice:
            with pytest.raises(StoreError, match="another airspace configuration"):
                await alice.wait_synced(0, timeout=10)
            assert alice.connections == 1  # it did not loop reconnecting
        assert runner.service.seq == 0


async def test_a_far_future_event_does_not_block_plans(small, tmp_path, run_ansp) -> None:
    broker = InProcessBroker()  # no ACL: anyone may write the events topic here
    async with run_ansp(small, lambda: broker.client("ansp"), tmp_path):
        async with _client(broker, small, "alice", nudge_s=0.3) as alice, broker.client("mallory") as mallory:
            await alice.wait_synced(0, timeout=10)
            await mallory.publish(T.events, encode(OperationAccepted(10_000, "x", "mallory", np.array([[0, 0, 0]]))))
            await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=10)
            assert alice.replica.gap is None and alice.replica.seq == 1


async def test_a_retained_request_is_not_re_run(small, tmp_path, run_ansp) -> None:
    broker = InProcessBroker()
    async with broker.client("alice") as alice:
        await alice.publish(T.requests("alice"), encode(PlanRequest("r1", "a1", 0, np.array([[0, 0, 0]]))),
                            retain=True)
    async with run_ansp(small, lambda: broker.client("ansp"), tmp_path) as runner:
        async with _client(broker, small, "bob") as bob:
            await bob.plan((0, 4), (3, 4), 0, op_id="b1", timeout=10)
        assert runner.retained_ignored == 1 and list(runner.service.ansp.ledger.ops) == ["b1"]


async def test_an_ansp_restarted_on_an_empty_store_stops_its_replicas(small, tmp_path, run_ansp) -> None:
    broker = InProcessBroker()
    async with _client(broker, small, "alice", nudge_s=0.3) as alice:
        async with run_ansp(small, lambda: broker.client("ansp"), tmp_path / "one"):
            await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=10)
        broker.disconnect_all()
        async with run_ansp(small, lambda: broker.client("ansp"), tmp_path / "two"):
            with pytest.raises(IncarnationChanged, match="store was replaced"):
                await alice.wait_synced(5, timeout=10)


async def test_serve_ansp_stops_at_once_when_its_store_fails(small, tmp_path) -> None:
    broker = InProcessBroker()
    connect = lambda user: (lambda: broker.client(user))  # noqa: E731
    serving = asyncio.create_task(serve_ansp(small, connect, airspace="test", store_dir=str(tmp_path),
                                             config=AnspConfig(), stop=asyncio.Event().wait))
    async with _client(broker, small, "alice", nudge_s=0.3) as alice:
        await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=10)
        db = sqlite3.connect(tmp_path / "test.sqlite")
        db.execute("DROP TABLE events")  # the disk loses the log under the running ANSP
        db.commit()
        db.close()
        asking = asyncio.create_task(alice.plan((0, 2), (3, 2), 0, op_id="a2", timeout=10))
        done, _ = await asyncio.wait({serving}, timeout=10)  # not a process that is up and no longer answers
        assert serving in done
        with pytest.raises(StoreError, match="cannot append"):
            serving.result()
        asking.cancel()
        with contextlib.suppress(asyncio.CancelledError, BusTimeout):
            await asking
