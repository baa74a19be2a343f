"""utm_gcs.ansp: Algorithm 1 as a state machine over an ordered event log; replicas; persistence.

- :class:`Ansp` (pure machine: requests in, events and replies out), :class:`AnspConfig`, :class:`Outcome`
- :class:`AnspService` (the machine bound to its durable :class:`EventStore`)
- :class:`Replica` (an operator's copy: snapshot + events, with the incremental RFTT cost map)
- :class:`Ledger` (the state that follows from the log), :func:`checksum`, :func:`fingerprint`
- messages and their strict codec (:mod:`utm_gcs.ansp.messages`), errors (:mod:`utm_gcs.ansp.errors`)
"""

from utm_gcs.ansp.errors import (AnspError, LedgerError, PlanRejected, ReplicaDiverged, SchemaError, SequenceGap,
                                 StoreError)
from utm_gcs.ansp.ledger import Ledger, OpRecord, checksum, fingerprint, snapshot_seq
from utm_gcs.ansp.machine import Ansp, AnspConfig, Outcome
from utm_gcs.ansp.messages import (Accepted, ErrorReply, EventBatch, Marked, OperationAccepted, OperationReleased,
                                   PlanRequest, Rejected, Released, ReleaseRequest, SyncRequest, ZoneBox,
                                   ZonesRequest, ZonesUpdated, decode_event, decode_reply, decode_request, encode)
from utm_gcs.ansp.replica import Replica
from utm_gcs.ansp.service import AnspService
from utm_gcs.ansp.store import EventStore

__all__ = [
    "Ansp", "AnspConfig", "Outcome", "AnspService", "EventStore", "Replica", "Ledger", "OpRecord",
    "checksum", "fingerprint", "snapshot_seq",
    "ZoneBox", "ZonesUpdated", "OperationAccepted", "OperationReleased",
    "PlanRequest", "ReleaseRequest", "SyncRequest", "ZonesRequest",
    "Accepted", "Rejected", "Released", "Marked", "ErrorReply", "EventBatch",
    "encode", "decode_event", "decode_request", "decode_reply",
    "AnspError", "SchemaError", "LedgerError", "SequenceGap", "ReplicaDiverged", "StoreError", "PlanRejected",
]
