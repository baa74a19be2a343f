"""ANSP and operators on the in-process bus: the same messages as MQTT, without a broker."""

from __future__ import annotations

import asyncio
import contextlib

import pytest

from mission.errors import InfeasiblePlan
from utm_gcs.ansp import PlanRejected, ZoneBox
from utm_gcs.ansp.audit import sequential_replay
from utm_gcs.io import InProcessBroker, OperatorClient, Topics
from utm_gcs.io.topics import acl_allows

T = Topics("test")


def _client(broker, sc, name, **kw) -> OperatorClient:
    return OperatorClient(lambda: broker.client(name), sc, name, T, **kw)


async def test_twenty_operators_race_and_end_like_a_sequential_run(fig2, tmp_path, run_ansp) -> None:
    broker = InProcessBroker(acl=acl_allows)
    ops = fig2.operations[:40]
    async with run_ansp(fig2, lambda: broker.client("ansp"), tmp_path) as runner:
        clients = [_client(broker, fig2, f"op{n}") for n in range(20)]
        for c in clients:
            await c.__aenter__()
        try:
            async def fly(c: OperatorClient, mine):
                return [await c.plan(op.start, op.goal, op.t0, op_id=op.op_id, timeout=60) for op in mine]

            await asyncio.gather(*(fly(c, ops[n::20]) for n, c in enumerate(clients)))
            ansp = runner.service.ansp
            assert ansp.seq == 40 and len(ansp.ledger.ops) == 40
            for c in clients:
                await c.wait_synced(ansp.seq, timeout=10)
                assert c.replica.ledger.d.tobytes() == ansp.ledger.d.tobytes()
                assert c.replica.ledger.q.tobytes() == ansp.ledger.q.tobytes()
            assert sum(c.stale_rejections for c in clients) > 0
        finally:
            for c in clients:
                await c.__aexit__(None, None, None)
    assert sequential_replay(fig2, ansp.ledger, ops).ok


async def test_release_zone_marking_and_errors_reach_the_operator(small, tmp_path, run_ansp) -> None:
    broker = InProcessBroker(acl=acl_allows)
    async with run_ansp(small, lambda: broker.client("ansp"), tmp_path) as runner:
        async with _client(broker, small, "alice") as alice, _client(broker, small, "bob") as bob:
            plan = await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=10)
            assert plan.cells[0].tolist() == [0, 0, 0] and plan.cells[-1, 1:].tolist() == [4, 0]
            with pytest.raises(PlanRejected) as info:
                await bob.release("a1", timeout=10)
            assert info.value.reason == "not-owner" and "a1" in runner.service.ansp.ledger.ops
            # bob cannot even write to alice's request topic on this bus (the broker ACL)
            dropped = broker.dropped
            await bob.send_raw(b'{"kind":"release","req":"x","op":"a1","reason":"aborted"}',
                               topic=T.requests("alice"))
            assert broker.dropped == dropped + 1 and "a1" in runner.service.ansp.ledger.ops
            k, i, j = (int(v) for v in plan.cells[1])
            await runner.update_zones([ZoneBox(k, k + 1, i, i + 1, j, j + 1, 2)])
            marked = await asyncio.wait_for(alice.marked.get(), 5)
            assert marked.op_id == "a1"
            seq = await alice.release("a1", "aborted", timeout=10)
            await bob.wait_synced(seq, timeout=5)
            assert int(bob.replica.ledger.d.sum()) == 0
            with pytest.raises(InfeasiblePlan):
                await alice.plan((6, 5), (0, 0), 0, timeout=10)  # starts in the red cell


async def test_late_joiner_loads_the_retained_snapshot(small, tmp_path, run_ansp) -> None:
    broker = InProcessBroker()
    async with run_ansp(small, lambda: broker.client("ansp"), tmp_path) as runner:
        async with _client(broker, small, "alice") as alice:
            for n in range(30):
                await alice.plan((n % 12, 0), ((n + 3) % 12, 1), n % 20, op_id=f"a{n}", timeout=10)
        assert runner.service.seq == 30
        async with _client(broker, small, "late") as late:
            await late.wait_synced(30, timeout=10)
            assert late.replica.ledger.d.tobytes() == runner.service.ansp.ledger.d.tobytes()
            assert late.replica.verified >= 0


