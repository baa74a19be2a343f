"""utm_gcs.protocol: sans-I/O MAVLink shared by the ground station and the simulator.

- :class:`MavCodec`: datagram → list of messages, message → bytes (pymavlink's ardupilotmega
  dialect, MAVLink 2), optionally signed with a :class:`LinkSigning` key per link.
- :class:`MissionItem`: one mission item as a frozen value.
- Mission transfer: :class:`MissionServer` (vehicle role), :class:`MissionUploader`,
  :class:`MissionDownloader`, :class:`MissionClearer` (GCS role).
- Commands with ack: :class:`CommandSender` and the :class:`CommandError` family, one per MAV_RESULT.
- Link liveness and the GCS heartbeat: :class:`LinkMonitor`.
- Mission files: QGroundControl ``.plan`` and ``QGC WPL 110`` (:func:`to_qgc_plan`, :func:`to_wpl`, ...).
- Trajectory → AUTO mission (:func:`build_mission` → :class:`PlannedMission`, from the vehicle's
  :class:`WaypointNav`) and → GUIDED targets (:func:`guided_setpoint` → :class:`GuidedSetpoint`).
- Names both ends agree on (:mod:`utm_gcs.protocol.names`): MAV_RESULT, MAV_MISSION_RESULT, MAV_CMD names,
  ArduCopter mode numbers.
- Errors (:mod:`utm_gcs.protocol.errors`): :class:`ProtocolError`, with the :class:`MissionTransferError`
  family (one per MISSION_ACK result), the :class:`CommandError` family (one per MAV_RESULT),
  :class:`MissionBuildError` and :class:`MissionFileError`.
- Vehicle parameters in either ArduPilot naming: :class:`VehicleParams` (the one decoder into
  ``mission.vehicle.VehicleLimits``), :func:`translate`, and the read/write :class:`ParamExchange`;
  their errors are the :class:`ParamError` family.
"""

from utm_gcs.protocol.codec import LinkSigning, MavCodec, SigningCounts, mavlink, signing_timestamp
from utm_gcs.protocol.command import CommandSender
from utm_gcs.protocol.command_server import CommandRequest, CommandServer
from utm_gcs.protocol.errors import (
    CommandDenied,
    CommandError,
    CommandFailed,
    CommandRejected,
    CommandTimeout,
    CommandUnsupported,
    MissionBuildError,
    MissionCancelled,
    MissionCapacityError,
    MissionDenied,
    MissionFileError,
    MissionGenericError,
    MissionInvalid,
    MissionInvalidParam,
    MissionInvalidSequence,
    MissionNoSpace,
    MissionTimeout,
    MissionTransferError,
    MissionUnsupported,
    MissionUnsupportedFrame,
    ParamError,
    ParamRefused,
    ParamTimeout,
    ParamUnknown,
    PlanSpeedError,
    ProtocolError,
    error_for_result,
)
from utm_gcs.protocol.liveness import LinkMonitor, PeerLost, PeerUp
from utm_gcs.protocol.mission_items import MissionItem, frame_without_int
from utm_gcs.protocol.plan_mission import (GUIDED_POS_VEL_MASK, GuidedSetpoint, PlannedMission, WaypointNav,
                                           build_mission, guided_setpoint)
from utm_gcs.protocol.names import (COPTER_MODES, FORCE_ARM_MAGIC, FORCE_DISARM_MAGIC, CommandResult, CopterMode,
                                   MissionResult, command_name, deg_e7, milli, mode_name)
from utm_gcs.protocol.qgc import from_qgc_plan, from_wpl, to_qgc_plan, to_wpl
from utm_gcs.protocol.vehicle_params import ParamExchange, VehicleParams, translate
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
    "COPTER_MODES",
    "CommandRequest",
    "CommandServer",
    "FORCE_ARM_MAGIC",
    "FORCE_DISARM_MAGIC",
    "CopterMode",
    "mode_name",
    "deg_e7",
    "milli",
    "GUIDED_POS_VEL_MASK",
    "GuidedSetpoint",
    "MissionBuildError",
    "MissionCapacityError",
    "ParamError",
    "ParamExchange",
    "ParamRefused",
    "ParamTimeout",
    "ParamUnknown",
    "PlanSpeedError",
    "PlannedMission",
    "VehicleParams",
    "translate",
    "WaypointNav",
    "build_mission",
    "guided_setpoint",
    "CommandDenied",
    "CommandError",
    "CommandFailed",
    "CommandRejected",
    "CommandResult",
    "CommandSender",
    "CommandTimeout",
    "CommandUnsupported",
    "LinkMonitor",
    "MissionFileError",
    "PeerLost",
    "PeerUp",
    "command_name",
    "from_qgc_plan",
    "from_wpl",
    "to_qgc_plan",
    "to_wpl",
    "MavCodec",
    "LinkSigning",
    "SigningCounts",
    "signing_timestamp",
    "MissionCancelled",
    "MissionCleared",
    "MissionClearer",
    "MissionDenied",
    "MissionDownloader",
    "MissionTransferError",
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
