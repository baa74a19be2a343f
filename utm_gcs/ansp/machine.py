"""Algorithm 1 as a pure state machine: requests in, events and replies out.

Rules of this file
------------------
* :meth:`Ansp.receive` is the single entry point for bytes from an operator. Any malformed input
  becomes an :class:`ErrorReply` to the sender and leaves the state unchanged; nothing here
  raises for bad input, reads a clock, sleeps or does I/O.
* The machine is the single sequencer: events get ``seq = last + 1`` and are applied to the
  :class:`Ledger` at once. The caller must make them durable before sending any reply
  (:class:`~utm_gcs.ansp.service.AnspService` does).
* Stale rule. A plan planned on the state after event ``based_on`` is stale when a later event
  changed d or q (its footprint) inside the plan's *influence region*: the plan's cells widened
  by the support of the RFTT kernel of (5), ``|Δk| <= m`` steps and ``Δi² + Δj² <= λ`` cells.
  Outside that region C_rep of every plan cell is unchanged, and a later accept only raises
  costs elsewhere, so the plan is still what its planner would choose on the current map: the
  accepted sequence is a sequential run in acceptance order. Releases and zone changes
  elsewhere can only make other paths cheaper; they do not make the plan congest anything.
* Validation (reason codes): ``outside`` (a cell off the grid or its steps), ``red-cell``,
  ``jump`` (a move longer than l), ``corner-cut`` (a move whose segment touches red, when the
  planner parameters forbid it), ``too-long``, ``duplicate-op`` (op_id in use with other cells
  or by another owner), ``unknown-owner``, ``not-owner``, ``unknown-op``, ``stale``,
  ``too-old`` (based_on is older than the kept history), ``future`` (based_on > last seq),
  ``quota`` (the operator holds ``max_live_ops``), ``demand-limit`` (a (t, x) of the plan holds
  ``max_demand`` operations already), ``forbidden`` (a zone update from someone other than the SDSP).
  The checks run in that order, so adding the last two changed no earlier decision.
* Idempotence: the answer to a plan or release request is kept by (operator, request id); the
  same request again gets the same answer, even after its operation was released.
"""

from __future__ import annotations

import collections
import hashlib
import itertools
from dataclasses import dataclass, field, replace
from collections.abc import Callable, Iterable

import numpy as np
from numpy.typing import NDArray

from mission.airspace import Zone, plan_indices
from mission.costmap import kernel
from mission.planners import moves
from mission.scenario import Scenario
from utm_gcs.ansp.errors import SchemaError
from utm_gcs.ansp.ledger import Ledger, apply_boxes
from utm_gcs.ansp.messages import (MAX_MESSAGE_BYTES, MAX_PLAN_CELLS, Accepted, ErrorReply, Event, EventBatch, Marked,
                                   OperationAccepted, OperationReleased, PlanRequest, Rejected, Released,
                                   ReleaseRequest, Reply, Request, SyncRequest, ZoneBox, ZonesRequest,
                                   ZonesUpdated, decode_request, encode)

__all__ = ["Ansp", "AnspConfig", "Outcome"]


