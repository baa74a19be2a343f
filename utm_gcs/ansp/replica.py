"""An operator's replica of the ANSP state: snapshot + the event log, with its RFTT cost map.

Sans-I/O: :meth:`Replica.receive_event` takes event bytes (or a decoded event) and returns what
to do next. Duplicates are ignored; events that arrive ahead of a gap are held back and applied
as soon as the gap is filled (from a sync reply); :attr:`gap` says which seq is missing.
"""

from __future__ import annotations

from mission.scenario import Scenario
from utm_gcs.ansp.errors import IncarnationChanged, StoreError
from utm_gcs.ansp.ledger import Ledger, snapshot_origin
from utm_gcs.ansp.messages import Event, decode_event

__all__ = ["Replica"]


class Replica:
    """Follows the ANSP's events; ``ledger.costmap`` is the operator's incremental cost map.

    Parameters
    ----------
    scenario : Scenario
        The same airspace configuration the ANSP runs (checked through the snapshot fingerprint).
    checksum_every : int
        Must match the ANSP's (only used for :meth:`Ledger.wants_checksum`).
    max_pending : int
        Most out-of-order events held while a gap is open.
    """

    def __init__(self, scenario: Scenario, *, checksum_every: int = 10, max_pending: int = 10_000) -> None:
        self.ledger = Ledger(scenario, costmap=True, checksum_every=checksum_every, verify_duplicates=10_000)
        self.pending: dict[int, Event] = {}
        self.max_pending = int(max_pending)
        self.verified = 0  # number of checksums that matched

    @property
    def seq(self) -> int:
        return self.ledger.seq

    @property
    def gap(self) -> int | None:
        """The first missing seq while later events are held back, else None."""
        return self.seq + 1 if self.pending else None

    def load_snapshot(self, data: bytes) -> bool:
        """Adopt the snapshot ``data`` if it is newer than the state; returns True when adopted.

        Raises :class:`IncarnationChanged` when it comes from another event log than the one
        followed so far (see :meth:`follow`)."""
        seq = self.follow(data)
        if seq <= self.seq:
            return False
        self.ledger.load_snapshot(data)
        self._drain()
        return True

    def follow(self, snapshot: bytes) -> int:
        """Check that the ``snapshot`` the ANSP published is of our airspace configuration and of
        the event log this replica follows (the first one seen is adopted); returns its seq.

        Raises :class:`~utm_gcs.ansp.errors.StoreError` for another configuration (a wrong
        scenario) and :class:`IncarnationChanged` when the ANSP restarted on another log (an empty
        or replaced store): its seqs no longer mean ours."""
        seq, incarnation, fp = snapshot_origin(snapshot)
        if fp != self.ledger.fingerprint:
            raise StoreError(f"the ANSP serves another airspace configuration (fingerprint {fp}, ours "
                             f"{self.ledger.fingerprint}): is this the ANSP's scenario?")
        mine = self.ledger.incarnation
        if incarnation is None or mine == incarnation:
            return seq
        if mine is None and self.seq == 0:
            self.ledger.incarnation = incarnation
            return seq
        raise IncarnationChanged(f"the ANSP now serves event log {incarnation}, not {mine} that this replica "
                                 f"followed to seq {self.seq}: its store was replaced; restart this operator",
                                 seq=self.seq)

    def drop_beyond(self, last_seq: int) -> int:
        """Forget held-back events after ``last_seq``, the ANSP's last event by its own word (a sync
        reply): no such event exists, so one that claims it is forged and must not block the gap
        forever. Returns how many were dropped."""
        beyond = [s for s in self.pending if s > last_seq]
        for s in beyond:
            del self.pending[s]
        return len(beyond)

    def receive_event(self, event: Event | bytes) -> int:
        """Apply an event (and any held-back ones it unblocks); returns how many were applied.

        Raises :class:`~utm_gcs.ansp.errors.ReplicaDiverged` on a checksum mismatch, and when a
        duplicate differs from the event of that seq applied before (a forged event).
        """
        ev = decode_event(event) if isinstance(event, (bytes, str)) else event
        if ev.seq <= self.seq:
            self.ledger.apply(ev)  # a duplicate: ignored, unless it differs from what was applied
            return 0
        if ev.seq > self.seq + 1:
            if len(self.pending) < self.max_pending:
                self.pending[ev.seq] = ev
            return 0
        return self._apply(ev) + self._drain()

    def _apply(self, ev: Event) -> int:
        self.ledger.apply(ev)
        if ev.checksum is not None:
            self.verified += 1
        return 1

    def _drain(self) -> int:
        n = 0
        for s in [s for s in self.pending if s <= self.seq]:
            del self.pending[s]
        while self.seq + 1 in self.pending:
            n += self._apply(self.pending.pop(self.seq + 1))
        return n
