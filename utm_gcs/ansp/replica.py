"""An operator's replica of the ANSP state: snapshot + the event log, with its RFTT cost map.

Sans-I/O: :meth:`Replica.receive_event` takes event bytes (or a decoded event) and returns what
to do next. Duplicates are ignored; events that arrive ahead of a gap are held back and applied
as soon as the gap is filled (from a sync reply); :attr:`gap` says which seq is missing.
"""

from __future__ import annotations

from mission.scenario import Scenario
from utm_gcs.ansp.ledger import Ledger, snapshot_seq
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
        self.ledger = Ledger(scenario, costmap=True, checksum_every=checksum_every)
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
        """Adopt the snapshot ``data`` if it is newer than the state; returns True when adopted."""
        if snapshot_seq(data) <= self.seq:
            return False
        self.ledger.load_snapshot(data)
        self._drain()
        return True

    def receive_event(self, event: Event | bytes) -> int:
        """Apply an event (and any held-back ones it unblocks); returns how many were applied.

        Raises :class:`~utm_gcs.ansp.errors.ReplicaDiverged` on a checksum mismatch.
        """
        ev = decode_event(event) if isinstance(event, (bytes, str)) else event
        if ev.seq <= self.seq:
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
