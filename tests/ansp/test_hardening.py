"""The ANSP's pure parts against the failures of issue 12: demand bounds, forged and far-future
events, changed incarnations, strict JSON, idempotent answers and the early exit of the stale check."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from mission.errors import GridError
from utm_gcs.ansp import (Accepted, Ansp, AnspConfig, AnspService, EventStore, PlanRequest, Released,
                          ReleaseRequest, Replica, SchemaError, StoreError, decode_request, encode, fingerprint)
from utm_gcs.ansp.errors import IncarnationChanged, ReplicaDiverged
from utm_gcs.ansp.messages import OperationAccepted

CELL = [[0, 2, 2], [1, 2, 2]]


def _plan(ansp: Ansp, who: str, op: str, cells, *, req: str | None = None, based_on: int | None = None):
    request = PlanRequest(req or f"{who}.{op}", op, ansp.seq if based_on is None else based_on, np.array(cells))
    return ansp.receive(who, encode(request))


def test_demand_of_one_cell_is_bounded_and_never_wraps(small) -> None:
    ansp = Ansp(small, AnspConfig(max_demand=3))
    replies = [_plan(ansp, "alice", f"a{n}", CELL).replies[0][1] for n in range(5)]
    assert [type(r).__name__ for r in replies] == ["Accepted"] * 3 + ["Rejected"] * 2
    assert {r.reason for r in replies[3:]} == {"demand-limit"} and int(ansp.ledger.d.max()) == 3
    air = small.airspace()  # below the ANSP, adding past what int16 holds raises instead of wrapping
    air.d[0, 2, 2] = np.iinfo(np.int16).max
    with pytest.raises(GridError, match="exceed 32767"):
        air.add_plan(np.array([[0, 2, 2]]))
    assert int(air.d[0, 2, 2]) == 32767
    with pytest.raises(ValueError, match="max_demand"):
        AnspConfig(max_demand=40_000)


def test_an_operator_holds_at_most_its_quota_of_live_operations(small) -> None:
    ansp = Ansp(small, AnspConfig(max_live_ops=2))
    for n in range(2):
        assert isinstance(_plan(ansp, "alice", f"a{n}", [[n, 0, 0]]).replies[0][1], Accepted)
    assert _plan(ansp, "alice", "a2", [[5, 0, 0]]).replies[0][1].reason == "quota"
    assert isinstance(_plan(ansp, "bob", "b0", [[5, 0, 0]]).replies[0][1], Accepted)  # bob's own quota
    ansp.receive("alice", encode(ReleaseRequest("rel", "a0", "completed")))
    assert isinstance(_plan(ansp, "alice", "a3", [[9, 0, 0]]).replies[0][1], Accepted)


def test_a_re_sent_request_gets_its_first_answer_even_after_the_release(small) -> None:
    ansp = Ansp(small)
    first = _plan(ansp, "alice", "a1", CELL, req="r1").replies[0][1]
    ansp.receive("alice", encode(ReleaseRequest("r2", "a1", "completed")))
    again = _plan(ansp, "alice", "a1", CELL, req="r1", based_on=0)
    assert again.replies == [("alice", first)] and again.events == [] and ansp.seq == 2
    assert _plan(ansp, "alice", "a1", CELL, req="r3").replies[0][1].reason == "duplicate-op"  # a new request
    assert ansp.receive("alice", encode(ReleaseRequest("r2", "a1", "completed"))).replies[0][1] == Released(
        "r2", "a1", 2)


@pytest.mark.parametrize("payload", [
    '{"kind":"sync","req":"a","since":0}'.encode("utf-16"),
    '{"kind":"sync","req":"a","since":0}'.encode("utf-32"),
    b'\xef\xbb\xbf{"kind":"sync","req":"a","since":0}',
    b'{"kind":"sync","req":"a","since":0,"since":5}',
])
def test_json_is_strict_utf8_without_bom_or_repeated_keys(payload: bytes) -> None:
    with pytest.raises(SchemaError) as info:
        decode_request(payload)
    assert info.value.code == "malformed"


def test_a_forged_event_is_caught_when_the_real_one_arrives(small) -> None:
    ansp = Ansp(small)
    real = _plan(ansp, "alice", "a1", CELL).events[0]
    forged = OperationAccepted(1, "a1", "mallory", np.array([[3, 5, 5]]))
    rep = Replica(small)
    rep.receive_event(encode(forged))
    with pytest.raises(ReplicaDiverged, match="differs"):
        rep.receive_event(encode(real))
    assert Replica(small).receive_event(encode(real)) == 1


def test_a_far_future_event_is_dropped_once_the_ansp_says_it_has_no_such_seq(small) -> None:
    rep = Replica(small)
    rep.receive_event(encode(OperationAccepted(10_000, "x", "mallory", np.array([[0, 0, 0]]))))
    assert rep.gap == 1
    assert rep.drop_beyond(0) == 1 and rep.gap is None


def test_a_store_that_lost_its_log_refuses_to_start_at_seq_0(small, tmp_path) -> None:
    fp = fingerprint(small)
    with EventStore(tmp_path, "a", fp) as st:
        AnspService(small, st).receive("alice", encode(PlanRequest("r", "a1", 0, np.array(CELL))))
        inc = st.incarnation
    db = sqlite3.connect(tmp_path / "a.sqlite")
    db.execute("DROP TABLE events")
    db.commit()
    db.close()
    with pytest.raises(StoreError, match="not a complete event store"):
        EventStore(tmp_path, "a", fp)
    with EventStore(tmp_path / "fresh", "a", fp) as st:
        assert st.incarnation != inc and len(inc) == 16
    with pytest.raises(StoreError, match="is a file"):
        EventStore(tmp_path / "a.sqlite", "a", fp)


def test_a_replica_stops_when_the_ansp_restarts_on_another_log(small, tmp_path) -> None:
    fp = fingerprint(small)
    with EventStore(tmp_path / "one", "a", fp) as st:
        svc = AnspService(small, st)
        ev = svc.receive("alice", encode(PlanRequest("r", "a1", 0, np.array(CELL)))).events[0]
        first = svc.snapshot()
    rep = Replica(small)
    rep.load_snapshot(first)
    assert rep.seq == 1
    rep.receive_event(encode(ev))  # a duplicate, ignored
    assert rep.follow(first) == 1  # the same log again: fine
    with EventStore(tmp_path / "two", "a", fp) as st:  # an ANSP started on an empty store
        other = AnspService(small, st).snapshot()
    with pytest.raises(IncarnationChanged, match="store was replaced"):
        rep.load_snapshot(other)


def test_the_stale_check_stops_at_the_first_conflict(small) -> None:
    ansp = Ansp(small, AnspConfig(max_demand=1000))
    for n in range(40):
        _plan(ansp, "alice", f"a{n}", CELL)
    assert ansp.conflict(np.array(CELL), 0) == 1
    assert ansp.conflict(np.array(CELL), 17) == 18
    assert ansp.conflict(np.array([[29, 11, 0]]), 0) is None
    # and the footprints after the first hit are not looked at: an unreadable one there is no error
    seq = ansp._footprints[5][0]
    ansp._footprints[5] = (seq, np.array([10**9]))
    assert ansp.conflict(np.array(CELL), 0) == 1


def test_syncs_are_rate_limited_per_operator(small) -> None:
    from utm_gcs.ansp import SyncRequest

    ansp = Ansp(small, AnspConfig(sync_per_s=2.0, sync_burst=3))
    codes = [type(ansp.receive("alice", encode(SyncRequest(f"s{n}", 0)), now=100.0).replies[0][1]).__name__
             for n in range(5)]
    assert codes == ["EventBatch"] * 3 + ["ErrorReply"] * 2
    assert ansp.receive("alice", encode(SyncRequest("x", 0)), now=100.0).replies[0][1].code == "rate-limited"
    assert type(ansp.receive("bob", encode(SyncRequest("b", 0)), now=100.0).replies[0][1]).__name__ == "EventBatch"
    assert type(ansp.receive("alice", encode(SyncRequest("y", 0)), now=100.6).replies[0][1]).__name__ == "EventBatch"
    assert type(ansp.receive("alice", encode(SyncRequest("z", 0))).replies[0][1]).__name__ == "EventBatch"  # no clock
