"""Telemetry streams of one simulated vehicle: stream groups, message intervals, message builders.

ArduCopter's defaults are 0 Hz for every group, so nothing but HEARTBEAT (1 Hz) and event messages
flows until a GCS asks (REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL, SRn_* parameters, REQUEST_MESSAGE).
A REQUEST_DATA_STREAM overwrites the intervals of every message in its group. The simulator keeps
one set of rates per vehicle (ArduPilot keeps one per link); see README.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from utm_gcs.protocol import MissionServer, deg_e7, mavlink, milli
from vehicle_sim.dynamics import Fleet
from vehicle_sim.failsafe import Failsafes
from vehicle_sim.geo import Geo
from vehicle_sim.mission_exec import AutoMission
from vehicle_sim.modes import Mode
from vehicle_sim.params import StepParams
from vehicle_sim.schedule import next_due

__all__ = ["STREAM_GROUPS", "PackedMessage", "FleetPositions", "Streams", "TelemetrySource", "build_message",
           "position_fields"]

# MAV_DATA_STREAM id -> (SRn suffix, message ids)
STREAM_GROUPS: dict[int, tuple[str, tuple[int, ...]]] = {
    1: ("RAW_SENS", ()),
    2: ("EXT_STAT", (1, 42, 24, 62, 87)),
    3: ("RC_CHAN", ()),
    4: ("RAW_CTRL", ()),
    6: ("POSITION", (33, 32)),
    10: ("EXTRA1", (30,)),
    11: ("EXTRA2", (74,)),
    12: ("EXTRA3", (2, 147, 193)),
}


class TelemetrySource(Protocol):
    """What the messages describe of a vehicle (read only)."""

    index: int
    sysid: int
    fleet: Fleet
    mode: Mode
    armed: bool
    ekf_ready: bool
    home_enu: NDArray[np.float64]
    origin_enu: NDArray[np.float64]
    home_lla: NDArray[np.float64] | None
    unix_epoch_s: float
    mission: MissionServer
    auto: AutoMission
    failsafes: Failsafes
    positions: FleetPositions

    @property
    def lla(self) -> NDArray[np.float64]: ...

    @property
    def battery_remaining_pct(self) -> int: ...

    def step_params(self) -> StepParams: ...

    def prearm_failure(self) -> str | None: ...

    def attitude_rad(self) -> tuple[float, float, float]: ...

    def nav_errors(self) -> tuple[float, float, float, float]: ...

    def target_lla(self) -> NDArray[np.float64]: ...

    def landed_state(self) -> int: ...


_EXTRA_INTERVAL_IDS = (31, 242, 245, 85, 230, 148)  # accepted by SET_MESSAGE_INTERVAL only
G = 9.80665


class Streams:
    """Per-message intervals (seconds of simulated time) and their next due times."""

    def __init__(self) -> None:
        self.interval_s: dict[int, float] = {}
        self.next_due_s: dict[int, float] = {}
        self.earliest_s = math.inf

    @staticmethod
    def known(msg_id: int) -> bool:
        return any(msg_id in ids for _, ids in STREAM_GROUPS.values()) or msg_id in _EXTRA_INTERVAL_IDS

    def set_interval(self, msg_id: int, interval_s: float | None, now: float) -> None:
        if interval_s is None or interval_s <= 0:
            self.interval_s.pop(msg_id, None)
            self.next_due_s.pop(msg_id, None)
        else:
            self.interval_s[msg_id] = interval_s
            self.next_due_s[msg_id] = now
        self.earliest_s = min(self.next_due_s.values(), default=math.inf)

    def set_group_rate(self, stream_id: int, rate_hz: float, now: float) -> None:
        groups = [g for g in STREAM_GROUPS if g != 0] if stream_id == 0 else [stream_id]
        for group in groups:
            if group not in STREAM_GROUPS:
                continue
            for msg_id in STREAM_GROUPS[group][1]:
                self.set_interval(msg_id, 1.0 / rate_hz if rate_hz > 0 else None, now)

    def due(self, now: float) -> list[int] | tuple[()]:
        if now < self.earliest_s:
            return ()  # most steps (20 Hz physics, 10 Hz streams): no new list
        out = []
        due, earliest = self.next_due_s, math.inf
        for msg_id, t in due.items():
            if now >= t:
                out.append(msg_id)
                interval = self.interval_s[msg_id]
                due[msg_id] = t = next_due(t, now, interval)
            if t < earliest:
                earliest = t
        self.earliest_s = earliest
        return out


_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC16 = getattr(mavlink, "mcrf4xx", None)  # pymavlink's C CRC-16/MCRF4XX (its fastcrc dependency)


class PackedMessage:
    """A message kept as its class and field values, packed straight into a MAVLink 2 frame.

    The position messages go out 20 times a vehicle-second; a pymavlink message object and its
    ``pack`` (header object, bytearray, CRC object) cost several times the struct packing that
    makes the frame. ``pack(mav)`` gives the bytes pymavlink's ``cls(*fields).pack(mav)`` gives
    (tests/vehicle_sim/test_telemetry_frames.py); signed or MAVLink 1 frames are left to pymavlink.
    Values are checked when packed, as pymavlink checks them (``struct.error``).
    :meth:`from_payload` makes one from its payload already packed (the whole fleet's position
    messages are packed at once by numpy); its fields are then read from the payload when asked.
    """

    __slots__ = ("cls", "_fields", "_payload", "time_boot_ms")

    def __init__(self, cls: type, *fields: Any) -> None:
        self.cls = cls
        self._fields: tuple[Any, ...] | None = fields
        self._payload: bytes | None = None
        self.time_boot_ms: int = fields[0]  # both packed messages have it first; read per datagram

    @classmethod
    def from_payload(cls, msg_cls: type, time_boot_ms: int, payload: bytes) -> PackedMessage:
        """``payload``: the message's fields as ``msg_cls.unpacker`` packs them (untruncated)."""
        self = cls.__new__(cls)
        self.cls, self._fields, self._payload, self.time_boot_ms = msg_cls, None, payload, time_boot_ms
        return self

    @property
    def fields(self) -> tuple[Any, ...]:
        if self._fields is None:
            self._fields = self.cls.unpacker.unpack(self._payload)
        return self._fields

    def get_type(self) -> str:
        return self.cls.msgname

    def __getattr__(self, name: str) -> Any:
        if name in PackedMessage.__slots__:  # not set yet (copy, pickle)
            raise AttributeError(name)
        try:
            return self.fields[_FIELD_INDEX[self.cls][name]]
        except KeyError:
            raise AttributeError(name) from None

    def message(self) -> Any:
        """The pymavlink message object with these fields."""
        return self.cls(*self.fields)

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        if force_mavlink1 or mav.signing.sign_outgoing or _CRC16 is None:
            return self.message().pack(mav, force_mavlink1=force_mavlink1)
        cls = self.cls
        payload = self._payload if self._payload is not None else cls.unpacker.pack(*self._fields)
        # MAVLink 2 drops the payload's trailing zero bytes, keeping at least one (pymavlink's _pack)
        payload = payload.rstrip(b"\0") or b"\0"
        frame = _V2_HEADER.pack(253, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, cls.id & 0xFFFF,
                                cls.id >> 16) + payload
        return frame + _CRC.pack(_CRC16(frame[1:] + _CRC_EXTRA[cls.id], 0xFFFF))


