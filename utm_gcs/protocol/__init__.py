"""utm_gcs.protocol: sans-I/O MAVLink shared by the ground station and the simulator.

- :class:`MavCodec`: datagram → list of messages, message → bytes (pymavlink's ardupilotmega
  dialect, MAVLink 2).
- :class:`MissionItem`: one mission item as a frozen value.
- Mission transfer: :class:`MissionServer` (vehicle role), :class:`MissionUploader`,
  :class:`MissionDownloader`, :class:`MissionClearer` (GCS role).
- Errors: :class:`ProtocolError` and the :class:`MissionError` family, one per MISSION_ACK result.
"""

from utm_gcs.protocol.codec import MavCodec, mavlink
from utm_gcs.protocol.errors import (
    MissionCancelled,
    MissionDenied,
    MissionError,
    MissionGenericError,
    MissionInvalid,
    MissionInvalidParam,
    MissionInvalidSequence,
    MissionNoSpace,
    MissionResult,
    MissionTimeout,
    MissionUnsupported,
    MissionUnsupportedFrame,
    ProtocolError,
    error_for_result,
)
from utm_gcs.protocol.mission_items import MissionItem, frame_without_int
from utm_gcs.protocol.mission_transfer import (
    MissionCleared,
    MissionClearer,
    MissionDownloader,
    MissionServer,
    MissionStored,
    MissionUploader,
    TransferState,
    validate_item,
)

__all__ = [
    "MavCodec",
    "MissionCancelled",
    "MissionCleared",
    "MissionClearer",
    "MissionDenied",
    "MissionDownloader",
    "MissionError",
    "MissionGenericError",
    "MissionInvalid",
    "MissionInvalidParam",
    "MissionInvalidSequence",
    "MissionItem",
    "MissionNoSpace",
    "MissionResult",
    "MissionServer",
    "MissionStored",
    "MissionTimeout",
    "MissionUnsupported",
    "MissionUnsupportedFrame",
    "MissionUploader",
    "ProtocolError",
    "TransferState",
    "error_for_result",
    "frame_without_int",
    "mavlink",
    "validate_item",
]
