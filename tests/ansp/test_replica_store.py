"""Replicas follow the log bit-identically; the store survives restarts; snapshots round-trip."""

from __future__ import annotations

import numpy as np
import pytest

from mission.costmap import CostMap
from utm_gcs.ansp import (Ansp, AnspConfig, AnspService, OperationAccepted, PlanRequest, Replica, ReplicaDiverged,
                          StoreError, ZoneBox, encode, fingerprint, snapshot_seq)
from utm_gcs.ansp.messages import ZonesRequest


def _drive(target, n: int = 6) -> list:
    """Accept n one-row-apart plans, a zone update and a release through ``target.receive``."""
    events = []
    for k in range(n):
        cells = np.array([[k, k % 12, 0], [k + 1, k % 12, 1]])
        events += target.receive("alice", encode(PlanRequest(f"r{k}", f"a{k}", target.seq, cells))).events
    events += target.receive("sdsp", encode(ZonesRequest("z", (ZoneBox(0, 30, 3, 4, 0, 1, 2),)))).events
    events += target.receive("alice", b'{"kind":"release","req":"x","op":"a0","reason":"aborted"}').events
    return events


def test_replica_is_bit_identical_and_its_costmap_equals_a_full_recompute(small) -> None:
    ansp = Ansp(small, AnspConfig(checksum_every=3))
    events = _drive(ansp)
    rep = Replica(small, checksum_every=3)
    for ev in events:
        assert rep.receive_event(encode(ev)) == 1
    assert rep.seq == ansp.seq == len(events) == 8
    assert rep.ledger.d.tobytes() == ansp.ledger.d.tobytes() and rep.ledger.q.tobytes() == ansp.ledger.q.tobytes()
    assert rep.ledger.airspace.kappa().tobytes() == ansp.ledger.airspace.kappa().tobytes()
    assert rep.verified == 2  # events 3 and 6 carried a checksum
    fresh = CostMap(ansp.ledger.airspace, small.cost)
    np.testing.assert_allclose(rep.ledger.costmap.c_rep, fresh.c_rep, rtol=1e-12, atol=1e-12)
    assert sorted(rep.ledger.ops) == sorted(ansp.ledger.ops)


def test_replica_ignores_duplicates_and_holds_events_behind_a_gap(small) -> None:
    ansp = Ansp(small)
    events = _drive(ansp)
    rep = Replica(small)
    assert rep.receive_event(events[0]) == 1 and rep.receive_event(events[0]) == 0
    assert rep.receive_event(events[3]) == 0 and rep.gap == 2
    assert rep.receive_event(events[2]) == 0 and rep.seq == 1
    assert rep.receive_event(events[1]) == 3 and rep.gap is None and rep.seq == 4


def test_a_tampered_replica_detects_divergence_at_the_next_checksum(small) -> None:
    ansp = Ansp(small, AnspConfig(checksum_every=2))
    events = _drive(ansp)
    rep = Replica(small, checksum_every=2)
    rep.receive_event(events[0])
    rep.ledger.d[20, 0, 0] += 1  # a bit flip the log does not explain
    with pytest.raises(ReplicaDiverged) as info:
        rep.receive_event(events[1])
    assert info.value.seq == 2


def test_snapshot_round_trips_for_a_late_joiner(small) -> None:
    ansp = Ansp(small)
    events = _drive(ansp)
    snap = ansp.ledger.snapshot()
    assert snap[:4] == b"UTMS" and snapshot_seq(snap) == 8
    late = Replica(small)
    assert late.load_snapshot(snap) and late.seq == 8 and not late.load_snapshot(snap)
    assert late.ledger.d.tobytes() == ansp.ledger.d.tobytes()
    assert late.ledger.airspace.zones.tobytes() == ansp.ledger.airspace.zones.tobytes()
    more = ansp.receive("alice", encode(PlanRequest("n", "new", 8, np.array([[20, 9, 4]])))).events
    assert late.receive_event(more[0]) == 1 and late.ledger.d.tobytes() == ansp.ledger.d.tobytes()
    assert events  # (the log before the snapshot was never shown to the late joiner)


def test_snapshot_of_another_airspace_or_corrupt_is_refused(small) -> None:
    from mission.scenario import load_scenario

    snap = Ansp(small).ledger.snapshot()
    with pytest.raises(StoreError):
        Replica(small).ledger.load_snapshot(snap[:-5] + b"xxxxx")
    other = load_scenario("fig1")
    with pytest.raises(StoreError):
        Replica(other).load_snapshot(Ansp(other).ledger.snapshot()[:30])
    tweak = small.with_seed(1) if small.random else small
    assert fingerprint(tweak) == fingerprint(small)


def test_ledger_refuses_an_event_that_contradicts_it(small) -> None:
    from utm_gcs.ansp import LedgerError

    rep = Replica(small)
    rep.receive_event(OperationAccepted(1, "a", "alice", np.array([[0, 0, 0]])))
    with pytest.raises(LedgerError):
        rep.receive_event(OperationAccepted(2, "a", "alice", np.array([[1, 0, 0]])))
    assert rep.seq == 1 and int(rep.ledger.d.sum()) == 1


# -- the store, on both backends (sqlite, PostgreSQL) ----------------------------------------------------
def test_store_commits_before_the_reply_and_restart_rebuilds_the_state(small, open_log) -> None:
    with open_log("small", fingerprint(small)) as store:
        svc = AnspService(small, store, snapshot_every=3)
        out = svc.receive("alice", encode(PlanRequest("r", "first", 0, np.array([[0, 0, 0]]))))
        assert out.replies[0][1].seq == 1
        # another connection sees the event already: it was committed before receive returned
        with open_log("small", fingerprint(small), lead=False) as other:
            assert [e.seq for e in other.events()] == [1] and other.incarnation == store.incarnation
        events = _drive(svc)
        state = (svc.seq, svc.ansp.ledger.d.tobytes(), svc.ansp.ledger.q.tobytes(), sorted(svc.ansp.ledger.ops))
        assert store.latest_snapshot()[0] == 9 and store.last_seq() == 9
        inc = store.incarnation
    with open_log("small", fingerprint(small)) as store:
        assert store.incarnation == inc
        again = AnspService(small, store, snapshot_every=3)
        assert (again.seq, again.ansp.ledger.d.tobytes(), again.ansp.ledger.q.tobytes(),
                sorted(again.ansp.ledger.ops)) == state
        assert [e.seq for e in again.events_after(5)] == [6, 7, 8, 9]
        assert again.ansp.history_start == 9  # restarted from the snapshot at 9
        # a replica that missed everything syncs from the store behind the in-memory tail
        batch = again.receive("bob", b'{"kind":"sync","req":"s","since":0}').replies[0][1]
        assert [e.seq for e in batch.events] == list(range(1, 10))
        stale = again.receive("bob", encode(PlanRequest("q", "b1", 2, np.array([[29, 11, 5]])))).replies[0][1]
        assert stale.reason == "too-old"
        with pytest.raises(StoreError):  # seq 9 is taken: the log never gets a second event 9
            store.append([OperationAccepted(9, "x", "alice", np.array([[5, 5, 5]]))])
        assert [e.seq for e in store.events(after=7)] == [8, 9]
    assert len(events) == 8


def test_store_of_another_airspace_is_refused(small, open_log) -> None:
    open_log("small", fingerprint(small)).close()
    with pytest.raises(StoreError, match="fingerprint"):
        open_log("small", "0" * 16)
    with open_log("other", "0" * 16) as other:  # another airspace beside it is another log
        assert other.last_seq() == 0