_CRC = struct.Struct("<H")
_PACKED = (mavlink.MAVLink_global_position_int_message, mavlink.MAVLink_local_position_ned_message)
_CRC_EXTRA = {cls.id: bytes((cls.crc_extra,)) for cls in _PACKED}
_FIELD_INDEX = {cls: {name: k for k, name in enumerate(cls.fieldnames)} for cls in _PACKED}
assert all(cls.fieldnames[0] == "time_boot_ms" for cls in _PACKED)  # PackedMessage.time_boot_ms
# the payloads as numpy lays them out: MAVLink's wire order is the declared order for both
_GPI_DTYPE = np.dtype([("t", "<u4"), ("i32", "<i4", 4), ("i16", "<i2", 3), ("hdg", "<u2")])
_LPN_DTYPE = np.dtype([("t", "<u4"), ("f32", "<f4", 6)])
assert all(cls.ordered_fieldnames == cls.fieldnames and cls.unpacker.size == d.itemsize == _GPI_DTYPE.itemsize
           for cls, d in zip(_PACKED, (_GPI_DTYPE, _LPN_DTYPE)))


def build_message(v: TelemetrySource, msg_id: int, now: float) -> Any | None:
    """The message ``msg_id`` describing vehicle ``v`` at ``now``, or None if it has none to give."""
    builder = _BUILDERS.get(msg_id)
    return None if builder is None else builder(v, now)


def _boot_ms(now: float) -> int:
    return int(now * 1000.0) & 0xFFFFFFFF


_GEO_SCALE = np.array([1e7, 1e7, 1000.0])  # GLOBAL_POSITION_INT's lat, lon (degE7) and alt (mm)

# What the position messages take of each vehicle besides its fleet row: EKF ready (n x 1),
# home's up coordinate (n) and the EKF origin (n x 3). They change at boot and when home is set.
References = tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]


