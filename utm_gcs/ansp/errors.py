"""One exception tree for the ANSP and its replicas.

Every class also inherits the matching builtin and carries structured fields.
"""

from __future__ import annotations

__all__ = [
    "AnspError",
    "SchemaError",
    "LedgerError",
    "SequenceGap",
    "ReplicaDiverged",
    "IncarnationChanged",
    "StoreError",
    "StoreUnavailable",
    "Fenced",
    "PlanRejected",
]


class AnspError(Exception):
    """Base of every error raised by :mod:`utm_gcs.ansp` (the bus's own errors are :mod:`utm_gcs.io.errors`)."""


class SchemaError(AnspError, ValueError):
    """A message is not valid: not JSON, too large, wrong kind, missing or extra keys, wrong types.

    ``code`` is the short reason sent back in an ``error`` reply (``"malformed"``, ``"too-large"``,
    ``"schema"``, ``"unknown-kind"``).
    """

    def __init__(self, message: str, *, code: str = "schema") -> None:
        self.code = code
        super().__init__(message)


class LedgerError(AnspError, RuntimeError):
    """An event cannot be applied to the ledger (it contradicts the state it claims to follow)."""


class SequenceGap(LedgerError):
    """An event arrived with ``seq`` beyond ``expected``: the events between are missing."""

    def __init__(self, message: str, *, expected: int, got: int) -> None:
        self.expected = expected
        self.got = got
        super().__init__(message)


class ReplicaDiverged(LedgerError):
    """The checksum of d and q carried by event ``seq`` does not match the replica's arrays."""

    def __init__(self, message: str, *, seq: int) -> None:
        self.seq = seq
        super().__init__(message)


class IncarnationChanged(ReplicaDiverged):
    """The ANSP restarted on another event log (its store was emptied or replaced) than the one
    this replica followed to ``seq``: the same seqs now mean other events."""


class StoreError(AnspError, OSError):
    """The event store on disk is unreadable or belongs to another airspace."""


class StoreUnavailable(StoreError):
    """The event store's database cannot be reached now; the same call may succeed after it is back."""


class Fenced(StoreError):
    """This ANSP no longer holds the lease of a shared store (another leads): its append was refused."""


class PlanRejected(AnspError, RuntimeError):
    """The ANSP rejected a plan (or a release); ``reason`` is the ANSP's short code, ``detail`` its sentence."""

    def __init__(self, message: str, *, reason: str, detail: str = "", attempts: int = 1) -> None:
        self.reason = reason
        self.detail = detail
        self.attempts = attempts
        super().__init__(message)
