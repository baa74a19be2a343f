"""Mission items as frozen values, and their conversion to and from MAVLink messages.

``x`` and ``y`` stay the MISSION_ITEM_INT integers (degrees × 1e7 for positional items): they are
not always a latitude/longitude (DO_JUMP, for instance, has none) and keeping the wire integers
makes an uploaded and a downloaded mission compare exactly. :attr:`MissionItem.lat_deg` and
:attr:`MissionItem.lon_deg` decode them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from utm_gcs.protocol.codec import mavlink
from utm_gcs.protocol.names import deg_e7

__all__ = ["MissionItem", "frame_without_int", "GLOBAL_FRAMES"]

MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_FRAME_GLOBAL_TERRAIN_ALT = 10
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT = 11
GLOBAL_FRAMES = frozenset({0, 2, 3, 5, 6, 10, 11})
_INT_TO_PLAIN = {
    MAV_FRAME_GLOBAL_INT: MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


def frame_without_int(frame: int) -> int:
    """Map a *_INT global frame to the plain one ArduPilot reports on download (5→0, 6→3, 11→10)."""
    return _INT_TO_PLAIN.get(frame, frame)


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One mission item (MAV_CMD with its parameters), independent of its sequence number.

    Attributes
    ----------
    command : int
        MAV_CMD id (16 NAV_WAYPOINT, 22 NAV_TAKEOFF, 178 DO_CHANGE_SPEED, ...).
    frame : int
        MAV_FRAME (3 GLOBAL_RELATIVE_ALT by default: altitude above home).
    param1 .. param4 : float
        Command parameters, as on the wire.
    x, y : int
        MISSION_ITEM_INT x/y: latitude and longitude in degrees × 1e7 for positional commands.
    z : float
        Altitude in metres in ``frame`` (or param7 of non-positional commands).
    autocontinue : int
        MAVLink autocontinue flag.
    """

    command: int
    frame: int = MAV_FRAME_GLOBAL_RELATIVE_ALT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1

    @classmethod
    def at(cls, command: int, lat_deg: float, lon_deg: float, alt_m: float, **fields: Any) -> MissionItem:
        """Build a positional item from degrees and metres."""
        return cls(command, x=deg_e7(lat_deg), y=deg_e7(lon_deg), z=float(alt_m), **fields)

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)

    def normalised(self) -> MissionItem:
        """The item as ArduPilot reports it on download (plain frames, autocontinue 1)."""
        return replace(self, frame=frame_without_int(self.frame), autocontinue=1)

    def to_item_int(self, target_system: int, target_component: int, seq: int, *, current: int = 0,
                    mission_type: int = 0) -> Any:
        """A MISSION_ITEM_INT message carrying this item at ``seq``."""
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, seq, self.frame, self.command, current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, mission_type)

    def to_item_float(self, target_system: int, target_component: int, seq: int, *, current: int = 0,
                      mission_type: int = 0) -> Any:
        """A legacy MISSION_ITEM message (lat/lon as float degrees)."""
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, seq, self.frame, self.command, current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x / 1e7, self.y / 1e7, self.z, mission_type)

    @classmethod
    def from_message(cls, msg: Any) -> MissionItem:
        """Decode MISSION_ITEM_INT or MISSION_ITEM (float x/y are scaled to × 1e7 integers).

        A float x/y that is NaN or infinite becomes an out-of-range sentinel so that validation
        rejects it (INVALID_PARAM5_X / 6_Y) instead of raising here.
        """
        if msg.get_type() == "MISSION_ITEM":
            x, y = _scaled(msg.x), _scaled(msg.y)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(int(msg.command), int(msg.frame), float(msg.param1), float(msg.param2), float(msg.param3),
                   float(msg.param4), x, y, float(msg.z), int(msg.autocontinue))


def _scaled(value: float) -> int:
    if not math.isfinite(value) or abs(value) > 214.0:
        return 2**31 - 1
    return deg_e7(value)