async def test_bus_drop_is_survived_by_reconnect_and_resync(small, tmp_path, run_ansp) -> None:
    broker = InProcessBroker()
    async with run_ansp(small, lambda: broker.client("ansp"), tmp_path) as runner:
        async with _client(broker, small, "alice") as alice, _client(broker, small, "bob") as bob:
            await alice.plan((0, 0), (3, 0), 0, op_id="a1", timeout=10)
            broker.disconnect_all()
            p = await alice.plan((0, 2), (3, 2), 5, op_id="a2", timeout=10)
            assert p.cells.shape[0] >= 2
            await bob.wait_synced(runner.service.seq, timeout=10)
            assert bob.replica.ledger.d.tobytes() == runner.service.ansp.ledger.d.tobytes()
            assert alice.connections >= 2 and runner.connections >= 2


async def test_a_replica_that_diverges_stops_with_a_clear_error(small, tmp_path, run_ansp) -> None:
    from utm_gcs.ansp import AnspConfig, ReplicaDiverged

    broker = InProcessBroker()
    async with run_ansp(small, lambda: broker.client("ansp"), tmp_path, config=AnspConfig(checksum_every=1)):
        alice = _client(broker, small, "alice", checksum_every=1)
        bob = _client(broker, small, "bob", checksum_every=1)
        async with bob:
            with pytest.raises(ReplicaDiverged) as info:
                async with alice:
                    await alice.plan((0, 0), (3, 0), 0, op_id="a1", timeout=10)
                    alice.replica.ledger.d[25, 11, 5] += 1  # a bit flip the log does not explain
                    await bob.plan((0, 2), (3, 2), 0, op_id="b1", timeout=10)  # event 2 carries the checksum
                    await alice.wait_synced(2, timeout=10)
            assert info.value.seq == 2
            assert bob.replica.seq == 2  # the healthy replica is unaffected
            with pytest.raises(ReplicaDiverged):  # and the broken one refuses to plan on
                await alice.plan((5, 0), (6, 0), 3, timeout=1)


async def test_operations_expire_on_the_injected_plan_clock(small, tmp_path) -> None:
    from utm_gcs.io.serve import serve_ansp
    from utm_gcs.ansp import AnspConfig

    broker = InProcessBroker()
    now_s = [0.0]  # plan-clock seconds; small has dt_s = 5
    reads = [0]    # how often the ANSP has looked at the plan clock

    def plan_clock() -> float:
        reads[0] += 1
        return now_s[0]

    async def clock_read_twice() -> None:  # the expiry pass has seen the time set before this call
        n = reads[0]
        while reads[0] < n + 2:
            await asyncio.sleep(0.005)

    stop = asyncio.Event()
    ansp = asyncio.create_task(serve_ansp(small, lambda user: (lambda: broker.client(user)), airspace="test",
                                          store_dir=str(tmp_path), config=AnspConfig(), stop=stop.wait,
                                          plan_clock=plan_clock, expire_every_s=0.01))
    try:
        async with _client(broker, small, "alice") as alice:
            plan = await alice.plan((0, 0), (3, 0), 0, op_id="a1", timeout=10)
            last = int(plan.cells[-1, 0])
            now_s[0] = 5.0 * last  # the last step is now: not over yet
            await asyncio.wait_for(clock_read_twice(), 10)
            await alice.wait_synced(1, timeout=5)
            assert "a1" in alice.replica.ledger.ops and alice.replica.seq == 1
            now_s[0] = 5.0 * (last + 1)
            await alice.wait_synced(2, timeout=5)
            assert "a1" not in alice.replica.ledger.ops and alice.replica.ledger.released == {"a1": 2}
            assert int(alice.replica.ledger.d.sum()) == 0
    finally:
        stop.set()
        await ansp


async def test_a_store_failure_stops_the_ansp_instead_of_serving_on(small, tmp_path) -> None:
    from utm_gcs.ansp import AnspService, EventStore, StoreError, fingerprint
    from utm_gcs.io import AnspRunner

    broker = InProcessBroker()
    store = EventStore(tmp_path, "test", fingerprint(small))
    runner = AnspRunner(AnspService(small, store), lambda: broker.client("ansp"), T)
    serving = asyncio.create_task(runner.run())
    async with _client(broker, small, "alice") as alice:
        await alice.plan((0, 0), (3, 0), 0, op_id="a1", timeout=10)
        store.close()  # the disk goes away
        asking = asyncio.create_task(alice.plan((0, 2), (3, 2), 0, op_id="a2", timeout=5))
        with pytest.raises(StoreError):
            await asyncio.wait_for(serving, 5)
        asking.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await asking
    assert runner.service.seq == 2 and "a2" in runner.service.ansp.ledger.ops  # decided in memory, never acknowledged
