"""Messages between the ANSP and operators, and their strict JSON codec.

Three directions, each with its own kinds (the same ``kind`` string may mean different things in
different directions, so each direction has its own decoder):

* **events** (ANSP → everyone, ``utm/<airspace>/events``): :class:`ZonesUpdated`,
  :class:`OperationAccepted`, :class:`OperationReleased`. Each carries its sequence number
  ``seq`` (1, 2, 3, … without gaps) and, every N-th event, ``sum``: a checksum of d and q after
  the event (see :func:`utm_gcs.ansp.ledger.checksum`).
* **requests** (operator → ANSP, ``utm/<airspace>/requests/<operator>``): :class:`PlanRequest`,
  :class:`ReleaseRequest`, :class:`SyncRequest`, and :class:`ZonesRequest` (only from the SDSP
  identity). The sender is the topic's ``<operator>`` (the broker authenticates it), never a
  payload field.
* **replies** (ANSP → one operator, ``utm/<airspace>/replies/<operator>``): :class:`Accepted`,
  :class:`Rejected`, :class:`Released`, :class:`Marked`, :class:`ErrorReply`, :class:`EventBatch`.

A plan's cells travel as ``t0`` and a flat ``xy`` list ``[i0, j0, i1, j1, …]``: plans have
consecutive steps, so ``[t0 + n, i_n, j_n]`` is implied. Decoding is strict: size limit, a JSON
object, a known ``kind``, exactly the expected keys, exact types (``true`` is not an integer).
Every violation raises :class:`~utm_gcs.ansp.errors.SchemaError` with a ``code``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any, ClassVar
from collections.abc import Callable, Iterator

import numpy as np
from numpy.typing import NDArray

from utm_gcs.ansp.errors import SchemaError, StoreError

__all__ = [
    "MAX_MESSAGE_BYTES", "MAX_PLAN_CELLS", "RELEASE_REASONS", "ZoneBox",
    "ZonesUpdated", "OperationAccepted", "OperationReleased",
    "PlanRequest", "ReleaseRequest", "SyncRequest", "ZonesRequest",
    "Accepted", "Rejected", "Released", "Marked", "ErrorReply", "EventBatch",
    "encode", "decode_event", "decode_request", "decode_reply", "cells_from_wire", "check_rows",
]

#: Largest control message accepted, bytes (a 2,000-cell plan is about 16 kB).
MAX_MESSAGE_BYTES = 256 * 1024
#: Longest plan accepted, cells.
MAX_PLAN_CELLS = 10_000
#: Why an operation leaves the airspace.
RELEASE_REASONS = ("aborted", "completed", "expired")

_ID = re.compile(r"^[A-Za-z0-9_.:-]{1,64}$")
_SUM = re.compile(r"^[0-9a-f]{16}$")


# -- field checks -------------------------------------------------------------------------------
def _int(v: Any, where: str, lo: int = 0, hi: int = 2**53) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise SchemaError(f"{where} must be an integer in [{lo}, {hi}], got {v!r:.40}")
    return int(v)


def _id(v: Any, where: str) -> str:
    if not isinstance(v, str) or not _ID.match(v):
        raise SchemaError(f"{where} must be 1-64 characters of [A-Za-z0-9_.:-], got {v!r:.40}")
    return v


def _opt_id(v: Any, where: str) -> str | None:
    return None if v is None else _id(v, where)


def _text(v: Any, where: str) -> str:
    if not isinstance(v, str) or len(v) > 1000:
        raise SchemaError(f"{where} must be a string of at most 1000 characters")
    return v


def _reason(v: Any, where: str, allowed: tuple[str, ...] = RELEASE_REASONS) -> str:
    if v not in allowed:
        raise SchemaError(f"{where} must be one of {list(allowed)}, got {v!r:.40}")
    return str(v)


def _sum(v: Any, where: str) -> str | None:
    if v is not None and (not isinstance(v, str) or not _SUM.match(v)):
        raise SchemaError(f"{where} must be null or 16 lowercase hex digits")
    return v


def _ids(v: Any, where: str) -> tuple[str, ...]:
    if not isinstance(v, list) or len(v) > MAX_PLAN_CELLS:
        raise SchemaError(f"{where} must be a list of ids")
    return tuple(_id(x, f"{where}[{n}]") for n, x in enumerate(v))


def cells_from_wire(t0: Any, xy: Any, where: str = "xy") -> NDArray[np.int64]:
    """``(n, 3)`` int64 ``[step, i, j]`` rows from the wire's ``t0`` and flat ``xy``; errors name ``where``."""
    t0 = _int(t0, "t0")
    if not isinstance(xy, list) or len(xy) < 2 or len(xy) % 2 or len(xy) > 2 * MAX_PLAN_CELLS:
        raise SchemaError(f"{where} must be a flat list [i0, j0, i1, j1, ...] of 1 to {MAX_PLAN_CELLS} cells")
    for n, v in enumerate(xy):
        if isinstance(v, bool) or not isinstance(v, int) or not -(2**31) <= v < 2**31:
            raise SchemaError(f"{where}[{n}] must be an integer, got {v!r:.40}")
    ij = np.array(xy, dtype=np.int64).reshape(-1, 2)
    steps = t0 + np.arange(ij.shape[0], dtype=np.int64)
    return np.column_stack([steps, ij])


