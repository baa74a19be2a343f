"""ArduCopter flight modes: numbers, names and the rules the simulator applies to each.

The table is data: ``MODE_RULES[mode]`` says whether the mode can be armed in (from a GCS), whether
it needs a position estimate, whether the simulator flies it, and whether its horizontal position
controller runs (HEARTBEAT's GUIDED_ENABLED bit). Numbers are ArduCopter/mode.h.
"""

from __future__ import annotations

from dataclasses import dataclass

from utm_gcs.protocol.names import CopterMode

__all__ = ["MODE_RULES", "PILOT_CLIMB_MODES", "Mode", "ModeRule"]


Mode = CopterMode  # the numbers the ground station uses (utm_gcs.protocol.names)


@dataclass(frozen=True, slots=True)
class ModeRule:
    armable: bool
    needs_position: bool
    implemented: bool
    position_controlled: bool


MODE_RULES: dict[Mode, ModeRule] = {
    Mode.STABILIZE: ModeRule(True, False, True, False),
    Mode.ACRO: ModeRule(True, False, False, False),
    Mode.ALT_HOLD: ModeRule(True, False, True, False),
    Mode.AUTO: ModeRule(False, True, True, True),
    Mode.GUIDED: ModeRule(True, True, True, True),
    Mode.LOITER: ModeRule(True, True, True, True),
    Mode.RTL: ModeRule(False, True, True, True),
    Mode.CIRCLE: ModeRule(False, True, False, True),
    Mode.LAND: ModeRule(False, False, True, True),
    Mode.DRIFT: ModeRule(True, True, False, False),
    Mode.SPORT: ModeRule(True, False, False, False),
    Mode.FLIP: ModeRule(False, False, False, False),
    Mode.AUTOTUNE: ModeRule(False, False, False, False),
    Mode.POSHOLD: ModeRule(True, True, True, True),
    Mode.BRAKE: ModeRule(False, True, True, True),
    Mode.THROW: ModeRule(True, True, False, True),
    Mode.AVOID_ADSB: ModeRule(False, True, False, True),
    Mode.GUIDED_NOGPS: ModeRule(True, False, False, False),
    Mode.SMART_RTL: ModeRule(False, True, False, True),
    Mode.FLOWHOLD: ModeRule(True, False, False, False),
    Mode.FOLLOW: ModeRule(False, True, False, True),
    Mode.ZIGZAG: ModeRule(True, True, False, True),
    Mode.SYSTEMID: ModeRule(False, False, False, False),
    Mode.AUTOROTATE: ModeRule(False, False, False, False),
    Mode.AUTO_RTL: ModeRule(False, True, False, True),
    Mode.TURTLE: ModeRule(False, False, False, False),
}

# Modes whose climb rate is the pilot's throttle stick (Copter::get_pilot_desired_climb_rate): with
# the stick at its minimum, as RC inputs sit on a bare SITL or a vehicle without a pilot, they descend
# at PILOT_SPEED_DN (0: PILOT_SPEED_UP) until they land, and then disarm after DISARM_DELAY.
PILOT_CLIMB_MODES = frozenset({Mode.ALT_HOLD, Mode.LOITER, Mode.POSHOLD})
