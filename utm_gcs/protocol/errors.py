"""The one exception tree of :mod:`utm_gcs.protocol`.

Every error is a :class:`ProtocolError`; each also inherits the builtin that fits, so callers that
only know builtins still catch it. Mission-transfer errors carry the MISSION_ACK ``result`` code
(:class:`MissionResult`) and the ``origin`` operation that failed.
"""

from __future__ import annotations

from utm_gcs.protocol.names import CommandResult, MissionResult, command_name

__all__ = [
    "CommandDenied",
    "CommandError",
    "CommandFailed",
    "CommandRejected",
    "CommandTimeout",
    "CommandUnsupported",
    "MissionFileError",
    "MissionBuildError",
    "MissionCancelled",
    "MissionCapacityError",
    "MissionDenied",
    "MissionGenericError",
    "MissionInvalid",
    "MissionInvalidParam",
    "MissionInvalidSequence",
    "MissionNoSpace",
    "MissionTimeout",
    "MissionTransferError",
    "MissionUnsupported",
    "MissionUnsupportedFrame",
    "ParamError",
    "ParamRefused",
    "ParamTimeout",
    "ParamUnknown",
    "PlanSpeedError",
    "ProtocolError",
    "error_for_result",
]


class ProtocolError(Exception):
    """Base of every error raised by :mod:`utm_gcs.protocol`."""


class MissionTransferError(ProtocolError):
    """A mission transfer failed.

    Attributes
    ----------
    result : MissionResult or None
        The MISSION_ACK code that ended the transfer; None for a local timeout.
    origin : str
        The operation that failed ("upload", "download", "clear").
    """

    def __init__(self, message: str, *, result: MissionResult | None = None, origin: str = "") -> None:
        super().__init__(message)
        self.result = result
        self.origin = origin


class MissionTimeout(MissionTransferError, TimeoutError):
    """The peer stopped answering (retries exhausted)."""


class MissionGenericError(MissionTransferError, RuntimeError):
    """MAV_MISSION_ERROR (1): storage failure, clear while running, bad DO_JUMP target."""


class MissionUnsupportedFrame(MissionTransferError, ValueError):
    """MAV_MISSION_UNSUPPORTED_FRAME (2)."""


class MissionUnsupported(MissionTransferError, ValueError):
    """MAV_MISSION_UNSUPPORTED (3): unknown command."""


class MissionNoSpace(MissionTransferError, OverflowError):
    """MAV_MISSION_NO_SPACE (4): more items than the vehicle stores."""


class MissionInvalid(MissionTransferError, ValueError):
    """MAV_MISSION_INVALID (5): command id 0 or 1, or otherwise malformed."""


class MissionInvalidParam(MissionTransferError, ValueError):
    """MAV_MISSION_INVALID_PARAM1..7 (6-12); ``result`` says which parameter."""


class MissionInvalidSequence(MissionTransferError, ValueError):
    """MAV_MISSION_INVALID_SEQUENCE (13)."""


class MissionDenied(MissionTransferError, PermissionError):
    """MAV_MISSION_DENIED (14): another GCS is mid-transfer, or a download during an upload."""


class MissionCancelled(MissionTransferError, ConnectionAbortedError):
    """MAV_MISSION_OPERATION_CANCELLED (15): the peer gave up (for instance the 8 s upload timeout)."""