@dataclass(frozen=True)
class AnspConfig:
    """Settings of the ANSP machine.

    Attributes
    ----------
    operators : frozenset of str or None
        Known operator identities; ``None`` accepts any (the broker's authentication is then
        the only gate).
    sdsp : str
        The identity allowed to send zone updates.
    checksum_every : int
        Every N-th event carries the checksum of d and q.
    history : int
        How many past events the stale check can look back over.
    sync_batch : int
        Most events in one :class:`EventBatch`.
    max_demand : int
        Most operations one (t, x) may hold: a plan that would raise d above it is rejected
        (``demand-limit``); at most 32767, what int16 d holds.
    max_live_ops : int
        Most live operations one operator may hold (``quota``).
    sync_per_s, sync_burst : float
        The sync requests one operator gets answered: ``sync_burst`` at once, then
        ``sync_per_s`` a second (more get ``rate-limited``); applies when the caller passes ``now``.
    answers_kept : int
        How many plan and release answers are kept by (operator, request id), so that a re-sent
        request gets the very answer it got first (also after its operation was released).
    """

    operators: frozenset[str] | None = None
    sdsp: str = "sdsp"
    checksum_every: int = 10
    history: int = 100_000
    sync_batch: int = 500
    max_demand: int = 1000
    max_live_ops: int = 10_000
    answers_kept: int = 100_000
    sync_per_s: float = 20.0
    sync_burst: float = 40.0

    def __post_init__(self) -> None:
        if self.operators is not None:
            object.__setattr__(self, "operators", frozenset(self.operators))
        for name in ("checksum_every", "history", "sync_batch", "max_demand", "max_live_ops", "answers_kept"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if not (self.sync_per_s > 0 and self.sync_burst >= 1):
            raise ValueError(f"sync_per_s must be > 0 and sync_burst >= 1, got {self.sync_per_s}, {self.sync_burst}")
        if self.max_demand > np.iinfo(np.int16).max:
            raise ValueError(f"max_demand must be at most {np.iinfo(np.int16).max} (d is int16), got {self.max_demand}")


@dataclass
class Outcome:
    """What one input produced: ``events`` to persist then broadcast, ``replies`` as (operator, reply)."""

    events: list[Event] = field(default_factory=list)
    replies: list[tuple[str, Reply]] = field(default_factory=list)


class Ansp:
    """The ANSP of Algorithm 1 over an ordered event log.

    Parameters
    ----------
    scenario : Scenario
    config : AnspConfig
    events : iterable of Event
        The log so far (from the store), replayed in order to rebuild the state.
    snapshot : bytes or None
        A snapshot to start from before ``events`` (events up to its seq are skipped).
    archive : callable ``(since, limit) -> list of Event or None``, optional
        Where sync requests older than the in-memory tail are answered from (the event store);
        None when it cannot be read now (the sync is then answered "snapshot-needed").
    """

    def __init__(self, scenario: Scenario, config: AnspConfig | None = None, *,
                 events: Iterable[Event] = (), snapshot: bytes | None = None,
                 archive: Callable[[int, int], list[Event] | None] | None = None) -> None:
        self.config = config or AnspConfig()
        self._archive = archive
        self.scenario = scenario
        self.ledger = Ledger(scenario, checksum_every=self.config.checksum_every)
        if snapshot is not None:
            self.ledger.load_snapshot(snapshot)
        self.history_start = self.ledger.seq  # footprints are known for events after this
        self._footprints: collections.deque[tuple[int, NDArray[np.intp]]] = collections.deque(
            maxlen=self.config.history)
        self._log_tail: collections.deque[Event] = collections.deque(maxlen=self.config.history)
        self._sync_tokens: dict[str, tuple[float, float]] = {}
        self._answers: collections.OrderedDict[tuple[str, str], tuple[bytes, Reply]] = collections.OrderedDict()
        self._live_by_owner: collections.Counter[str] = collections.Counter(r.owner for r in self.ledger.ops.values())
        for ev in events:
            if ev.seq > self.ledger.seq:
                self._apply(ev)
        g = scenario.grid
        self._offsets, swept = moves(scenario.planner.l)
        self._swept = {(int(dx), int(dy)): s for (dx, dy), s in zip(self._offsets.tolist(), swept)}
        w_t, w_s = kernel(scenario.cost)
        m, r = w_t.size // 2, w_s.shape[0] // 2
        dk, di, dj = np.meshgrid(np.arange(-m, m + 1), np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
        keep = np.broadcast_to(w_s > 0, dk.shape)
        self._influence = np.stack([dk[keep], di[keep], dj[keep]], axis=1)
        self._shape = g.shape

    # -- state ----------------------------------------------------------------------------------
    @property
    def seq(self) -> int:
        return self.ledger.seq

    def apply(self, ev: Event) -> None:
        """Apply ``ev``, the next event of the log decided by another ANSP process (a standby follows
        the leader this way, keeping the footprints the stale rule needs when it takes over)."""
        self._apply(ev)

    def _apply(self, ev: Event) -> None:
        fp = self.ledger.footprint(ev)
        gone = self.ledger.ops.get(ev.op_id) if isinstance(ev, OperationReleased) else None
        self.ledger.apply(ev)
        if isinstance(ev, OperationAccepted):
            self._live_by_owner[ev.owner] += 1
        elif gone is not None:
            self._live_by_owner[gone.owner] -= 1
        self._footprints.append((ev.seq, fp))
        self._log_tail.append(ev)
        if len(self._footprints) == self._footprints.maxlen:
            self.history_start = self._footprints[0][0] - 1

    def _emit(self, ev: Event, out: Outcome) -> Event:
        self._apply(ev)
        if self.ledger.wants_checksum(ev.seq):
            ev = replace(ev, checksum=self.ledger.checksum())
            self._log_tail[-1] = ev
        out.events.append(ev)
        return ev

    # -- entry points -----------------------------------------------------------------------------
    def receive(self, sender: str, data: bytes, now: float | None = None) -> Outcome:
        """Handle the bytes ``data`` from ``sender`` (the topic's operator name) at time ``now``
        (seconds of any monotonic clock; None: no sync rate limit). Never raises for bad input."""
        out = Outcome()
        try:
            req = decode_request(data)
        except SchemaError as exc:
            out.replies.append((sender, ErrorReply(_req_id_of(data), exc.code, str(exc)[:1000])))
            return out
        return self.handle(sender, req, now)

    def handle(self, sender: str, req: Request, now: float | None = None) -> Outcome:
        """Handle one decoded request ``req`` from ``sender`` at time ``now`` (see :meth:`receive`)."""
        out = Outcome()
        if isinstance(req, SyncRequest):
            if now is not None and not self._sync_allowed(sender, now):
                out.replies.append(
                    (
                        sender,
                        ErrorReply(
                            req.req_id,
                            "rate-limited",
                            f"more than {self.config.sync_per_s:g} syncs a second; ask again later",
                        ),
                    )
                )
            else:
                self._sync(sender, req, out)
        elif isinstance(req, ZonesRequest):
            if sender != self.config.sdsp:
                out.replies.append((sender, Rejected(req.req_id, "zones", "forbidden",
                                                     f"only {self.config.sdsp!r} may update zones", self.seq)))
            else:
                self.update_zones(req.boxes, out=out)
                out.replies.append((sender, Accepted(req.req_id, "zones", self.seq)))
        elif self.config.operators is not None and sender not in self.config.operators:
            out.replies.append((sender, Rejected(req.req_id, req.op_id, "unknown-owner",
                                                 f"operator {sender!r} is not registered with this ANSP", self.seq)))
        elif self._answered(sender, req) is not None:  # a re-sent request: the same answer again
            out.replies.append((sender, self._answered(sender, req)))  # type: ignore[arg-type]
        else:
            (self._plan if isinstance(req, PlanRequest) else self._release)(sender, req, out)  # type: ignore[operator]
            self._remember(sender, req, out.replies[-1][1])
        return out

    def _answered(self, sender: str, req: PlanRequest | ReleaseRequest) -> Reply | None:
        """The kept answer to ``req`` if ``sender`` sent this very request (same id and content) before."""
        kept = self._answers.get((sender, req.req_id))
        return kept[1] if kept is not None and kept[0] == _request_digest(req) else None

    def _remember(self, sender: str, req: PlanRequest | ReleaseRequest, reply: Reply) -> None:
        if isinstance(reply, Rejected) and reply.reason in ("future", "too-old"):
            return  # answers about the moment, not the request: asking again later may differ
        self._answers[(sender, req.req_id)] = (_request_digest(req), reply)
        while len(self._answers) > self.config.answers_kept:
            self._answers.popitem(last=False)

    def update_zones(self, boxes: Iterable[ZoneBox], *, out: Outcome | None = None) -> Outcome:
        """An SDSP update (Algorithm 1 lines 4-6) of zone ``boxes``: emits :class:`ZonesUpdated` and
        marks the live operations that now cross red, telling each owner with :class:`Marked`.
        The event and replies are added to ``out`` when given (else to a new :class:`Outcome`)."""
        out = out or Outcome()
        boxes = tuple(boxes)
        new = apply_boxes(self.ledger.airspace.zones, boxes)
        affected = tuple(op for op in self.ledger.crossing_red(new) if self.ledger.ops[op].marked is None)
        ev = self._emit(ZonesUpdated(self.seq + 1, boxes, affected), out)
        for op in affected:
            out.replies.append((self.ledger.ops[op].owner, Marked(op, ev.seq)))
        return out

    def expire(self, now_step: int) -> Outcome:
        """Release (reason ``expired``) every live operation whose last step is before ``now_step``."""
        out = Outcome()
        done = [op for op, r in sorted(self.ledger.ops.items(), key=lambda kv: kv[1].seq)
                if int(r.cells[-1, 0]) < now_step]
        for op in done:
            self._emit(OperationReleased(self.seq + 1, op, "expired"), out)
        return out

    def events_after(self, since: int, limit: int) -> list[Event] | None:
        """Events ``since + 1 …`` (at most ``limit``) from the kept tail, or None if not all are kept."""
        if since >= self.seq:
            return []
        if not self._log_tail or self._log_tail[0].seq > since + 1:
            return None if self._archive is None else self._archive(since, limit)
        first = self._log_tail[0].seq
        return [
            self._log_tail[i] for i in range(since + 1 - first, min(len(self._log_tail), since + 1 - first + limit))
        ]

    # -- requests -------------------------------------------------------------------------------
    def _reject(
        self, sender: str, req: PlanRequest | ReleaseRequest, reason: str, detail: str, out: Outcome
    ) -> Outcome:
        out.replies.append((sender, Rejected(req.req_id, req.op_id, reason, detail[:1000], self.seq)))
        return out

    def _plan(self, sender: str, req: PlanRequest, out: Outcome) -> Outcome:
        led = self.ledger
        rec = led.ops.get(req.op_id)
        if rec is not None or req.op_id in led.released:
            if rec is not None and rec.owner == sender and np.array_equal(rec.cells, req.cells):
                out.replies.append((sender, Accepted(req.req_id, req.op_id, rec.seq)))  # a duplicate delivery
                return out
            return self._reject(sender, req, "duplicate-op", f"operation {req.op_id!r} already exists", out)
        problem = self.validate(req.cells)
        if problem is not None:
            return self._reject(sender, req, *problem, out)
        if req.based_on > self.seq:
            return self._reject(
                sender, req, "future", f"based_on {req.based_on} is after the last event {self.seq}", out
            )
        if req.based_on < self.history_start:
            return self._reject(sender, req, "too-old", f"based_on {req.based_on} is older than the kept history "
                                f"(from {self.history_start}); resync and replan", out)
        conflict = self.conflict(req.cells, req.based_on)
        if conflict is not None:
            return self._reject(sender, req, "stale", f"event {conflict} changed the map inside the plan's "
                                "influence region; replan on the current state", out)
        if self._live_by_owner[sender] >= self.config.max_live_ops:
            return self._reject(sender, req, "quota", f"operator {sender!r} already holds "
                                f"{self.config.max_live_ops} live operations", out)
        full = self.ledger.d.reshape(-1)[plan_indices(self.scenario.grid, req.cells)] >= self.config.max_demand
        if full.any():
            n = int(np.argmax(full))
            return self._reject(sender, req, "demand-limit", f"plan row {n} {req.cells[n].tolist()} already holds "
                                f"{self.config.max_demand} operations, the most one (t, x) may hold", out)
        ev = self._emit(OperationAccepted(self.seq + 1, req.op_id, sender, req.cells), out)
        out.replies.append((sender, Accepted(req.req_id, req.op_id, ev.seq)))
        return out

    def _release(self, sender: str, req: ReleaseRequest, out: Outcome) -> Outcome:
        led = self.ledger
        rec = led.ops.get(req.op_id)
        if rec is None:
            if req.op_id in led.released:
                out.replies.append((sender, Released(req.req_id, req.op_id, led.released[req.op_id])))
                return out
            return self._reject(sender, req, "unknown-op", f"no live operation {req.op_id!r}", out)
        if rec.owner != sender:
            return self._reject(sender, req, "not-owner", f"operation {req.op_id!r} belongs to another operator", out)
        ev = self._emit(OperationReleased(self.seq + 1, req.op_id, req.reason), out)
        out.replies.append((sender, Released(req.req_id, req.op_id, ev.seq)))
        return out

    def _sync_allowed(self, sender: str, now: float) -> bool:
        """A token bucket per sender: ``sync_burst`` syncs at once, ``sync_per_s`` a second after."""
        tokens, then = self._sync_tokens.get(sender, (float(self.config.sync_burst), now))
        tokens = min(float(self.config.sync_burst), tokens + max(0.0, now - then) * self.config.sync_per_s)
        ok = tokens >= 1.0
        self._sync_tokens[sender] = (tokens - 1.0 if ok else tokens, now)
        return ok

    def _sync(self, sender: str, req: SyncRequest, out: Outcome) -> None:
        evs = self.events_after(req.since, self.config.sync_batch)
        if evs is None:
            out.replies.append((sender, ErrorReply(req.req_id, "snapshot-needed",
                                                   f"events after {req.since} are no longer kept; load the snapshot")))
            return
        budget, n = MAX_MESSAGE_BYTES // 2, 0  # keep the reply well inside what a receiver accepts
        while n < len(evs) and (n == 0 or budget > 0):
            budget -= len(encode(evs[n]))
            n += 1
        evs = evs[:n]
        more = bool(evs) and evs[-1].seq < self.seq
        out.replies.append((sender, EventBatch(req.req_id, tuple(evs), self.seq, more)))

    # -- checks ---------------------------------------------------------------------------------
    def validate(self, cells: NDArray[np.int64]) -> tuple[str, str] | None:
        """``(reason, detail)`` when ``cells`` is not a valid plan on the current zones, else None."""
        g = self.scenario.grid
        if cells.shape[0] > MAX_PLAN_CELLS:
            return "too-long", f"plan has {cells.shape[0]} cells, at most {MAX_PLAN_CELLS} allowed"
        try:
            idx = plan_indices(g, cells)
        except ValueError as exc:
            return "outside", str(exc)
        zones = self.ledger.airspace.zones
        red = zones.reshape(-1)[idx] == Zone.RED
        if red.any():
            n = int(np.argmax(red))
            return "red-cell", f"plan row {n} {cells[n].tolist()} is a red cell"
        step = np.diff(cells[:, 1:], axis=0)
        l = self.scenario.planner.l
        far = (step * step).sum(axis=1) > l * l + 1e-9
        if far.any():
            n = int(np.argmax(far))
            return "jump", f"move {n} {cells[n].tolist()} -> {cells[n + 1].tolist()} is longer than l = {l:g}"
        if self.scenario.planner.no_corner_cut:
            # every move's swept cells at once: the first move whose segment touches red, at step
            # k or k + 1, is the one reported (as a loop over the moves would find it)
            swept = [self._swept[(dx, dy)] for dx, dy in step.tolist()]
            lens = np.fromiter((sw.shape[0] for sw in swept), dtype=np.intp, count=len(swept))
            if lens.sum():
                rows = np.repeat(np.arange(len(swept)), lens)
                off = np.concatenate([sw for sw in swept if sw.shape[0]])
                k, si, sj = cells[rows, 0], cells[rows, 1] + off[:, 0], cells[rows, 2] + off[:, 1]
                ok = (si >= 0) & (si < g.nx) & (sj >= 0) & (sj < g.ny)
                k, si, sj, rows = k[ok], si[ok], sj[ok], rows[ok]
                touch = (zones[k, si, sj] == Zone.RED) | (zones[k + 1, si, sj] == Zone.RED)
                if touch.any():
                    n = int(rows[touch].min())
                    return "corner-cut", f"move {n} {cells[n].tolist()} -> {cells[n + 1].tolist()} touches a red cell"
        return None

    def influence(self, cells: NDArray[np.int64]) -> NDArray[np.bool_]:
        """(|Ω|,) bool: the plan's influence region (cells widened by the kernel support of (5))."""
        t = cells[:, None, :] + self._influence[None, :, :]
        t = t.reshape(-1, 3)
        n, nx, ny = self._shape
        ok = (t[:, 0] >= 0) & (t[:, 0] < n) & (t[:, 1] >= 0) & (t[:, 1] < nx) & (t[:, 2] >= 0) & (t[:, 2] < ny)
        t = t[ok]
        mask = np.zeros(n * nx * ny, dtype=bool)
        mask[np.ravel_multi_index((t[:, 0], t[:, 1], t[:, 2]), self._shape)] = True
        return mask

    def conflict(self, cells: NDArray[np.int64], based_on: int) -> int | None:
        """The earliest event after ``based_on`` whose footprint meets the influence region of ``cells``."""
        if based_on >= self.seq:
            return None
        mask = self.influence(cells)
        first = self._footprints[0][0] if self._footprints else self.seq + 1
        # forward from based_on: the first hit is the earliest, so stop there
        for seq, fp in itertools.islice(self._footprints, max(0, based_on + 1 - first), None):
            if fp.size and mask[fp].any():
                return seq
        return None


def _request_digest(req: PlanRequest | ReleaseRequest) -> bytes:
    return hashlib.blake2b(encode(req), digest_size=16).digest()


def _req_id_of(data: bytes) -> str | None:
    """The ``req`` of a message that failed validation, when it can be read, so the error pairs up."""
    import json

    try:
        doc = json.loads(data) if len(data) <= 1 << 20 else None
        req = doc.get("req") if isinstance(doc, dict) else None
        return ErrorReply.SPEC["req"][1](req, "req")
    except (ValueError, TypeError, SchemaError, RecursionError):
        return None