def _cells(cells: Any) -> NDArray[np.int64]:
    c = np.array(cells, dtype=np.int64, copy=True)
    if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < 1:
        raise SchemaError(f"cells must have shape (n, 3) with n >= 1, got {c.shape}")
    if np.any(np.diff(c[:, 0]) != 1):
        raise SchemaError("plan steps must be consecutive (t_{j+1} = t_j + 1)")
    c.setflags(write=False)
    return c


def _cells_to_wire(cells: NDArray[np.int64]) -> dict[str, Any]:
    return {"t0": int(cells[0, 0]), "xy": cells[:, 1:].reshape(-1).tolist()}


# -- value objects ------------------------------------------------------------------------------
@dataclass(frozen=True)
class ZoneBox:
    """Set zone ``zone`` on steps ``[k0, k1)`` × cells ``[i0, i1)`` × ``[j0, j1)`` (half-open)."""

    k0: int
    k1: int
    i0: int
    i1: int
    j0: int
    j1: int
    zone: int

    def __post_init__(self) -> None:
        for name in ("k0", "k1", "i0", "i1", "j0", "j1"):
            _int(getattr(self, name), f"box.{name}", 0, 2**31)
        _int(self.zone, "box.zone", 0, 2)
        if not (self.k0 < self.k1 and self.i0 < self.i1 and self.j0 < self.j1):
            raise SchemaError(f"box {self} is empty: need k0 < k1, i0 < i1, j0 < j1")

    def to_wire(self) -> list[int]:
        return [self.k0, self.k1, self.i0, self.i1, self.j0, self.j1, self.zone]

    @classmethod
    def from_wire(cls, v: Any, where: str) -> ZoneBox:
        if not isinstance(v, list) or len(v) != 7:
            raise SchemaError(f"{where} must be [k0, k1, i0, i1, j0, j1, zone]")
        return cls(*(_int(x, f"{where}[{n}]", 0, 2**31) for n, x in enumerate(v)))


def _boxes(v: Any, where: str = "boxes") -> tuple[ZoneBox, ...]:
    if not isinstance(v, list) or not 1 <= len(v) <= 1000:
        raise SchemaError(f"{where} must be a list of 1 to 1000 boxes")
    return tuple(ZoneBox.from_wire(b, f"{where}[{n}]") for n, b in enumerate(v))


