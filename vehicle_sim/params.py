"""ArduCopter parameters the simulator uses: names, storage types, defaults, and the 2026 renames.

Values are stored under the classic (4.6) names in the units ArduPilot uses for them (cm/s, cdeg, ...).
With ``naming="2026"`` the same values are exposed under ArduPilot master's SI names (WP_SPD in m/s,
section 9 of docs/ardupilot.md); ``scale`` converts an exposed value to the stored one.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import NamedTuple

__all__ = ["ParamSpec", "ParamStore", "PARAM_INT8", "PARAM_INT16", "PARAM_INT32", "PARAM_REAL32", "Speeds",
           "StepParams", "decode_speeds", "decode_step_params"]

PARAM_INT8, PARAM_INT16, PARAM_INT32, PARAM_REAL32 = 2, 4, 6, 9
STREAM_GROUPS = ("RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3", "PARAMS",
                 "ADSB")


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: classic name, MAV_PARAM_TYPE, default, and its 2026 name and scale."""

    name: str
    param_type: int
    default: float
    new_name: str | None = None
    new_type: int | None = None
    scale: float = 1.0  # stored value = exposed 2026 value * scale
    read_only: bool = False


def _specs() -> tuple[ParamSpec, ...]:
    i8, i16, i32, f = PARAM_INT8, PARAM_INT16, PARAM_INT32, PARAM_REAL32
    s = ParamSpec
    table = [
        s("FORMAT_VERSION", i16, 120, read_only=True),
        s("SYSID_THISMAV", i16, 1, "MAV_SYSID"),
        s("SYSID_MYGCS", i16, 255, "MAV_GCS_SYSID"),
        s("FRAME_CLASS", i8, 1), s("FRAME_TYPE", i8, 1),
        s("WPNAV_SPEED", f, 1000, "WP_SPD", f, 100), s("WPNAV_SPEED_UP", f, 250, "WP_SPD_UP", f, 100),
        s("WPNAV_SPEED_DN", f, 150, "WP_SPD_DN", f, 100), s("WPNAV_ACCEL", f, 250, "WP_ACC", f, 100),
        s("WPNAV_ACCEL_Z", f, 100, "WP_ACC_Z", f, 100), s("WPNAV_ACCEL_C", f, 0, "WP_ACC_CNR", f, 100),
        s("WPNAV_RADIUS", f, 200, "WP_RADIUS_M", f, 100), s("WPNAV_JERK", f, 1.0, "WP_JERK"),
        s("WPNAV_RFND_USE", i8, 1), s("WPNAV_TER_MARGIN", f, 10.0),
        s("LOIT_SPEED", f, 1250), s("LOIT_ACC_MAX", f, 500), s("LOIT_BRK_ACCEL", f, 250), s("LOIT_BRK_JERK", f, 500),
        s("LOIT_BRK_DELAY", f, 1.0), s("LOIT_ANG_MAX", f, 0),
        s("ANGLE_MAX", i16, 3000, "ATC_ANGLE_MAX", f, 100),
        s("ATC_INPUT_TC", f, 0.15), s("ATC_RATE_R_MAX", f, 0), s("ATC_RATE_P_MAX", f, 0),
        s("ATC_ACCEL_R_MAX", f, 110000), s("ATC_ACCEL_P_MAX", f, 110000),
        s("PILOT_SPEED_UP", i16, 250), s("PILOT_SPEED_DN", i16, 0), s("PILOT_ACCEL_Z", i16, 250),
        s("THR_DZ", i16, 100), s("RC3_MIN", i16, 1100), s("RC3_MAX", i16, 1900), s("RC_OVERRIDE_TIME", f, 3.0),
        s("LAND_SPEED", i16, 50, "LAND_SPD_MS", f, 100), s("LAND_SPEED_HIGH", i16, 0), s("LAND_ALT_LOW", i16, 1000),
        s("RTL_ALT", i32, 1500, "RTL_ALT_M", f, 100), s("RTL_ALT_FINAL", i32, 0), s("RTL_CLIMB_MIN", i16, 0),
        s("RTL_LOIT_TIME", i32, 5000), s("RTL_SPEED", i16, 0), s("RTL_CONE_SLOPE", f, 3.0), s("RTL_ALT_TYPE", i8, 0),
        s("WP_YAW_BEHAVIOR", i8, 2), s("WP_NAVALT_MIN", f, 0.0),
        s("GUID_TIMEOUT", f, 3.0), s("GUID_OPTIONS", i32, 0),
        s("PSC_JERK_XY", f, 5.0), s("PSC_JERK_Z", f, 5.0),
        s("AUTO_OPTIONS", i32, 0), s("MIS_RESTART", i8, 0), s("MIS_OPTIONS", i16, 0),
        s("MIS_TOTAL", i16, 0, read_only=True),
        s("DISARM_DELAY", i8, 10), s("ARMING_CHECK", i32, 1),
        s("FS_GCS_ENABLE", i8, 0), s("FS_GCS_TIMEOUT", f, 5.0), s("FS_OPTIONS", i32, 16), s("FS_THR_ENABLE", i8, 1),
        s("FS_THR_VALUE", i16, 975), s("FS_EKF_ACTION", i8, 1), s("FS_EKF_THRESH", f, 0.8), s("FS_CRASH_CHECK", i8, 1),
        s("BATT_MONITOR", i8, 4), s("BATT_CAPACITY", i32, 3300), s("BATT_LOW_VOLT", f, 10.5),
        s("BATT_CRT_VOLT", f, 0.0),
        s("BATT_LOW_MAH", f, 0.0), s("BATT_CRT_MAH", f, 0.0), s("BATT_LOW_TIMER", i8, 10),
        s("BATT_FS_LOW_ACT", i8, 0), s("BATT_FS_CRT_ACT", i8, 0),
        s("FENCE_ENABLE", i8, 0), s("FENCE_TYPE", i8, 7), s("FENCE_ACTION", i8, 1), s("FENCE_ALT_MAX", f, 100.0),
        s("FENCE_RADIUS", f, 300.0), s("FENCE_MARGIN", f, 2.0),
    ]
    table += [s(f"SR0_{g}", i16, 0, f"MAV1_{g}") for g in STREAM_GROUPS]
    return tuple(table)