def position_fields(vs: Sequence[TelemetrySource],
                    lla: NDArray[np.float64]) -> tuple[list[list[int]], list[list[float]]]:
    """GLOBAL_POSITION_INT's and LOCAL_POSITION_NED's fields (all but time_boot_ms) of the vehicles
    ``vs`` of one fleet, whose geodetic positions are the rows of ``lla``: computed for all of them
    at once, as rounding and reading numpy rows one vehicle at a time cost several times the packing.
    numpy's rint rounds half to even as Python's round() does and astype(int64) truncates as int()
    does: the fields are the ones the per-vehicle formulas give (tests/vehicle_sim/test_telemetry_frames.py)."""
    gpi, lpn = _columns(vs[0].fleet, [v.index for v in vs], references(vs), lla)
    return gpi.tolist(), lpn.tolist()


def references(vs: Sequence[TelemetrySource]) -> References:
    """The vehicles' :data:`References`, in the order of ``vs``."""
    return (np.array([v.ekf_ready for v in vs])[:, None], np.array([v.home_enu.item(2) for v in vs]),
            np.array([v.origin_enu.tolist() for v in vs]).reshape(-1, 3))


def _columns(f: Fleet, idx: list[int] | slice, refs: References,
             lla: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The rows of :func:`position_fields` as arrays: int64 (n x 8) and float64 (n x 6)."""
    ekf, home_z, origin = refs
    pos, vel, yaw = f.pos[idx], f.vel[idx], f.yaw_rad[idx]
    # ArduPilot sends 0, 0 until the EKF has an origin
    geo = np.where(ekf, np.rint(lla * _GEO_SCALE), 0.0)
    rel_alt = np.rint((pos[:, 2] - home_z) * 1000)  # Vehicle.rel_alt_m
    speed = np.clip(np.rint(vel[:, (1, 0)] * 100), -32768, 32767)  # north, east
    down = np.clip(np.rint(-vel[:, 2] * 100), -32768, 32767)
    with np.errstate(invalid="ignore"):  # a value past int64 becomes INT64_MIN: refused when packed, not here
        hdg = (np.degrees(yaw) * 100).astype(np.int64) % 36000
        gpi = np.column_stack((geo, rel_alt, speed, down, hdg)).astype(np.int64)
    lpn = np.column_stack((pos[:, 1] - origin[:, 1], pos[:, 0] - origin[:, 0], origin[:, 2] - pos[:, 2],
                           vel[:, 1], vel[:, 0], -vel[:, 2]))
    return gpi, lpn


_I32 = 2**31


def _payloads(f: Fleet, refs: References, lla: NDArray[np.float64],
              boot_ms: int) -> tuple[bytes, bytes, NDArray[np.bool_]]:
    """Every vehicle's GLOBAL_POSITION_INT and LOCAL_POSITION_NED payload at ``boot_ms``, packed, and
    which rows are good: a row with a value that is not finite or does not fit its field (which
    struct would refuse) must be packed alone, so that it fails as it should."""
    gpi, lpn = _columns(f, slice(None), refs, lla)
    # LOCAL_POSITION_NED's floats are the position and velocity (NaN fails the comparison), and the
    # geodetic fields come from the position; only the heading is in neither
    i32 = gpi[:, :4]  # not abs(): a float past int64 became INT64_MIN, whose abs() is itself, negative
    good = ((i32 >= -_I32) & (i32 < _I32)).all(1) & (np.abs(lpn) < 3.4e38).all(1) & np.isfinite(f.yaw_rad)
    g = np.empty(f.n, _GPI_DTYPE)
    g["t"], g["i32"], g["i16"], g["hdg"] = boot_ms, gpi[:, :4], gpi[:, 4:7], gpi[:, 7]
    loc = np.empty(f.n, _LPN_DTYPE)
    loc["t"], loc["f32"] = boot_ms, lpn
    return g.tobytes(), loc.tobytes(), good


class FleetPositions:
    """What a Simulation's vehicles report of their positions, computed for the whole fleet at once.

    ``lla()``: every vehicle's latitude, longitude and altitude, from the fleet's ENU rows once per
    physics step, when first asked (only the position messages need it, at 10 Hz of the 20 Hz
    physics). ``message(v, now, which)``: vehicle ``v``'s GLOBAL_POSITION_INT (``which`` 0) or
    LOCAL_POSITION_NED (1), cut from payloads packed for every vehicle at once while the periodic
    messages of one step are built: the Simulation opens it after the step and every vehicle's update
    (an update may move its row: a landing zeroes the velocity) and closes it after the last
    vehicle's messages; closed, it gives None and a message is computed for its vehicle alone.
    ``vehicles`` is the Simulation's list, filled after this is made (each vehicle is given it).
    """

    def __init__(self, fleet: Fleet, geo: Geo, vehicles: Sequence[TelemetrySource]) -> None:
        self.fleet = fleet
        self.geo = geo
        self.vehicles = vehicles
        self._lla: NDArray[np.float64] | None = None
        self._at: float | None = None
        self._tick: tuple[int, tuple[bytes, bytes], NDArray[np.bool_]] | None = None
        self._refs: References | None = None

    def moved(self) -> None:
        """The fleet stepped: positions are stale."""
        self._lla = None

    def references_changed(self) -> None:
        """A vehicle's EKF became ready or its home was set (the vehicles tell: see Vehicle.home_enu)."""
        self._refs = None

    def lla(self) -> NDArray[np.float64]:
        if self._lla is None:
            self._lla = self.geo.to_lla(self.fleet.pos)
        return self._lla

    def open(self, now: float) -> None:
        self._at, self._tick = now, None

    def close(self) -> None:
        self._at, self._tick = None, None

    def message(self, v: TelemetrySource, now: float, which: int) -> PackedMessage | None:
        """``v``'s position message ``which``, or None while closed (or asked at another time)."""
        if self._at != now:
            return None
        if self._tick is None:
            if self._refs is None:
                self._refs = references(self.vehicles)
            # the Simulation's vehicles are the fleet's rows in order: whole columns, no gather
            boot_ms = _boot_ms(now)
            gpi, lpn, good = _payloads(self.fleet, self._refs, self.lla(), boot_ms)
            self._tick = boot_ms, (gpi, lpn), good
        boot_ms, payloads, good = self._tick
        i = v.index
        if not good[i]:
            return None
        size = _PAYLOAD_SIZE
        return PackedMessage.from_payload(_PACKED[which], boot_ms, payloads[which][i * size:(i + 1) * size])


_PAYLOAD_SIZE = _GPI_DTYPE.itemsize


def _position_message(v: TelemetrySource, now: float, which: int) -> PackedMessage:
    msg = v.positions.message(v, now, which)
    if msg is not None:
        return msg
    gpi, lpn = position_fields([v], v.lla[None, :])
    return PackedMessage(_PACKED[which], _boot_ms(now), *(lpn if which else gpi)[0])


def _global_position_int(v: TelemetrySource, now: float) -> Any:
    return _position_message(v, now, 0)


def _local_position_ned(v: TelemetrySource, now: float) -> Any | None:
    if not v.ekf_ready:
        return None
    return _position_message(v, now, 1)


def _attitude(v: TelemetrySource, now: float) -> Any:
    roll, pitch, yaw = v.attitude_rad()
    return mavlink.MAVLink_attitude_message(_boot_ms(now), roll, pitch, yaw, 0.0, 0.0, 0.0)


def _attitude_quaternion(v: TelemetrySource, now: float) -> Any:
    roll, pitch, yaw = v.attitude_rad()
    cr, sr, cp, sp, cy, sy = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2),
                              math.cos(yaw / 2), math.sin(yaw / 2))
    return mavlink.MAVLink_attitude_quaternion_message(
        _boot_ms(now), cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0])