class _Message:
    """Shared codec: ``KIND`` and ``SPEC`` (wire key → (attribute, decoder)) drive both ways."""

    KIND: ClassVar[str]
    SPEC: ClassVar[dict[str, tuple[str, Callable[[Any, str], Any]]]]

    def to_wire(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.KIND}
        for key, (attr, _) in self.SPEC.items():
            v = getattr(self, attr)
            if isinstance(v, tuple) and v and isinstance(v[0], ZoneBox):
                v = [b.to_wire() for b in v]
            elif isinstance(v, tuple) and v and isinstance(v[0], _Message):
                v = [e.to_wire() for e in v]
            elif isinstance(v, tuple):
                v = list(v)
            out[key] = v
        if hasattr(self, "cells"):
            out.update(_cells_to_wire(self.cells))  # type: ignore[attr-defined]
        return out

    @classmethod
    def from_wire(cls, doc: dict[str, Any]) -> Any:
        keys = set(cls.SPEC) | {"kind"} | ({"t0", "xy"} if "cells" in cls.__dataclass_fields__ else set())
        if set(doc) != keys:
            missing, extra = sorted(keys - set(doc)), sorted(set(doc) - keys)
            raise SchemaError(f"{cls.KIND}: missing keys {missing}, unexpected keys {extra}")
        kw = {attr: dec(doc[key], key) for key, (attr, dec) in cls.SPEC.items()}
        if "cells" in cls.__dataclass_fields__:
            kw["cells"] = cells_from_wire(doc["t0"], doc["xy"])
        return cls(**kw)


def _plan_eq(a: Any, b: Any) -> bool:
    return type(a) is type(b) and a.to_wire() == b.to_wire()


# -- events ---------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ZonesUpdated(_Message):
    """SDSP update number ``seq``: ``boxes`` applied in order; ``affected`` are accepted operations
    that now cross a red cell (marked; their owners must replan or abort); ``checksum`` of d and q
    after it, on every N-th event."""

    seq: int
    boxes: tuple[ZoneBox, ...]
    affected: tuple[str, ...] = ()
    checksum: str | None = None

    KIND: ClassVar[str] = "zones"
    SPEC: ClassVar = {"seq": ("seq", lambda v, w: _int(v, w, 1)), "boxes": ("boxes", _boxes),
                      "affected": ("affected", _ids), "sum": ("checksum", _sum)}

    def __post_init__(self) -> None:
        _int(self.seq, "seq", 1)
        object.__setattr__(self, "boxes", tuple(self.boxes))
        object.__setattr__(self, "affected", tuple(self.affected))
        if not self.boxes:
            raise SchemaError("a zone update needs at least one box")

    __eq__ = _plan_eq
    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class OperationAccepted(_Message):
    """Event ``seq``: operation ``op_id`` of ``owner`` holds ``cells`` ((n, 3) int64 ``[step, i, j]``)
    from now on; ``checksum`` of d and q after it, on every N-th event."""

    seq: int
    op_id: str
    owner: str
    cells: NDArray[np.int64]
    checksum: str | None = None

    KIND: ClassVar[str] = "accepted"
    SPEC: ClassVar = {"seq": ("seq", lambda v, w: _int(v, w, 1)), "op": ("op_id", _id),
                      "owner": ("owner", _id), "sum": ("checksum", _sum)}

    def __post_init__(self) -> None:
        _int(self.seq, "seq", 1)
        _id(self.op_id, "op")
        _id(self.owner, "owner")
        object.__setattr__(self, "cells", _cells(self.cells))
        _sum(self.checksum, "sum")

    __eq__ = _plan_eq
    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class OperationReleased(_Message):
    """Event ``seq``: operation ``op_id`` no longer holds its cells, ``reason`` aborted, completed or
    expired; ``checksum`` of d and q after it, on every N-th event."""

    seq: int
    op_id: str
    reason: str
    checksum: str | None = None

    KIND: ClassVar[str] = "released"
    SPEC: ClassVar = {"seq": ("seq", lambda v, w: _int(v, w, 1)), "op": ("op_id", _id),
                      "reason": ("reason", _reason), "sum": ("checksum", _sum)}

    def __post_init__(self) -> None:
        _int(self.seq, "seq", 1)
        _id(self.op_id, "op")
        _reason(self.reason, "reason")
        _sum(self.checksum, "sum")


Event = ZonesUpdated | OperationAccepted | OperationReleased


