"""The wire codec: every kind round-trips, and strict decoding refuses every malformed shape."""

from __future__ import annotations

import json

import numpy as np
import pytest

from utm_gcs.ansp.errors import SchemaError
from utm_gcs.ansp.messages import (MAX_MESSAGE_BYTES, Accepted, ErrorReply, EventBatch, Marked, OperationAccepted,
                                   OperationReleased, PlanRequest, Rejected, Released, ReleaseRequest, SyncRequest,
                                   ZoneBox, ZonesRequest, ZonesUpdated, decode_event, decode_reply, decode_request,
                                   encode)

CELLS = np.array([[4, 0, 0], [5, 1, 1], [6, 2, 1]])
EVENTS = [OperationAccepted(1, "op-1", "alice", CELLS, "0123456789abcdef"),
          OperationReleased(2, "op-1", "aborted"),
          ZonesUpdated(3, (ZoneBox(0, 10, 1, 3, 0, 2, 2),), ("op-2",))]
REQUESTS = [PlanRequest("r1", "op-1", 7, CELLS), ReleaseRequest("r2", "op-1", "completed"), SyncRequest("r3", 0),
            ZonesRequest("r4", (ZoneBox(0, 1, 0, 1, 0, 1, 1),))]
REPLIES = [Accepted("r1", "op-1", 3), Rejected("r1", "op-1", "stale", "event 2 ...", 9), Released("r2", "op-1", 4),
           Marked("op-1", 5), ErrorReply(None, "malformed", "not JSON"), EventBatch("r3", tuple(EVENTS), 3, False)]


@pytest.mark.parametrize("msg,decode", [(m, decode_event) for m in EVENTS] + [(m, decode_request) for m in REQUESTS]
                         + [(m, decode_reply) for m in REPLIES], ids=lambda v: getattr(v, "KIND", ""))
def test_every_kind_round_trips(msg, decode) -> None:
    back = decode(encode(msg))
    assert type(back) is type(msg)
    assert encode(back) == encode(msg)


def test_plan_cells_travel_as_t0_and_flat_xy() -> None:
    doc = json.loads(encode(PlanRequest("r1", "op-1", 7, CELLS)))
    assert doc == {"kind": "plan", "req": "r1", "op": "op-1", "based_on": 7, "t0": 4, "xy": [0, 0, 1, 1, 2, 1]}
    assert decode_request(doc).cells.tolist() == CELLS.tolist()


GOOD = {"kind": "plan", "req": "r1", "op": "op-1", "based_on": 0, "t0": 0, "xy": [0, 0, 1, 0]}


def _with(**kv):
    doc = dict(GOOD)
    for k, v in kv.items():
        if v is ...:
            doc.pop(k)
        else:
            doc[k] = v
    return json.dumps(doc).encode()


@pytest.mark.parametrize("data,code", [
    (b"\xff\xfe not utf8", "malformed"),
    (b"{not json", "malformed"),
    (b"[1, 2]", "malformed"),
    (b"null", "malformed"),
    (b"[" * 5000 + b"]" * 5000, "malformed"),
    (b" " * (MAX_MESSAGE_BYTES + 1), "too-large"),
    (_with(kind="teleport"), "unknown-kind"),
    (_with(kind=3), "unknown-kind"),
    (_with(kind=...), "unknown-kind"),
    (_with(based_on=...), "schema"),
    (_with(extra=1), "schema"),
    (_with(based_on=True), "schema"),
    (_with(based_on="0"), "schema"),
    (_with(based_on=-1), "schema"),
    (_with(based_on=1.0), "schema"),
    (_with(op=""), "schema"),
    (_with(op="a/b"), "schema"),
    (_with(op="x" * 65), "schema"),
    (_with(xy=[0, 0, 1]), "schema"),
    (_with(xy=[]), "schema"),
    (_with(xy=[0, 0, 1, False]), "schema"),
    (_with(xy=[0, 0, 1.5, 0]), "schema"),
    (_with(xy="0,0"), "schema"),
    (_with(t0=None), "schema"),
], ids=lambda v: v[:30].decode("latin-1") if isinstance(v, bytes) else v)
def test_malformed_requests_raise_schema_error_with_code(data: bytes, code: str) -> None:
    with pytest.raises(SchemaError) as info:
        decode_request(data)
    assert info.value.code == code


def test_release_reason_expired_is_only_for_the_ansp() -> None:
    with pytest.raises(SchemaError, match="reason"):
        decode_request(b'{"kind":"release","req":"r","op":"o","reason":"expired"}')
    assert decode_event(b'{"kind":"released","seq":1,"op":"o","reason":"expired","sum":null}').reason == "expired"


def test_value_objects_validate_on_construction() -> None:
    with pytest.raises(SchemaError, match="consecutive"):
        PlanRequest("r", "o", 0, [[0, 0, 0], [2, 1, 0]])
    with pytest.raises(SchemaError, match="empty"):
        ZoneBox(3, 3, 0, 1, 0, 1, 2)
    with pytest.raises(SchemaError):
        ZoneBox(0, 1, 0, 1, 0, 1, 3)
    with pytest.raises(SchemaError):
        OperationAccepted(0, "o", "a", CELLS)
