"""The pure ANSP machine on the small airspace: values a reader can check by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from utm_gcs.ansp import (Accepted, Ansp, AnspConfig, ErrorReply, EventBatch, Marked, OperationAccepted,
                          OperationReleased, PlanRequest, Rejected, Released, ReleaseRequest, SyncRequest, ZoneBox,
                          ZonesRequest, ZonesUpdated, checksum, encode)

PLAN = np.array([[0, 0, 0], [1, 1, 0], [2, 2, 0]])


def _plan(ansp: Ansp, sender: str, op: str, cells, based_on: int | None = None, req: str = "r"):
    based = ansp.seq if based_on is None else based_on
    return ansp.receive(sender, encode(PlanRequest(req, op, based, np.asarray(cells))))


def _state(ansp: Ansp):
    return ansp.seq, checksum(ansp.ledger.d, ansp.ledger.q), sorted(ansp.ledger.ops)


def test_accept_adds_demand_and_emits_event_one(small) -> None:
    ansp = Ansp(small)
    out = _plan(ansp, "alice", "a1", PLAN)
    assert [type(e) for e in out.events] == [OperationAccepted]
    ev = out.events[0]
    assert (ev.seq, ev.op_id, ev.owner, ev.cells.tolist()) == (1, "a1", "alice", PLAN.tolist())
    assert out.replies == [("alice", Accepted("r", "a1", 1))]
    d = ansp.ledger.d
    assert int(d.sum()) == 3 and d[0, 0, 0] == d[1, 1, 0] == d[2, 2, 0] == 1


@pytest.mark.parametrize("cell,stale", [
    ([10, 8, 1], True),    # Δi² + Δj² = 9 + 1 = 10 <= λ = 10
    ([10, 8, 2], False),   # 9 + 4 = 13 > λ
    ([13, 5, 0], True),    # Δk = 3 = m
    ([14, 5, 0], False),   # Δk = 4 > m
    ([7, 5, 3], True),     # Δk = 3, Δj = 3: 9 <= 10
    ([7, 5, 4], False),    # Δj = 4
])
def test_stale_rule_is_the_kernel_support_of_5(small, cell, stale) -> None:
    ansp = Ansp(small)
    _plan(ansp, "alice", "a1", [[10, 5, 0]])
    out = _plan(ansp, "bob", "b1", [cell], based_on=0)
    reply = out.replies[0][1]
    if stale:
        assert isinstance(reply, Rejected) and reply.reason == "stale" and reply.seq == 1
        assert "event 1" in reply.detail and out.events == []
    else:
        assert isinstance(reply, Accepted) and reply.seq == 2
    # planned on the current state, the same plan is always accepted
    assert isinstance(_plan(ansp, "bob", "b2", [cell]).replies[0][1], Accepted)


@pytest.mark.parametrize("cells,reason", [
    ([[0, 6, 5]], "red-cell"),
    ([[0, 0, 0], [1, 3, 0]], "jump"),
    ([[0, 5, 5], [1, 7, 5]], "corner-cut"),   # passes over the red (6, 5)
    ([[0, 5, 5], [1, 6, 4]], "corner-cut"),   # a diagonal whose side cell (6, 5) is red
    ([[0, 12, 0]], "outside"),
    ([[29, 0, 0], [30, 0, 0]], "outside"),
    ([[0, -1, 0]], "outside"),
])
def test_invalid_plans_are_rejected_with_the_reason(small, cells, reason) -> None:
    ansp = Ansp(small)
    out = _plan(ansp, "alice", "a1", cells)
    assert out.events == [] and out.replies[0][1].reason == reason
    assert ansp.seq == 0 and int(ansp.ledger.d.sum()) == 0


def test_longest_allowed_move_is_accepted(small) -> None:
    ansp = Ansp(small)
    assert isinstance(_plan(ansp, "alice", "a1", [[0, 0, 0], [1, 2, 0], [2, 3, 1]]).replies[0][1], Accepted)


def test_duplicate_delivery_is_idempotent_and_op_ids_are_unique(small) -> None:
    ansp = Ansp(small)
    first = _plan(ansp, "alice", "a1", PLAN)
    again = _plan(ansp, "alice", "a1", PLAN, based_on=0, req="r2")
    assert again.events == [] and again.replies == [("alice", Accepted("r2", "a1", 1))]
    assert first.replies[0][1].seq == 1 and ansp.seq == 1
    other = _plan(ansp, "alice", "a1", [[5, 0, 0]])
    assert other.replies[0][1].reason == "duplicate-op"
    stolen = _plan(ansp, "bob", "a1", PLAN)
    assert stolen.replies[0][1].reason == "duplicate-op" and ansp.seq == 1


def test_unknown_owner_is_rejected(small) -> None:
    ansp = Ansp(small, AnspConfig(operators=frozenset({"alice"})))
    out = _plan(ansp, "mallory", "m1", PLAN)
    assert out.events == [] and out.replies[0] == ("mallory", out.replies[0][1])
    assert out.replies[0][1].reason == "unknown-owner"
    assert isinstance(_plan(ansp, "alice", "a1", PLAN).replies[0][1], Accepted)


def test_only_the_owner_releases_and_release_is_idempotent(small) -> None:
    ansp = Ansp(small)
    _plan(ansp, "alice", "a1", PLAN)
    before = _state(ansp)
    out = ansp.receive("bob", encode(ReleaseRequest("x", "a1", "aborted")))
    assert out.events == [] and out.replies[0][1].reason == "not-owner" and _state(ansp) == before
    out = ansp.receive("alice", encode(ReleaseRequest("y", "a1", "completed")))
    assert [type(e) for e in out.events] == [OperationReleased] and out.events[0].reason == "completed"
    assert out.replies == [("alice", Released("y", "a1", 2))] and int(ansp.ledger.d.sum()) == 0
    again = ansp.receive("alice", encode(ReleaseRequest("z", "a1", "completed")))
    assert again.events == [] and again.replies == [("alice", Released("z", "a1", 2))]
    assert ansp.receive("alice", encode(ReleaseRequest("w", "nope", "aborted"))).replies[0][1].reason == "unknown-op"


def test_zone_update_marks_crossing_operations_and_tells_the_owner(small) -> None:
    ansp = Ansp(small)
    _plan(ansp, "alice", "a1", PLAN)           # holds (1, 1, 0)
    _plan(ansp, "bob", "b1", [[1, 9, 3]])       # far away
    out = ansp.receive("sdsp", encode(ZonesRequest("z", (ZoneBox(0, 5, 1, 2, 0, 1, 2),))))
    (ev,) = out.events
    assert isinstance(ev, ZonesUpdated) and ev.seq == 3 and ev.affected == ("a1",)
    assert ("alice", Marked("a1", 3)) in out.replies and ("sdsp", Accepted("z", "zones", 3)) in out.replies
    assert ansp.ledger.ops["a1"].marked == 3 and ansp.ledger.ops["b1"].marked is None
    assert ansp.ledger.q[0, 1, 0] == 0 and ansp.ledger.q[5, 1, 0] == 2  # temporary: steps 0-4 only
    assert _plan(ansp, "bob", "b2", [[2, 1, 0]]).replies[0][1].reason == "red-cell"
    assert isinstance(_plan(ansp, "bob", "b3", [[5, 1, 0]]).replies[0][1], Accepted)
    forbidden = ansp.receive("bob", encode(ZonesRequest("z2", (ZoneBox(0, 5, 1, 2, 0, 1, 0),))))
    assert forbidden.events == [] and forbidden.replies[0][1].reason == "forbidden"


def test_zone_change_is_a_footprint_for_the_stale_rule(small) -> None:
    ansp = Ansp(small)
    ansp.update_zones((ZoneBox(10, 11, 0, 1, 0, 1, 1),))  # green -> yellow at (10, 0, 0)
    assert _plan(ansp, "alice", "a1", [[10, 2, 0]], based_on=0).replies[0][1].reason == "stale"
    assert isinstance(_plan(ansp, "alice", "a2", [[10, 5, 0]], based_on=0).replies[0][1], Accepted)


def test_expire_releases_operations_that_ended(small) -> None:
    ansp = Ansp(small)
    _plan(ansp, "alice", "a1", PLAN)             # last step 2
    _plan(ansp, "alice", "a2", [[8, 9, 3]])
    assert ansp.expire(2).events == []
    out = ansp.expire(3)
    assert [(e.op_id, e.reason) for e in out.events] == [("a1", "expired")] and list(ansp.ledger.ops) == ["a2"]


def test_every_nth_event_carries_the_checksum(small) -> None:
    ansp = Ansp(small, AnspConfig(checksum_every=2))
    e1 = _plan(ansp, "alice", "a1", [[0, 0, 0]]).events[0]
    e2 = _plan(ansp, "alice", "a2", [[0, 3, 3]]).events[0]
    assert e1.checksum is None and e2.checksum == checksum(ansp.ledger.d, ansp.ledger.q)


def test_sync_returns_the_missing_events_in_batches(small) -> None:
    ansp = Ansp(small, AnspConfig(sync_batch=2))
    for n in range(5):
        _plan(ansp, "alice", f"a{n}", [[n, n, 0]])
    (who, batch), = ansp.receive("bob", encode(SyncRequest("s", 1))).replies
    assert isinstance(batch, EventBatch) and [e.seq for e in batch.events] == [2, 3] and batch.more
    (_, last), = ansp.receive("bob", encode(SyncRequest("s", 3))).replies
    assert [e.seq for e in last.events] == [4, 5] and not last.more and last.last_seq == 5


MALFORMED = [b"", b"\x00\x01", b"{}", b'{"kind":"plan","req":"r9"}', b'{"kind":"release","req":"r","op":"a1"}',
             b'{"kind":"plan","req":"r","op":"x","based_on":0,"t0":0,"xy":[0,0,9,9]}' + b" " * 300_000,
             json.dumps({"kind": "plan", "req": "r", "op": "x", "based_on": 0, "t0": 0, "xy": [[0, 0]]}).encode()]


@pytest.mark.parametrize("data", MALFORMED, ids=range(len(MALFORMED)))
def test_malformed_input_gets_an_error_reply_and_changes_nothing(small, data) -> None:
    ansp = Ansp(small)
    _plan(ansp, "alice", "a1", PLAN)
    before = _state(ansp)
    out = ansp.receive("alice", data)
    assert out.events == [] and len(out.replies) == 1
    who, reply = out.replies[0]
    assert who == "alice" and isinstance(reply, ErrorReply) and reply.code
    assert _state(ansp) == before


def test_error_reply_names_the_request_when_it_can(small) -> None:
    (_, reply), = Ansp(small).receive("alice", b'{"kind":"plan","req":"r9"}').replies
    assert reply.req_id == "r9" and reply.code == "schema"


_json = st.recursive(st.none() | st.booleans() | st.integers(-5, 40) | st.floats(allow_nan=True) | st.text(max_size=5),
                     lambda c: st.lists(c, max_size=6) | st.dictionaries(st.text(max_size=6), c, max_size=5),
                     max_leaves=20)
_near = st.fixed_dictionaries({"kind": st.sampled_from(["plan", "release", "sync", "zones", "x"]),
                               "req": st.sampled_from(["r", 1, None]), "op": st.sampled_from(["a1", "b", ""]),
                               "based_on": st.integers(-1, 3), "t0": st.integers(-1, 31),
                               "xy": st.lists(st.integers(-1, 12), max_size=8),
                               "reason": st.sampled_from(["aborted", "expired", 3])})


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=_json | _near | st.binary(max_size=40))
def test_any_payload_never_raises_and_bad_ones_change_nothing(small, doc) -> None:
    ansp = Ansp(small)
    _plan(ansp, "alice", "a1", PLAN)
    before = _state(ansp)
    data = doc if isinstance(doc, bytes) else json.dumps(doc).encode()
    out = ansp.receive("alice", data)
    assert len(out.replies) >= 1
    if not out.events:
        assert _state(ansp) == before
    else:
        assert ansp.seq == before[0] + len(out.events)


def test_sync_batches_stay_inside_the_message_limit(small) -> None:
    from utm_gcs.ansp.messages import MAX_MESSAGE_BYTES, decode_reply

    ansp = Ansp(small, AnspConfig(sync_batch=10_000))
    long_plan = [[k, k % 2, 0] for k in range(30)]  # 30 cells: about 200 bytes per event
    for n in range(1500):
        _plan(ansp, "alice", f"a{n}", long_plan)
    (_, batch), = ansp.receive("bob", encode(SyncRequest("s", 0))).replies
    data = encode(batch)
    assert len(data) <= MAX_MESSAGE_BYTES and batch.more and len(batch.events) < 1500
    assert decode_reply(data).events[-1].seq == len(batch.events)