# -- requests -----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PlanRequest(_Message):
    """Request ``req_id``: please accept ``cells`` for ``op_id``; it was planned on the state after
    event ``based_on``."""

    req_id: str
    op_id: str
    based_on: int
    cells: NDArray[np.int64]

    KIND: ClassVar[str] = "plan"
    SPEC: ClassVar = {"req": ("req_id", _id), "op": ("op_id", _id), "based_on": ("based_on", _int)}

    def __post_init__(self) -> None:
        _id(self.req_id, "req")
        _id(self.op_id, "op")
        _int(self.based_on, "based_on")
        object.__setattr__(self, "cells", _cells(self.cells))

    __eq__ = _plan_eq
    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class ReleaseRequest(_Message):
    """Request ``req_id``: release ``op_id`` (only its owner may), ``reason`` aborted or completed."""

    req_id: str
    op_id: str
    reason: str

    KIND: ClassVar[str] = "release"
    SPEC: ClassVar = {"req": ("req_id", _id), "op": ("op_id", _id),
                      "reason": ("reason", lambda v, w: _reason(v, w, ("aborted", "completed")))}

    def __post_init__(self) -> None:
        _id(self.req_id, "req")
        _id(self.op_id, "op")
        _reason(self.reason, "reason", ("aborted", "completed"))


@dataclass(frozen=True)
class SyncRequest(_Message):
    """Request ``req_id``: send me the events after ``since`` (a replica that found a gap or reconnected)."""

    req_id: str
    since: int

    KIND: ClassVar[str] = "sync"
    SPEC: ClassVar = {"req": ("req_id", _id), "since": ("since", _int)}

    def __post_init__(self) -> None:
        _id(self.req_id, "req")
        _int(self.since, "since")


@dataclass(frozen=True)
class ZonesRequest(_Message):
    """Request ``req_id``: an SDSP zone update of ``boxes`` (accepted only from the ANSP's SDSP identity)."""

    req_id: str
    boxes: tuple[ZoneBox, ...]

    KIND: ClassVar[str] = "zones"
    SPEC: ClassVar = {"req": ("req_id", _id), "boxes": ("boxes", _boxes)}

    def __post_init__(self) -> None:
        _id(self.req_id, "req")
        object.__setattr__(self, "boxes", tuple(self.boxes))


Request = PlanRequest | ReleaseRequest | SyncRequest | ZonesRequest


# -- replies --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _OpAck(_Message):
    req_id: str
    op_id: str
    seq: int

    SPEC: ClassVar = {"req": ("req_id", _id), "op": ("op_id", _id), "seq": ("seq", _int)}


@dataclass(frozen=True)
class Accepted(_OpAck):
    """Reply to ``req_id``: your plan for ``op_id`` is event ``seq``."""

    KIND: ClassVar[str] = "accepted"


@dataclass(frozen=True)
class Rejected(_Message):
    """Reply to ``req_id``: your request for ``op_id`` was refused: ``reason`` (a short code), ``detail`` (a sentence);
    ``seq`` is the ANSP's last sequence number (replan on a state at least that recent)."""

    req_id: str
    op_id: str
    reason: str
    detail: str
    seq: int

    KIND: ClassVar[str] = "rejected"
    SPEC: ClassVar = {"req": ("req_id", _id), "op": ("op_id", _id), "reason": ("reason", _id),
                      "detail": ("detail", _text), "seq": ("seq", _int)}


@dataclass(frozen=True)
class Released(_OpAck):
    """Reply to ``req_id``: ``op_id`` was released by event ``seq``."""

    KIND: ClassVar[str] = "released"


@dataclass(frozen=True)
class Marked(_Message):
    """Zone update ``seq`` puts a red cell on your operation ``op_id`` (``reason`` red-zone): replan or abort it."""

    op_id: str
    seq: int
    reason: str = "red-zone"

    KIND: ClassVar[str] = "marked"
    SPEC: ClassVar = {"op": ("op_id", _id), "seq": ("seq", _int), "reason": ("reason", _id)}


@dataclass(frozen=True)
class ErrorReply(_Message):
    """Reply to ``req_id`` (None when unreadable): your message could not be read, ``code`` malformed,
    too-large, schema, unknown-kind or snapshot-needed, ``detail`` the sentence."""

    req_id: str | None
    code: str
    detail: str

    KIND: ClassVar[str] = "error"
    SPEC: ClassVar = {"req": ("req_id", _opt_id), "code": ("code", _id), "detail": ("detail", _text)}


def _events(v: Any, where: str) -> tuple[Event, ...]:
    if not isinstance(v, list) or len(v) > 10_000:
        raise SchemaError(f"{where} must be a list of events")
    return tuple(decode_event_doc(e) for e in v)


