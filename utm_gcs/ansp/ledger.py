"""The airspace state that follows from the event log alone, and its snapshots.

Rules of this file
------------------
* :class:`Ledger` is the only place where an event changes d or q. The ANSP and every replica
  apply the same events in the same order through it, so their int16 d and q (and hence κ,
  a pure function of them) are bit-identical.
* Events apply strictly in order: ``seq`` must be ``last + 1``. A replayed duplicate
  (``seq <= last``) is ignored when it equals what was applied (checked over the last
  ``verify_duplicates`` events; a different one raises :class:`ReplicaDiverged`); a later one
  raises :class:`SequenceGap`. An event that contradicts the state (releasing an unknown operation)
  raises :class:`LedgerError` and changes nothing.
* When a :class:`~mission.costmap.CostMap` is attached, demand and zones change through it, so
  its C_rep follows incrementally (the operators' case); otherwise the :class:`Airspace` is
  changed directly (the ANSP's case).

Snapshot format (binary, for late joiners and restarts)::

    b"UTMS" | u8 version=1 | u32 big-endian header length | header (UTF-8 JSON) | zlib(zones ‖ d)

The header holds ``seq``, ``shape``, ``fingerprint`` (of the airspace configuration), the live
operations ``{op: [owner, seq, t0, xy, marked_seq]}``, the released ``{op: seq}``, and ``sum``,
the checksum of d and q, and ``inc``, the incarnation of the ANSP's event log (a random id
its store got when it was created; absent or null in older snapshots). ``zones`` is uint8 and ``d``
little-endian int16, both C order. Loading checks the fingerprint, that d equals the sum of the live
operations, and the checksum.
"""

from __future__ import annotations

import collections
import hashlib
import json
import struct
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.airspace import Airspace, Zone, plan_indices
from mission.costmap import CostMap
from mission.scenario import Scenario
from utm_gcs.ansp.errors import LedgerError, ReplicaDiverged, SequenceGap, StoreError
from utm_gcs.ansp.messages import (Event, OperationAccepted, OperationReleased, ZoneBox,
                                   _cells_to_wire, cells_from_wire, encode)

__all__ = [
    "Ledger",
    "OpRecord",
    "checksum",
    "fingerprint",
    "apply_boxes",
    "encode_snapshot",
    "snapshot_seq",
    "snapshot_origin",
    "SNAPSHOT_MAGIC",
]

SNAPSHOT_MAGIC = b"UTMS"
_VERSION = 1


def checksum(d: NDArray[np.int16], q: NDArray[np.int16]) -> str:
    """16 hex digits of BLAKE2b over the little-endian bytes of ``d`` and then ``q``."""
    h = hashlib.blake2b(digest_size=8)
    h.update(memoryview(np.ascontiguousarray(d, dtype="<i2")).cast("B"))  # no copy when already "<i2"
    h.update(memoryview(np.ascontiguousarray(q, dtype="<i2")).cast("B"))
    return h.hexdigest()


def fingerprint(sc: Scenario) -> str:
    """What ANSP and operators must agree on in scenario ``sc``: grid, base zones, ρ, q_max, ε1, ε2,
    cost and planner parameters; 16 hex digits."""
    h = hashlib.blake2b(digest_size=8)
    g = sc.grid
    h.update(json.dumps([g.nx, g.ny, g.n_steps, g.cell_m, g.dt_s, g.epoch_s, sc.q_max,
                         sorted(sc.cost.to_dict().items()), sc.planner.l, sc.planner.no_corner_cut]).encode())
    h.update(np.ascontiguousarray(np.broadcast_to(sc.zones, g.shape[1:]) if sc.zones.ndim == 2 else sc.zones,
                                  dtype=np.uint8).tobytes())
    h.update(np.ascontiguousarray(np.broadcast_to(np.asarray(sc.rho), g.shape), dtype="<i8").tobytes())
    return h.hexdigest()


def apply_boxes(zones: NDArray[np.uint8], boxes: tuple[ZoneBox, ...]) -> NDArray[np.uint8]:
    """A copy of ``zones`` (n_steps, nx, ny) with each box set in order; boxes are cut to the grid."""
    out = np.array(zones, dtype=np.uint8, copy=True)
    for b in boxes:
        out[b.k0:b.k1, b.i0:b.i1, b.j0:b.j1] = b.zone
    return out


@dataclass(frozen=True, eq=False)
class OpRecord:
    """A live operation: its ``owner``, ``seq`` of the event that accepted it, its ``cells``, and
    ``marked``, the seq of the zone update that put red on it (None if none did)."""

    owner: str
    seq: int
    cells: NDArray[np.int64]
    marked: int | None = None