def _vfr_hud(v: TelemetrySource, now: float) -> Any:
    vel = v.fleet.vel[v.index]
    gs = float(np.hypot(vel[0], vel[1]))
    hdg = int(math.degrees(v.fleet.yaw_rad[v.index])) % 360
    throttle = 0 if not v.armed else int(min(100, 40 + 5 * v.fleet.acc[v.index][2]))
    return mavlink.MAVLink_vfr_hud_message(gs, gs, hdg, throttle, float(v.lla[2]), float(vel[2]))


_SENSORS = 1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768 | 65536 | 0x200000 | 0x2000000 | 0x10000000


_GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE


def _sys_status(v: TelemetrySource, now: float) -> Any:
    # The geofence bits as GCS_MAVLINK::update_sensor_status_flags sets them from AC_Fence: present
    # and enabled when FENCE_ENABLE is set, and *healthy* unless a present fence is breached
    # (AC_Fence::sys_status_failed: "not failed if not present"), so no fence reads healthy.
    fence = _GEOFENCE if v.step_params().fence_enable == 1 else 0
    present = _SENSORS | fence
    health = _SENSORS | _GEOFENCE
    if fence and v.failsafes.fence_breaches:
        health &= ~_GEOFENCE
    if not v.ekf_ready:
        health &= ~(32 | 0x200000)
    if v.prearm_failure() is not None:
        health &= ~0x10000000
    battery = v.failsafes.battery
    return mavlink.MAVLink_sys_status_message(
        present, present, health, 200, int(battery.voltage_v * 1000), int(battery.current_a * 100),
        v.battery_remaining_pct, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def _gps_raw_int(v: TelemetrySource, now: float) -> Any:
    lat, lon, alt = v.lla
    vel = v.fleet.vel[v.index]
    fix = 3 if v.ekf_ready else 1
    cog = int(math.degrees(math.atan2(vel[0], vel[1])) * 100) % 36000
    return mavlink.MAVLink_gps_raw_int_message(
        int(now * 1e6), fix, deg_e7(lat), deg_e7(lon), milli(alt), 121, 200,
        int(np.hypot(vel[0], vel[1]) * 100), cog, 10 if v.ekf_ready else 0, 0, 300, 500, 40, 0, 0)


def _mission_current(v: TelemetrySource, now: float) -> Any:
    return mavlink.MAVLink_mission_current_message(v.auto.nav_seq, len(v.mission.items), v.auto.state_code(),
                                                   1 if v.mode is Mode.AUTO else 0)


def _nav_controller_output(v: TelemetrySource, now: float) -> Any:
    dist, bearing, alt_err, xtrack = v.nav_errors()
    roll, pitch, yaw = v.attitude_rad()
    return mavlink.MAVLink_nav_controller_output_message(
        math.degrees(roll), math.degrees(pitch), int(math.degrees(yaw)), int(bearing), min(int(dist), 65535),
        alt_err, 0.0, xtrack)


def _position_target_global_int(v: TelemetrySource, now: float) -> Any:
    lat, lon, alt = v.target_lla()
    return mavlink.MAVLink_position_target_global_int_message(
        _boot_ms(now), 0, 0xFF8, deg_e7(lat), deg_e7(lon), alt, 0, 0, 0, 0, 0, 0, 0, 0)


def _system_time(v: TelemetrySource, now: float) -> Any:
    unix_us = int((v.unix_epoch_s + now) * 1e6) if v.ekf_ready else 0
    return mavlink.MAVLink_system_time_message(unix_us, _boot_ms(now))


def _battery_status(v: TelemetrySource, now: float) -> Any:
    battery = v.failsafes.battery
    cells = [int(battery.voltage_v * 1000)] + [65535] * 9
    return mavlink.MAVLink_battery_status_message(
        0, 1, 3, 2500, cells, int(battery.current_a * 100), int(battery.consumed_mah), -1,
        v.battery_remaining_pct, 0, 0, [0, 0, 0, 0], 0, 0)


def _ekf_status_report(v: TelemetrySource, now: float) -> Any:
    flags = 831 if v.ekf_ready else 1
    return mavlink.MAVLink_ekf_status_report_message(flags, 0.02, 0.03, 0.02, 0.01, 0.0, 0.0)


def _home_position(v: TelemetrySource, now: float) -> Any | None:
    if v.home_lla is None:
        return None
    lat, lon, alt = v.home_lla
    return mavlink.MAVLink_home_position_message(deg_e7(lat), deg_e7(lon), milli(alt),
                                                 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(now * 1e6))


def _extended_sys_state(v: TelemetrySource, now: float) -> Any:
    return mavlink.MAVLink_extended_sys_state_message(0, v.landed_state())


def _autopilot_version(v: TelemetrySource, now: float) -> Any:
    # MISSION_FLOAT, PARAM_FLOAT, MISSION_INT, COMMAND_INT, SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED,
    # SET_POSITION_TARGET_GLOBAL_INT, FLIGHT_TERMINATION, COMPASS_CALIBRATION, MAVLINK2. No FTP, TERRAIN,
    # MISSION_FENCE or MISSION_RALLY bits: the simulator does not implement those.
    caps = 1 | 2 | 4 | 8 | 64 | 128 | 256 | 2048 | 4096 | 8192
    version = (4 << 24) | (6 << 16) | (2 << 8) | 255
    return mavlink.MAVLink_autopilot_version_message(
        caps, version, 0, 0, 0, list(b"5ee0b3a3"), [0] * 8, [0] * 8, 0x1209, 0x5740, v.sysid, [0] * 18)


_BUILDERS = {
    1: _sys_status, 2: _system_time, 24: _gps_raw_int, 30: _attitude, 31: _attitude_quaternion,
    32: _local_position_ned, 33: _global_position_int, 42: _mission_current, 62: _nav_controller_output,
    74: _vfr_hud, 87: _position_target_global_int, 147: _battery_status, 148: _autopilot_version,
    193: _ekf_status_report, 242: _home_position, 245: _extended_sys_state,
}