class ParamStore:
    """The parameters of one vehicle.

    Parameters
    ----------
    naming : {"classic", "2026"}
        Which names PARAM_* messages use. Internally every value is kept under its classic name.
    """

    def __init__(self, naming: str = "classic") -> None:
        if naming not in ("classic", "2026"):
            raise ValueError(f"naming must be 'classic' or '2026', got {naming!r}")
        self.naming = naming
        self._specs = _specs()
        self._values = {spec.name: float(spec.default) for spec in self._specs}
        self._by_exposed = {self.exposed_name(spec): spec for spec in self._specs}
        self._order = list(self._by_exposed)
        self.changed: list[str] = []  # classic names set since the autopilot last looked
        self.version = 0  # bumped by every change: values derived from parameters can be cached on it

    def exposed_name(self, spec: ParamSpec) -> str:
        return spec.new_name if self.naming == "2026" and spec.new_name else spec.name

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def set_internal(self, name: str, value: float) -> None:
        self._values[name] = float(value)
        self.version += 1

    def __contains__(self, exposed: object) -> bool:
        return exposed in self._by_exposed

    def __len__(self) -> int:
        return len(self._order)

    def index_of(self, exposed: str) -> int:
        return self._order.index(exposed)

    def by_index(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def exposed(self, exposed: str) -> tuple[float, int] | None:
        """(value as sent in PARAM_VALUE, MAV_PARAM_TYPE) for an exposed name, or None if unknown."""
        spec = self._by_exposed.get(exposed)
        if spec is None:
            return None
        value = self._values[spec.name]
        if self.naming == "2026" and spec.new_name:
            return value / spec.scale, spec.new_type or spec.param_type
        return value, spec.param_type

    def set_exposed(self, exposed: str, value: float) -> bool | None:
        """Apply a PARAM_SET. Returns True if set, False if read-only, None if ignored (unknown, NaN, Inf)."""
        spec = self._by_exposed.get(exposed)
        if spec is None or not math.isfinite(value):
            return None
        if spec.read_only:
            return False
        param_type = spec.param_type
        if self.naming == "2026" and spec.new_name:
            value *= spec.scale
            param_type = spec.new_type or spec.param_type
        if param_type != PARAM_REAL32:
            value = float(int(value))  # ArduPilot casts to the integer storage type
        self._values[spec.name] = value
        self.changed.append(spec.name)
        self.version += 1
        return True

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)


class Speeds(NamedTuple):
    """The position controllers' limits from WPNAV_* / WP_* (classic centimetres, 2026 metres)."""

    xy_m_s: float
    up_m_s: float
    dn_m_s: float
    acc_xy_m_s2: float
    acc_z_m_s2: float
    jerk_m_s3: float
    radius_m: float


def decode_speeds(p: ParamStore) -> Speeds:
    acc = p["WPNAV_ACCEL"] / 100.0 if p["WPNAV_ACCEL"] > 0 else 2.5
    jerk = p["WPNAV_JERK"] if p["WPNAV_JERK"] > 0 else acc
    return Speeds(max(p["WPNAV_SPEED"], 10.0) / 100.0, p["WPNAV_SPEED_UP"] / 100.0,
                  abs(p["WPNAV_SPEED_DN"]) / 100.0, acc, p["WPNAV_ACCEL_Z"] / 100.0, jerk,
                  max(p["WPNAV_RADIUS"], 5.0) / 100.0)


class StepParams(NamedTuple):
    """What the failsafes and GUIDED read on every physics step (20 Hz per vehicle)."""

    guid_timeout_s: float
    psc_jerk_xy: float
    fs_gcs_enable: int
    fs_gcs_timeout_s: float
    fs_options: int
    batt_capacity_mah: float
    batt_low_volt: float
    batt_low_mah: float
    batt_low_timer_s: float
    batt_fs_low_act: int
    fence_enable: int
    fence_type: int
    fence_alt_max_m: float
    fence_radius_m: float
    fence_action: int


def decode_step_params(p: ParamStore) -> StepParams:
    return StepParams(p["GUID_TIMEOUT"], p["PSC_JERK_XY"], int(p["FS_GCS_ENABLE"]), p["FS_GCS_TIMEOUT"],
                      int(p["FS_OPTIONS"]), p["BATT_CAPACITY"], p["BATT_LOW_VOLT"], p["BATT_LOW_MAH"],
                      p["BATT_LOW_TIMER"], int(p["BATT_FS_LOW_ACT"]), int(p["FENCE_ENABLE"]), int(p["FENCE_TYPE"]),
                      p["FENCE_ALT_MAX"], p["FENCE_RADIUS"], int(p["FENCE_ACTION"]))