class Ledger:
    """d, q, zones and the live operations after events ``1 … seq``.

    Parameters
    ----------
    scenario : Scenario
        The airspace configuration (grid, base zones, ρ, q_max, parameters).
    costmap : bool
        Keep an incremental RFTT :class:`CostMap` on the state (operators) or not (ANSP).
    checksum_every : int
        Events whose ``seq`` is a multiple of this carry (and are checked against) :func:`checksum`.
    verify_duplicates : int
        Keep digests of this many last applied events and check every duplicate against them
        (replicas, which take events from the bus); 0 checks none (the ANSP, which makes them).
    """

    def __init__(self, scenario: Scenario, *, costmap: bool = False, checksum_every: int = 10,
                 verify_duplicates: int = 0) -> None:
        if checksum_every < 1:
            raise ValueError("checksum_every must be >= 1")
        self.scenario = scenario
        self.fingerprint = fingerprint(scenario)
        self.checksum_every = int(checksum_every)
        self.airspace: Airspace = scenario.airspace()
        self.costmap: CostMap | None = CostMap(self.airspace, scenario.cost) if costmap else None
        self.seq = 0
        self.ops: dict[str, OpRecord] = {}
        self.released: dict[str, int] = {}
        self.last_sum: str | None = None
        #: the ANSP's event log this state follows (a random id of the store; None: not known yet)
        self.incarnation: str | None = None
        # digests of the last ``verify_duplicates`` applied events, so a duplicate that differs
        # from what was applied (a forged or foreign event) is caught instead of dropped
        self._digests: collections.OrderedDict[int, bytes] = collections.OrderedDict()
        self._keep_digests = int(verify_duplicates)

    # -- reading ----------------------------------------------------------------------------------
    @property
    def d(self) -> NDArray[np.int16]:
        return self.airspace.d

    @property
    def q(self) -> NDArray[np.int16]:
        return self.airspace.q

    def checksum(self) -> str:
        return checksum(self.airspace.d, self.airspace.q)

    def wants_checksum(self, seq: int) -> bool:
        """Whether event ``seq`` carries the checksum (every ``checksum_every``-th)."""
        return seq % self.checksum_every == 0

    # -- applying -------------------------------------------------------------------------------
    def footprint(self, event: Event) -> NDArray[np.intp]:
        """Flat indices of Ω whose d or q the event changes (on the current state, before applying)."""
        g = self.airspace.grid
        if isinstance(event, OperationAccepted):
            return plan_indices(g, event.cells)
        if isinstance(event, OperationReleased):
            rec = self.ops.get(event.op_id)
            return plan_indices(g, rec.cells) if rec else np.zeros(0, dtype=np.intp)
        new = apply_boxes(self.airspace.zones, event.boxes)
        return np.flatnonzero(new.reshape(-1) != self.airspace.zones.reshape(-1))

    def apply(self, event: Event) -> bool:
        """Apply the next event. Returns False for a duplicate of an applied event (ignored).

        Raises :class:`SequenceGap` when events are missing, :class:`LedgerError` when the event
        contradicts the state, :class:`ReplicaDiverged` when its checksum does not match.
        """
        if event.seq <= self.seq:
            seen = self._digests.get(event.seq)
            if seen is not None and seen != _digest(event):
                raise ReplicaDiverged(f"event {event.seq} differs from the event {event.seq} applied before: a "
                                      "forged event, or the ANSP's log changed under this replica", seq=event.seq)
            return False
        if event.seq != self.seq + 1:
            raise SequenceGap(f"event {event.seq} arrived but {self.seq + 1} is next", expected=self.seq + 1,
                              got=event.seq)
        if isinstance(event, OperationAccepted):
            if event.op_id in self.ops or event.op_id in self.released:
                raise LedgerError(f"event {event.seq} accepts {event.op_id!r}, which already exists")
            self._change_demand(event.cells, +1)
            self.ops[event.op_id] = OpRecord(event.owner, event.seq, event.cells)
        elif isinstance(event, OperationReleased):
            rec = self.ops.get(event.op_id)
            if rec is None:
                raise LedgerError(f"event {event.seq} releases {event.op_id!r}, which is not live")
            self._change_demand(rec.cells, -1)
            del self.ops[event.op_id]
            self.released[event.op_id] = event.seq
        else:
            new = apply_boxes(self.airspace.zones, event.boxes)
            if self.costmap is not None:
                self.costmap.set_zones(new)
            else:
                self.airspace.set_zones(new)
            for op in event.affected:
                if op in self.ops:
                    rec = self.ops[op]
                    self.ops[op] = OpRecord(rec.owner, rec.seq, rec.cells, event.seq)
        self.seq = event.seq
        if self._keep_digests:
            self._digests[event.seq] = _digest(event)
            if len(self._digests) > self._keep_digests:
                self._digests.popitem(last=False)
        if event.checksum is not None:
            mine = self.checksum()
            if mine != event.checksum:
                raise ReplicaDiverged(f"after event {event.seq} d and q hash to {mine}, the ANSP says "
                                      f"{event.checksum}", seq=event.seq)
            self.last_sum = mine
        return True

    def _change_demand(self, cells: NDArray[np.int64], sign: int) -> None:
        try:
            if self.costmap is not None:
                (self.costmap.add_plan if sign > 0 else self.costmap.remove_plan)(cells)
            else:
                self.airspace.add_plan(cells, sign)
        except ValueError as exc:
            raise LedgerError(f"cannot apply plan: {exc}") from exc

    def crossing_red(self, zones: NDArray[np.uint8]) -> list[str]:
        """Live operations that hold a red cell of ``zones``, in acceptance order."""
        red = zones.reshape(-1) == Zone.RED
        g = self.airspace.grid
        return [op for op, rec in sorted(self.ops.items(), key=lambda kv: kv[1].seq)
                if red[plan_indices(g, rec.cells)].any()]

    # -- snapshots ------------------------------------------------------------------------------
    def snapshot(self) -> bytes:
        """The binary snapshot of the module notes."""
        return encode_snapshot(self)

    def load_snapshot(self, data: bytes) -> None:
        """Replace the whole state by the snapshot ``data`` (raises :class:`StoreError` on a bad or foreign one)."""
        header, zones, d = _decode_snapshot(data, self.airspace.grid.shape)
        if header["fingerprint"] != self.fingerprint:
            raise StoreError(f"snapshot is of another airspace configuration ({header['fingerprint']} vs "
                             f"{self.fingerprint})")
        ops = {op: OpRecord(v[0], int(v[1]), cells_from_wire(v[2], v[3]), v[4]) for op, v in header["ops"].items()}
        air = self.scenario.airspace()
        air.set_zones(zones)
        for rec in ops.values():
            air.add_plan(rec.cells, +1)
        if not np.array_equal(air.d, d):
            raise StoreError("snapshot d is not the sum of its operations")
        if checksum(air.d, air.q) != header["sum"]:
            raise StoreError("snapshot checksum does not match its arrays")
        self.airspace = air
        self.costmap = CostMap(air, self.scenario.cost) if self.costmap is not None else None
        self.ops = ops
        self.released = {k: int(v) for k, v in header["released"].items()}
        self.seq = int(header["seq"])
        self.last_sum = header["sum"]
        self.incarnation = header.get("inc")
        self._digests.clear()


