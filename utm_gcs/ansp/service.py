"""The ANSP machine bound to its durable event store (synchronous; the asyncio runner calls it).

Every entry point persists the events an input produced *before* returning the replies and
events for the caller to send: nothing is acknowledged that is not on disk.
"""

from __future__ import annotations

from mission.scenario import Scenario
from utm_gcs.ansp.errors import StoreError, StoreUnavailable
from utm_gcs.ansp.machine import Ansp, AnspConfig, Outcome
from utm_gcs.ansp.messages import Event, ZoneBox
from utm_gcs.ansp.store import EventStore

__all__ = ["AnspService"]


class AnspService:
    """:class:`Ansp` + :class:`EventStore`; restarts from the latest snapshot and the log after it.

    Parameters
    ----------
    scenario : Scenario
    store : EventStore or PgEventStore
        The sqlite file of one process, or the PostgreSQL log several processes share (one leads,
        the others :meth:`follow` it).
    config : AnspConfig
    snapshot_every : int
        Store a snapshot every this many events (restart then replays at most that many).
    """

    def __init__(self, scenario: Scenario, store: EventStore, config: AnspConfig | None = None, *,
                 snapshot_every: int = 200) -> None:
        self.store = store
        self.snapshot_every = int(snapshot_every)
        snap = store.latest_snapshot()
        after = snap[0] if snap else 0
        self.ansp = Ansp(scenario, config, snapshot=snap[1] if snap else None, events=store.events(after=after),
                         archive=self._archive)
        self.ansp.ledger.incarnation = store.incarnation  # its snapshots name the log they belong to
        self._last_snapshot = after
        self._broken = False

    @property
    def seq(self) -> int:
        return self.ansp.seq

    def receive(self, sender: str, data: bytes) -> Outcome:
        """:meth:`Ansp.receive` of ``data`` from ``sender``, with the resulting events committed to disk first."""
        return self._commit_now(self.decide(sender, data))

    def update_zones(self, boxes: tuple[ZoneBox, ...]) -> Outcome:
        """:meth:`Ansp.update_zones` of ``boxes``, committed."""
        return self._commit_now(self.ansp.update_zones(boxes))

    def expire(self, now_step: int) -> Outcome:
        """:meth:`Ansp.expire` at ``now_step``, committed."""
        return self._commit_now(self.ansp.expire(now_step))

    def decide(self, sender: str, data: bytes, now: float | None = None) -> Outcome:
        """:meth:`Ansp.receive` of ``data`` from ``sender`` at ``now`` without committing: the caller must
        :meth:`commit` the events before it sends any reply (the pipelined runner commits many
        decisions at once)."""
        if self._broken:
            raise StoreError("an earlier write failed: the in-memory state is ahead of the disk; restart")
        return self.ansp.receive(sender, data, now)

    def snapshot_due(self) -> tuple[int, bytes] | None:
        """``(seq, snapshot)`` when the store is due a snapshot of the state now (then pass it to
        :meth:`commit` with the events up to ``seq``), else None."""
        if self.seq - self._last_snapshot < self.snapshot_every:
            return None
        self._last_snapshot = self.seq
        return self.seq, self.snapshot()

    def snapshot(self) -> bytes:
        return self.ansp.ledger.snapshot()

    def _archive(self, since: int, limit: int) -> list[Event] | None:
        try:
            return list(self.store.events(after=since, limit=limit))
        except StoreUnavailable:
            return None  # the sync is answered "snapshot-needed": the retained snapshot serves it

    def follow(self, limit: int = 2000) -> int:
        """Apply the events other processes appended to the shared store since our seq, at most
        ``limit`` of them (a standby following the leader); returns how many."""
        n = 0
        for ev in self.store.events(after=self.seq, limit=limit):
            self.ansp.apply(ev)
            n += 1
        return n

    def events_after(self, since: int, limit: int = 500) -> list[Event]:
        """At most ``limit`` events after ``since``, from the store."""
        return list(self.store.events(after=since, limit=limit))

    def commit(self, events: list[Event], snapshot: tuple[int, bytes] | None = None) -> None:
        """Make ``events`` (consecutive seqs, then the optional ``(seq, snapshot)``) durable in one
        transaction: one fsync for a whole batch of decisions. Raises :class:`StoreError`, after
        which every later call refuses (the memory is ahead of the disk: restart from the disk), except
        :class:`StoreUnavailable`: the database could not be reached and the same batch may be
        committed again (the store finds out whether the cut-off attempt committed)."""
        if self._broken:
            raise StoreError("an earlier write failed: the in-memory state is ahead of the disk; restart")
        try:
            self.store.append(events, snapshot=snapshot)
        except StoreUnavailable:
            raise
        except StoreError:
            self._broken = True  # nothing of these events was acknowledged; a restart replays the disk
            raise

    def _commit_now(self, out: Outcome) -> Outcome:
        self.commit(out.events, self.snapshot_due())
        return out