@dataclass(frozen=True, eq=False)
class EventBatch(_Message):
    """The answer to :class:`SyncRequest` ``req_id``: ``events`` in order and ``last_seq``, the ANSP's
    last seq; when ``more`` is true the replica asks again from the last event it got."""

    req_id: str
    events: tuple[Event, ...]
    last_seq: int
    more: bool = False

    KIND: ClassVar[str] = "events"
    SPEC: ClassVar = {"req": ("req_id", _id), "events": ("events", _events), "last": ("last_seq", _int),
                      "more": ("more", lambda v, w: _bool(v, w))}

    def __eq__(self, other: object) -> bool:
        return isinstance(other, EventBatch) and self.to_wire() == other.to_wire()

    __hash__ = None  # type: ignore[assignment]


def _bool(v: Any, where: str) -> bool:
    if not isinstance(v, bool):
        raise SchemaError(f"{where} must be true or false")
    return v


Reply = Accepted | Rejected | Released | Marked | ErrorReply | EventBatch


# -- codec ----------------------------------------------------------------------------------------
def encode(msg: _Message) -> bytes:
    """Compact UTF-8 JSON of any message ``msg``."""
    return json.dumps(msg.to_wire(), separators=(",", ":")).encode()


def _doc(data: bytes | str | dict) -> dict[str, Any]:
    if isinstance(data, dict):
        return data
    if len(data) > MAX_MESSAGE_BYTES:
        raise SchemaError(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}", code="too-large")
    try:
        # strictly UTF-8 without a byte-order mark (json.loads would also take UTF-16 and UTF-32),
        # and no key twice (json.loads keeps the last one silently)
        text = data.decode("utf-8") if isinstance(data, (bytes, bytearray, memoryview)) else data
        if text.startswith("\ufeff"):
            raise ValueError("a byte-order mark is not allowed")
        doc = json.loads(text, object_pairs_hook=_unique_keys)
    except (UnicodeDecodeError, ValueError) as exc:
        raise SchemaError(f"not JSON: {exc}", code="malformed") from None
    except RecursionError:
        raise SchemaError("JSON nested too deeply", code="malformed") from None
    if not isinstance(doc, dict):
        raise SchemaError(f"a message must be a JSON object, got {type(doc).__name__}", code="malformed")
    return doc


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    doc = dict(pairs)
    if len(doc) != len(pairs):
        seen: set[str] = set()
        dup = next(k for k, _ in pairs if k in seen or seen.add(k))  # type: ignore[func-returns-value]
        raise ValueError(f"key {dup!r:.40} appears twice")
    return doc


def _decoder(*classes: type[_Message]) -> Callable[[bytes | str | dict], Any]:
    table = {c.KIND: c for c in classes}

    def decode(data: bytes | str | dict) -> Any:
        """Decode the message ``data`` (bytes, str or an already parsed dict) strictly."""
        doc = _doc(data)
        kind = doc.get("kind")
        cls = table.get(kind) if isinstance(kind, str) else None
        if cls is None:
            raise SchemaError(f"unknown kind {kind!r:.40}; expected one of {sorted(table)}", code="unknown-kind")
        return cls.from_wire(doc)

    return decode


decode_event_doc = _decoder(ZonesUpdated, OperationAccepted, OperationReleased)
decode_event: Callable[[bytes | str | dict], Event] = decode_event_doc
decode_request: Callable[[bytes | str | dict], Request] = _decoder(PlanRequest, ReleaseRequest, SyncRequest,
                                                                   ZonesRequest)
decode_reply: Callable[[bytes | str | dict], Reply] = _decoder(Accepted, Rejected, Released, Marked, ErrorReply,
                                                               EventBatch)


def check_rows(rows: list, after: int, where: str) -> Iterator[Event]:
    """Decode ``(seq, body)`` rows that must be the events ``after + 1, after + 2, …`` of ``where``."""
    expected = after + 1
    for seq, body in rows:
        try:
            ev = decode_event(bytes(body))
        except SchemaError as exc:
            raise StoreError(f"event {seq} in {where} is unreadable: {exc}") from exc
        if ev.seq != seq or seq != expected:
            raise StoreError(f"{where}: event log has a hole or mismatch at seq {seq}")
        expected += 1
        yield ev
