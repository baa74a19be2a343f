"""MAVLink and ArduCopter names shared by the ground station, the simulator and the tests.

One place for the numbers both ends of a link must agree on: MAV_RESULT values, MAV_CMD names
(from pymavlink's dialect, never retyped), ArduCopter's flight-mode numbers.
"""

from __future__ import annotations

import enum

from utm_gcs.protocol.codec import mavlink

__all__ = ["COPTER_MODES", "FORCE_ARM_MAGIC", "FORCE_DISARM_MAGIC", "CommandResult", "CopterMode", "MissionResult",
           "command_name", "deg_e7", "milli", "mode_name"]


def deg_e7(deg: float) -> int:
    """Degrees as MAVLink's degE7 integer (latitude, longitude × 1e7), rounded half to even as ``round``.

    >>> deg_e7(-35.3632621), deg_e7(149.1652374)
    (-353632621, 1491652374)
    """
    return int(round(deg * 1e7))


def milli(value: float) -> int:
    """Metres (volts) as MAVLink's millimetres (millivolts), rounded as :func:`deg_e7`.

    >>> milli(584.0905)
    584090
    """
    return int(round(value * 1000.0))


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


class CommandResult(enum.IntEnum):
    """MAV_RESULT values of COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


def command_name(command: int) -> str:
    """``MAV_CMD_NAV_TAKEOFF`` for 22, or ``MAV_CMD 12345`` for an id the dialect does not know."""
    entry = mavlink.enums["MAV_CMD"].get(int(command))
    return entry.name if entry is not None else f"MAV_CMD {command}"


class CopterMode(enum.IntEnum):
    """ArduCopter's flight modes, as HEARTBEAT's custom_mode and DO_SET_MODE number them (ArduCopter/mode.h)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


#: name -> custom_mode number, for the command line and the session (``COPTER_MODES["GUIDED"]`` is 4)
COPTER_MODES = {m.name: int(m) for m in CopterMode}
_MODE_NAMES = {v: k for k, v in COPTER_MODES.items()}

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that skips the checks (AP_Arming: arming, or disarming in flight)
FORCE_ARM_MAGIC = 2989
FORCE_DISARM_MAGIC = 21196


def mode_name(custom_mode: int) -> str:
    """``GUIDED`` for 4; ``MODE 99`` for a number ArduCopter does not define."""
    return _MODE_NAMES.get(int(custom_mode), f"MODE {custom_mode}")
