"""The one exception tree of :mod:`utm_gcs.protocol`.

Every error is a :class:`ProtocolError`; each also inherits the builtin that fits, so callers that
only know builtins still catch it. Mission-transfer errors carry the MISSION_ACK ``result`` code
(:class:`MissionResult`) and the ``origin`` operation that failed.
"""

from __future__ import annotations

import enum

__all__ = [
    "MissionBuildError",
    "MissionCancelled",
    "MissionCapacityError",
    "MissionDenied",
    "MissionError",
    "MissionGenericError",
    "MissionInvalid",
    "MissionInvalidParam",
    "MissionInvalidSequence",
    "MissionNoSpace",
    "MissionResult",
    "MissionTimeout",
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


class MissionResult(enum.IntEnum):
    """MAV_MISSION_RESULT values (the ``type`` field of MISSION_ACK)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class ProtocolError(Exception):
    """Base of every error raised by :mod:`utm_gcs.protocol`."""


class MissionError(ProtocolError):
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


class MissionTimeout(MissionError, TimeoutError):
    """The peer stopped answering (retries exhausted)."""


class MissionGenericError(MissionError, RuntimeError):
    """MAV_MISSION_ERROR (1): storage failure, clear while running, bad DO_JUMP target."""


class MissionUnsupportedFrame(MissionError, ValueError):
    """MAV_MISSION_UNSUPPORTED_FRAME (2)."""


class MissionUnsupported(MissionError, ValueError):
    """MAV_MISSION_UNSUPPORTED (3): unknown command."""


class MissionNoSpace(MissionError, OverflowError):
    """MAV_MISSION_NO_SPACE (4): more items than the vehicle stores."""


class MissionInvalid(MissionError, ValueError):
    """MAV_MISSION_INVALID (5): command id 0 or 1, or otherwise malformed."""


class MissionInvalidParam(MissionError, ValueError):
    """MAV_MISSION_INVALID_PARAM1..7 (6-12); ``result`` says which parameter."""


class MissionInvalidSequence(MissionError, ValueError):
    """MAV_MISSION_INVALID_SEQUENCE (13)."""


class MissionDenied(MissionError, PermissionError):
    """MAV_MISSION_DENIED (14): another GCS is mid-transfer, or a download during an upload."""


class MissionCancelled(MissionError, ConnectionAbortedError):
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


def error_for_result(result: MissionResult, origin: str) -> MissionError:
    """Return the typed error for a non-ACCEPTED MISSION_ACK result."""
    if MissionResult.INVALID_PARAM1 <= result <= MissionResult.INVALID_PARAM7:
        cls: type[MissionError] = MissionInvalidParam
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