def encode_snapshot(ledger: Ledger) -> bytes:
    """The binary snapshot (module notes) of the state of ``ledger``."""
    a = ledger.airspace
    header = {
        "seq": ledger.seq,
        "shape": list(a.grid.shape),
        "fingerprint": ledger.fingerprint,
        "ops": {op: [r.owner, r.seq, *_cells_to_wire(r.cells).values(), r.marked] for op, r in ledger.ops.items()},
        "released": ledger.released,
        "sum": ledger.checksum(),
        "inc": ledger.incarnation,
    }
    hb = json.dumps(header, separators=(",", ":")).encode()
    body = zlib.compress(a.zones.astype(np.uint8).tobytes() + a.d.astype("<i2").tobytes(), 6)
    return SNAPSHOT_MAGIC + struct.pack(">BI", _VERSION, len(hb)) + hb + body


def snapshot_seq(data: bytes) -> int:
    """The sequence number the snapshot ``data`` was taken at (raises :class:`StoreError` if unreadable)."""
    return snapshot_origin(data)[0]


def snapshot_origin(data: bytes) -> tuple[int, str | None, str]:
    """``(seq, incarnation, fingerprint)`` of the snapshot ``data``: where in which event log, of
    which airspace configuration, it was taken (raises :class:`StoreError` if unreadable)."""
    try:
        if data[:4] != SNAPSHOT_MAGIC:
            raise ValueError("bad magic")
        (n,) = struct.unpack(">I", data[5:9])
        header = json.loads(data[9:9 + n])
        inc = header.get("inc")
        return int(header["seq"]), None if inc is None else str(inc), str(header["fingerprint"])
    except (ValueError, KeyError, TypeError, AttributeError, struct.error) as exc:
        raise StoreError(f"unreadable snapshot: {exc}") from exc


def _digest(event: Event) -> bytes:
    return hashlib.blake2b(encode(event), digest_size=16).digest()


def _decode_snapshot(data: bytes, shape: tuple[int, int, int]) -> tuple[dict[str, Any], NDArray, NDArray]:
    try:
        if data[:4] != SNAPSHOT_MAGIC:
            raise ValueError("not a snapshot (bad magic)")
        version, n = struct.unpack(">BI", data[4:9])
        if version != _VERSION:
            raise ValueError(f"snapshot version {version} is not {_VERSION}")
        header = json.loads(data[9:9 + n])
        if list(header["shape"]) != list(shape):
            raise ValueError(f"snapshot shape {header['shape']} is not {list(shape)}")
        size = int(np.prod(shape))
        raw = zlib.decompress(data[9 + n:], bufsize=3 * size)
        if len(raw) != 3 * size:
            raise ValueError("snapshot arrays have the wrong size")
        zones = np.frombuffer(raw[:size], dtype=np.uint8).reshape(shape)
        d = np.frombuffer(raw[size:], dtype="<i2").reshape(shape).astype(np.int16)
        for key in ("seq", "fingerprint", "ops", "released", "sum"):
            header[key]  # noqa: B018 - presence check
        return header, zones, d
    except (ValueError, KeyError, TypeError, struct.error, zlib.error) as exc:
        raise StoreError(f"unreadable snapshot: {exc}") from exc