class ParamError(ProtocolError):
    """A parameter read or write failed; ``names`` are the parameters asked for, as sent."""

    def __init__(self, message: str, *, names: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.names = names


class ParamUnknown(ParamError, LookupError):
    """The vehicle answered PARAM_ERROR MAV_PARAM_ERROR_DOES_NOT_EXIST for every name asked."""


class ParamRefused(ParamError, ValueError):
    """The vehicle answered a PARAM_SET with PARAM_ERROR (value out of range, read-only, denied)."""


class ParamTimeout(ParamError, TimeoutError):
    """No PARAM_VALUE (nor PARAM_ERROR) answered before the deadline, however often it was asked."""


class MissionFileError(ProtocolError, ValueError):
    """A mission file (QGC .plan, WPL) could not be read; the message names the line or item."""


class MissionBuildError(ProtocolError, ValueError):
    """A trajectory cannot be turned into a mission (or setpoints) this vehicle flies as planned."""


class PlanSpeedError(MissionBuildError):
    """A leg's planned speed is above the vehicle's waypoint speed (WPNAV_SPEED / WP_SPD).

    Attributes
    ----------
    leg : int
        Index of the leg (waypoint ``leg`` to ``leg + 1`` of the mission's waypoints).
    speed_m_s, limit_m_s : float
        The planned speed and the vehicle's waypoint speed.
    """

    def __init__(self, message: str, *, leg: int, speed_m_s: float, limit_m_s: float) -> None:
        super().__init__(message)
        self.leg = leg
        self.speed_m_s = speed_m_s
        self.limit_m_s = limit_m_s


class MissionCapacityError(MissionBuildError, OverflowError):
    """The mission needs more items than the vehicle stores, even with collinear waypoints merged.

    Attributes
    ----------
    needed, capacity : int
        Item counts including the home slot (item 0).
    """

    def __init__(self, message: str, *, needed: int, capacity: int) -> None:
        super().__init__(message)
        self.needed = needed
        self.capacity = capacity


class CommandError(ProtocolError):
    """A command was not accepted; ``result`` is the :class:`CommandResult` (None on timeout).

    ``attempts`` is how many times it was sent; a refusal of a retry is :attr:`ambiguous`: the first
    copy may have been executed (a TAKEOFF answered "can't takeoff again"), so the vehicle's state
    must decide (:mod:`utm_gcs.protocol.command`'s notes)."""

    def __init__(self, command: int, result: CommandResult | None, message: str | None = None, *,
                 attempts: int = 1) -> None:
        self.command = int(command)
        self.result = result
        self.attempts = int(attempts)
        what = "no COMMAND_ACK" if result is None else f"COMMAND_ACK {result.name}"
        super().__init__(message or f"{command_name(command)}: {what}"
                         + (f" (to attempt {attempts}: the first may have been executed)"
                            if attempts > 1 and result is not None else ""))

    @property
    def ambiguous(self) -> bool:
        """A refusal of a retry: judge the outcome by the vehicle's state (module notes)."""
        return self.result is not None and self.attempts > 1


class CommandRejected(CommandError, RuntimeError):
    """TEMPORARILY_REJECTED or CANCELLED: the vehicle may accept it later."""


class CommandDenied(CommandError, PermissionError):
    """DENIED: not allowed in the current state (mode, arming, parameters)."""


class CommandUnsupported(CommandError, NotImplementedError):
    """UNSUPPORTED: the vehicle does not know this command (or not in this message kind)."""


class CommandFailed(CommandError, RuntimeError):
    """FAILED: accepted for execution but it failed (e.g. a mode change or arming check)."""


class CommandTimeout(CommandError, TimeoutError):
    """No acknowledgement after every retry."""


def error_for_result(result: MissionResult, origin: str) -> MissionTransferError:
    """Return the typed error for a non-ACCEPTED MISSION_ACK result."""
    if MissionResult.INVALID_PARAM1 <= result <= MissionResult.INVALID_PARAM7:
        cls: type[MissionTransferError] = MissionInvalidParam
    else:
        cls = {
            MissionResult.ERROR: MissionGenericError,
            MissionResult.UNSUPPORTED_FRAME: MissionUnsupportedFrame,
            MissionResult.UNSUPPORTED: MissionUnsupported,
            MissionResult.NO_SPACE: MissionNoSpace,
            MissionResult.INVALID: MissionInvalid,
            MissionResult.INVALID_SEQUENCE: MissionInvalidSequence,
            MissionResult.DENIED: MissionDenied,
            MissionResult.OPERATION_CANCELLED: MissionCancelled,
        }.get(result, MissionGenericError)
    return cls(f"mission {origin} failed: {result.name}", result=result, origin=origin)
