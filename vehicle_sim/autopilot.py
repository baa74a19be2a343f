"""ArduCopter-like autopilot logic for one vehicle: pure code, stepped by the clock it is given.

A :class:`Vehicle` owns row ``index`` of the shared :class:`~vehicle_sim.dynamics.Fleet`. It takes
decoded MAVLink messages with ``receive(msg, now)``, advances its modes and failsafes with
``update(now)``, and queues outgoing pymavlink messages in ``outbox``. It never reads a clock or
touches a socket; ``now`` is simulated seconds since boot. Behaviour follows
``docs/ardupilot.md`` (section numbers in comments refer to it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from types import MethodType
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from utm_gcs.protocol import (FORCE_ARM_MAGIC, FORCE_DISARM_MAGIC, CommandRequest, CommandResult, CommandServer,
                              MissionCleared, MissionItem, MissionServer, MissionStored, deg_e7, mavlink, milli)
from utm_gcs.protocol.mission_transfer import TransferState
from vehicle_sim.dynamics import Fleet, Guidance, leg_limit
from vehicle_sim.geo import Geo
from vehicle_sim.failsafe import Failsafes
from vehicle_sim.guided import Guided
from vehicle_sim.mission_exec import AutoMission
from vehicle_sim.modes import MODE_RULES, PILOT_CLIMB_MODES, Mode
from vehicle_sim.params import ParamStore, Speeds, StepParams, decode_speeds, decode_step_params
from vehicle_sim.telemetry import STREAM_GROUPS, FleetPositions, Streams, build_message

__all__ = ["MAV_CMD_SIM_HOLD", "Vehicle", "VehicleConfig"]

MAV_CMD_SIM_HOLD = 31010  # MAV_CMD_USER_1: param1 = seconds to hold the vehicle stuck (0 releases)
ACCEPTED, DENIED, UNSUPPORTED, FAILED = (CommandResult.ACCEPTED, CommandResult.DENIED, CommandResult.UNSUPPORTED,
                                        CommandResult.FAILED)
SEV_CRITICAL, SEV_WARNING, SEV_INFO = 2, 4, 6
_T = TypeVar("_T")


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """Settings of one simulated vehicle that are not ArduPilot parameters."""

    boot_s: float = 10.0  # simulated seconds until EKF/GPS are ready (SITL: about 40 s)
    naming: str = "classic"  # parameter names: "classic" (4.6) or "2026" (master, SI units)
    capacity: int = 650  # mission items including home
    firmware: str = "ArduCopter V4.6.2 (5ee0b3a3)"
    unix_epoch_s: float = 1_767_225_600.0  # UTC time at boot, for SYSTEM_TIME


class Vehicle:
    """One simulated ArduCopter (system id ``index + 1``).

    It owns its GUIDED (:class:`~vehicle_sim.guided.Guided`) and AUTO
    (:class:`~vehicle_sim.mission_exec.AutoMission`) modes and its failsafes
    (:class:`~vehicle_sim.failsafe.Failsafes`); each reads the vehicle through its own narrow
    protocol (``GuidedHost``, ``AutoHost``, ``FailsafeHost``) and none of them knows this class.
    Takeoff, landing, RTL, the pilot modes, arming, commands and parameters are here."""

    def __init__(self, index: int, fleet: Fleet, geo: Geo, spawn_enu: NDArray[np.float64],
                 config: VehicleConfig | None = None, *, positions: FleetPositions) -> None:
        self.index = index
        self.sysid = index + 1
        self.fleet = fleet
        self.geo = geo
        self.config = config or VehicleConfig()
        self.params = ParamStore(self.config.naming)
        self._decoded: dict[Callable[[ParamStore], Any], tuple[int, Any]] = {}  # from_params: (version, value)
        self.params.set_internal("SYSID_THISMAV", self.sysid)
        self.unix_epoch_s = self.config.unix_epoch_s
        self.outbox: list[Any] = []
        self._deferred: list[Any] = []
        fleet.pos[index] = spawn_enu
        fleet.tpos[index] = spawn_enu
        fleet.set_ground(index)
        self.origin_enu = np.asarray(spawn_enu, dtype=float).copy()
        self.positions = positions  # the Simulation's, shared by its vehicles
        self.home_enu = self.origin_enu.copy()
        self.home_lla: NDArray[np.float64] | None = None
        self._ekf_ready = False
        self.mode = Mode.STABILIZE
        self.armed = False
        self.land_complete = True
        self.auto_armed = False
        self.streams = Streams()
        self.mission = MissionServer(self.sysid, 1, home=self._home_item(), capacity=self.config.capacity,
                                     statustext=self.text)
        self.guided = Guided(self)
        self.auto = AutoMission(self)
        self.failsafes = Failsafes(self)
        self._next_heartbeat_s = 0.0
        self._next_timesync_s = 10.0
        self._next_prearm_text_s = 0.0
        self._landed_since_s: float | None = 0.0
        self._rtl_stage = ""
        self.rtl_speed = 0.0  # RTL's horizontal speed: RTL_SPEED (or WPNAV_SPEED) when it starts, DO_CHANGE_SPEED
        self._rtl_until_s = 0.0
        self._land_after_s = 0.0
        self._param_queue: list[int] = []
        # RC input as on SITL without a transmitter: present, throttle (RC3) at 1000 us, below RC3_MIN, so
        # the stick reads its minimum; RC_CHANNELS_OVERRIDE from the GCS replaces it for RC_OVERRIDE_TIME
        self.rc_throttle_us = 1000
        self._rc_override: tuple[int, float] | None = None  # (throttle us, when)
        self.hold_until_s = 0.0
        self._booted_texts = False
        self._apply_params()
        self.commands = CommandServer({command: MethodType(run, self) for command, run in self._COMMANDS.items()})
        self._handlers: dict[str, Callable[[Any, float], None]] = {
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "SET_POSITION_TARGET_LOCAL_NED": self.guided.on_position_target_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self.guided.on_position_target_global,
            "TIMESYNC": self._on_timesync,
            "MISSION_SET_CURRENT": self.auto.on_mission_set_current,
            "AUTOPILOT_VERSION_REQUEST": self._on_autopilot_version_request,
        }

    # ------------------------------------------------------------------ helpers

    def text(self, severity: int, text: str) -> None:
        self.outbox.append(mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    # home and EKF readiness are read into every position message: the fleet's copy of them is
    # remade when they change (FleetPositions.references_changed)
    @property
    def home_enu(self) -> NDArray[np.float64]:
        return self._home_enu

    @home_enu.setter
    def home_enu(self, enu: NDArray[np.float64]) -> None:
        self._home_enu = enu
        self.positions.references_changed()

    @property
    def ekf_ready(self) -> bool:
        return self._ekf_ready

    @ekf_ready.setter
    def ekf_ready(self, ready: bool) -> None:
        self._ekf_ready = ready
        self.positions.references_changed()

    def param(self, name: str) -> float:
        return self.params[name]

    @property
    def position_enu(self) -> NDArray[np.float64]:
        return self.fleet.pos[self.index]

    def target_to_enu(self, lat_e7: int, lon_e7: int, alt_m: float, frame: int) -> NDArray[np.float64] | None:
        """ENU position of a global target in a MAV_FRAME (§5), or None if the frame or values are invalid."""
        return self.geo.target_to_enu(lat_e7, lon_e7, alt_m, frame, home_up_m=self.home_enu[2],
                                      here_enu=self.fleet.pos[self.index])

    @property
    def lla(self) -> NDArray[np.float64]:
        """Latitude, longitude (degrees) and altitude AMSL (m) now."""
        return self.positions.lla()[self.index]

    @property
    def rel_alt_m(self) -> float:
        return float(self.fleet.pos[self.index, 2] - self.home_enu[2])

    @property
    def battery_remaining_pct(self) -> int:
        return self.failsafes.battery.remaining_pct(self.step_params().batt_capacity_mah)

    def _home_item(self) -> MissionItem:
        lat, lon, alt = (self.home_lla if self.home_lla is not None else (0.0, 0.0, 0.0))
        return MissionItem.at(16, float(lat), float(lon), float(alt), frame=0)

    def speeds(self) -> Speeds:
        """WPNAV_* (either naming) in SI units, decoded again only after a parameter changed."""
        return self.from_params(decode_speeds)

    def step_params(self) -> StepParams:
        """The parameters read on every physics step, decoded again only after a parameter changed."""
        return self.from_params(decode_step_params)

    def from_params(self, decode: Callable[[ParamStore], _T]) -> _T:
        """``decode(self.params)``, cached on ``ParamStore.version`` (one cache entry per decoder)."""
        hit = self._decoded.get(decode)
        if hit is None or hit[0] != self.params.version:
            hit = self._decoded[decode] = (self.params.version, decode(self.params))
        return hit[1]  # type: ignore[no-any-return]

    def _apply_params(self) -> None:
        self.fleet.angle_max_rad[self.index] = math.radians(self.param("ANGLE_MAX") / 100.0)

    def attitude_rad(self) -> tuple[float, float, float]:
        acc = self.fleet.acc[self.index]
        yaw = float(self.fleet.yaw_rad[self.index])
        fwd = acc[0] * math.sin(yaw) + acc[1] * math.cos(yaw)
        right = acc[0] * math.cos(yaw) - acc[1] * math.sin(yaw)
        return math.atan2(right, 9.80665), -math.atan2(fwd, 9.80665), yaw

    def target_lla(self) -> NDArray[np.float64]:
        f, i = self.fleet, self.index
        if f.kind[i] == Guidance.PATH:
            dest = f.leg_a[i] + f.leg_u[i] * f.leg_len[i]
        else:
            dest = f.tpos[i]
        return self.geo.to_lla(dest)

    def nav_errors(self) -> tuple[float, float, float, float]:
        f, i = self.fleet, self.index
        dest = f.leg_a[i] + f.leg_u[i] * f.leg_len[i] if f.kind[i] == Guidance.PATH else f.tpos[i]
        d = dest - f.pos[i]
        bearing = math.degrees(math.atan2(d[0], d[1])) % 360.0
        return float(np.hypot(d[0], d[1])), bearing, float(d[2]), 0.0

    def landed_state(self) -> int:
        if not self.armed or self.land_complete:
            return 1  # ON_GROUND
        if self.mode is Mode.LAND or self._rtl_stage == "land":
            return 4  # LANDING
        return 2  # IN_AIR

    def _heartbeat(self) -> Any:
        rule = MODE_RULES[self.mode]
        base = 1 | 16 | 64
        if self.armed:
            base |= 128
            if rule.position_controlled and not self.land_complete:
                base |= 8
        # precedence (§1): CRITICAL on any failsafe, STANDBY while landed, BOOT before init, ACTIVE
        if self.failsafes.active:
            status = 5
        elif not self._booted_texts:
            status = 1
        elif not self.armed or self.land_complete:
            status = 3
        else:
            status = 4
        return mavlink.MAVLink_heartbeat_message(2, 3, base, int(self.mode), status, 3)

    # ------------------------------------------------------------------ input

    def receive(self, msg: Any, now: float) -> None:
        """Handle one decoded message addressed to anyone (routing is checked here)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT" or kind in ("RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL"):
            if msg.get_srcSystem() == int(self.param("SYSID_MYGCS")):
                self.failsafes.heard_gcs(now)
                if kind == "RC_CHANNELS_OVERRIDE" and msg.target_system in (0, self.sysid):
                    self._on_rc_override(int(msg.chan3_raw), now)
            return
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, 1):
            return
        handler = self._handlers.get(kind)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and int(msg.current) in (2, 3) and msg.mission_type == 0:
            self.guided.fly_to(msg, now)  # "fly to here": handled before the mission protocol
        elif kind.startswith("MISSION_"):
            self.mission.clear_locked = self.armed and self.mode is Mode.AUTO and self.auto.active
            self.mission.receive(msg, now)
            self._drain_mission(now)
        if handler is not None:
            handler(msg, now)

    def _drain_mission(self, now: float) -> None:
        self.outbox.extend(self.mission.pop_outgoing())
        for event in self.mission.pop_events():
            if isinstance(event, (MissionStored, MissionCleared)):
                self.params.set_internal("MIS_TOTAL", len(self.mission.items))
                self.auto.mission_changed(now)

    # ------------------------------------------------------------------ commands

    def _on_command(self, msg: Any, now: float) -> None:
        ack = self.commands.answer(msg, now)  # every command is answered (CommandServer's rules)
        if ack is not None:
            self.outbox.append(ack)

    def _cmd_arm(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        if p[0] == 1.0:
            return self.arm(now, force=int(p[1]) in (FORCE_ARM_MAGIC, FORCE_DISARM_MAGIC))
        if p[0] == 0.0:
            if not self.armed:
                return ACCEPTED
            if not self.land_complete and int(p[1]) != FORCE_DISARM_MAGIC:
                return FAILED
            self.disarm(now)
            return ACCEPTED
        return DENIED

    def _cmd_set_mode(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        if not int(p[0]) & 1:
            return DENIED
        return ACCEPTED if self.set_mode(int(p[1]), now) else FAILED

    def _cmd_takeoff(self, req: CommandRequest) -> int:
        p, frame, is_int, now = req.params, req.frame, req.is_int, req.now
        if is_int and frame != 3:
            return DENIED
        alt_enu = self.home_enu[2] + float(p[6])
        allowed = self.mode is Mode.GUIDED or (self.mode in (Mode.LOITER, Mode.ALT_HOLD, Mode.POSHOLD) and p[2] != 0)
        if (not self.armed or not self.land_complete or not allowed or not math.isfinite(alt_enu)
                or alt_enu <= self.fleet.pos[self.index, 2]):
            return FAILED
        self.start_takeoff(alt_enu, now)
        self.guided.reset("takeoff")
        self.auto_armed = True
        return ACCEPTED

    def _cmd_rtl(self, req: CommandRequest) -> int:
        now = req.now
        return ACCEPTED if self.set_mode(Mode.RTL, now) else FAILED

    def _cmd_land(self, req: CommandRequest) -> int:
        now = req.now
        return ACCEPTED if self.set_mode(Mode.LAND, now) else FAILED

    def _cmd_loiter(self, req: CommandRequest) -> int:
        now = req.now
        return ACCEPTED if self.set_mode(Mode.LOITER, now) else FAILED

    def _cmd_mission_start(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        if p[0] != 0 or p[1] != 0:
            return DENIED
        if self.mode is not Mode.AUTO and not self.set_mode(Mode.AUTO, now):
            return FAILED
        self.auto_armed = True
        if not self.auto.active and self.armed:
            self.auto.start_or_resume(now)
        return ACCEPTED

    def _cmd_change_speed(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        if self.mode not in (Mode.AUTO, Mode.GUIDED, Mode.RTL):
            return FAILED
        kind = int(p[0])
        if p[1] <= 0 or kind > 3 or not math.isfinite(p[1]):
            return DENIED
        self.change_speed(kind, float(p[1]), now)
        return ACCEPTED

    def _cmd_reposition(self, req: CommandRequest) -> int:
        p, frame, is_int, now = req.params, req.frame, req.is_int, req.now
        if not is_int:
            return UNSUPPORTED
        if self.mode is not Mode.GUIDED:
            if not int(p[1]) & 1:
                return DENIED
            if not self.set_mode(Mode.GUIDED, now):
                return FAILED
        dest = self.target_to_enu(int(p[4]), int(p[5]), float(p[6]), frame)
        if dest is None:
            return FAILED
        self.guided.go_to(dest, now)
        return ACCEPTED

    def _cmd_set_mission_current(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        return ACCEPTED if self.auto.set_current(int(p[0]), now, resume=int(p[1]) == 1) else DENIED

    def _cmd_pause_continue(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        if self.mode not in (Mode.AUTO, Mode.GUIDED):
            return FAILED
        return ACCEPTED if self.auto.pause_continue(int(p[0]) == 1, now) else FAILED

    def _cmd_set_message_interval(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return DENIED
        msg_id, interval_us = int(p[0]), p[1]
        if p[2] != 0 or not Streams.known(msg_id):
            return DENIED
        if interval_us == -1:
            self.streams.set_interval(msg_id, None, now)
        elif interval_us == 0:
            self.streams.set_interval(msg_id, None, now)  # default rate of every stream is 0 in Copter
        else:
            self.streams.set_interval(msg_id, min(max(interval_us, 1000.0), 60e6) / 1e6, now)
        return ACCEPTED

    def _cmd_get_message_interval(self, req: CommandRequest) -> int:
        p = req.params
        if not (math.isfinite(p[0]) and 0 <= p[0] <= 65535):
            return DENIED
        msg_id = int(p[0])
        interval = self.streams.interval_s.get(msg_id)
        us = 1_000_000 if msg_id == 0 else (int(interval * 1e6) if interval else -1)  # -1: not streamed
        self.outbox.append(mavlink.MAVLink_message_interval_message(msg_id, us))
        return ACCEPTED

    def _cmd_request_message(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        if not math.isfinite(p[0]):
            return FAILED
        msg_id = int(p[0])
        if msg_id == 0:
            self.outbox.append(self._heartbeat())
            return ACCEPTED
        if msg_id == 22:
            self._queue_param_list()
            return ACCEPTED
        if msg_id == 242 and self.home_lla is None:
            return FAILED
        built = build_message(self, msg_id, now)
        if built is None:
            return FAILED
        self._deferred.append(built)  # ArduPilot: the ACK usually arrives before the message
        return ACCEPTED

    def _cmd_capabilities(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        if int(p[0]) != 1:
            return FAILED
        self._deferred.append(build_message(self, 148, now))
        return ACCEPTED

    def _cmd_get_home(self, req: CommandRequest) -> int:
        now = req.now
        if self.home_lla is None:
            return FAILED
        self._deferred.append(build_message(self, 242, now))
        return ACCEPTED

    def _cmd_set_home(self, req: CommandRequest) -> int:
        p, is_int, now = req.params, req.is_int, req.now
        if int(p[0]) == 1:
            self._set_home(self.fleet.pos[self.index].copy(), now)
            return ACCEPTED
        lat, lon = (p[4] / 1e7, p[5] / 1e7) if is_int else (p[4], p[5])
        if not (
            math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180 and math.isfinite(p[6])
        ):
            return FAILED
        self._set_home(self.geo.to_enu(lat, lon, p[6]), now)
        return ACCEPTED

    def _cmd_sim_hold(self, req: CommandRequest) -> int:
        p, now = req.params, req.now
        if not math.isfinite(p[0]) or p[0] < 0:
            return DENIED
        self.inject_hold(float(p[0]), now)
        return ACCEPTED

    _COMMANDS: dict[int, Callable[[Vehicle, CommandRequest], int]] = {
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm, mavlink.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        mavlink.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        mavlink.MAV_CMD_NAV_LAND: _cmd_land, mavlink.MAV_CMD_NAV_LOITER_UNLIM: _cmd_loiter,
        mavlink.MAV_CMD_MISSION_START: _cmd_mission_start, mavlink.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
        mavlink.MAV_CMD_DO_REPOSITION: _cmd_reposition,
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: _cmd_set_mission_current,
        mavlink.MAV_CMD_DO_PAUSE_CONTINUE: _cmd_pause_continue,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        mavlink.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_capabilities,
        mavlink.MAV_CMD_GET_HOME_POSITION: _cmd_get_home, mavlink.MAV_CMD_DO_SET_HOME: _cmd_set_home,
        MAV_CMD_SIM_HOLD: _cmd_sim_hold,
    }

    # ------------------------------------------------------------------ fault injection

    def inject_hold(self, duration_s: float, now: float) -> None:
        """Freeze this vehicle (body and guidance target) for ``duration_s`` simulated seconds; 0 releases."""
        self.hold_until_s = now + duration_s
        self.fleet.stuck[self.index] = duration_s > 0

    # ------------------------------------------------------------------ arming

    def prearm_failure(self) -> str | None:
        if not self.ekf_ready and MODE_RULES[self.mode].needs_position:
            return "Need Position Estimate"  # mandatory: ARMING_CHECK=0 does not skip it
        if int(self.param("ARMING_CHECK")) == 0:  # AP_Arming_Copter::run_pre_arm_checks: only mandatory_checks
            return None
        if int(self.param("FS_GCS_ENABLE")) == 2:
            return "FS_GCS_ENABLE=2 removed, see FS_OPTIONS"
        if self.failsafes.gcs_active:
            return "GCS failsafe on"
        return None

    def arm(self, now: float, *, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not self.ekf_ready and MODE_RULES[self.mode].needs_position:
            self.text(SEV_CRITICAL, "PreArm: Need Position Estimate")
            return FAILED
        if not force:
            reason = self.prearm_failure()
            if reason is not None:
                self.text(SEV_CRITICAL, f"PreArm: {reason}")
                return FAILED
            armable = MODE_RULES[self.mode].armable or (self.mode is Mode.AUTO and int(self.param("AUTO_OPTIONS")) & 1)
            if not armable:
                self.text(SEV_CRITICAL, f"Arm: {self.mode.name} mode not armable")
                return FAILED
        self.armed = True
        # "auto-armed" needs pilot throttle, a takeoff command or MISSION_START (AUTO_OPTIONS bit 1 in AUTO)
        self.auto_armed = self.mode is Mode.AUTO and bool(int(self.param("AUTO_OPTIONS")) & 2)
        self._landed_since_s = now
        self.land_complete = True
        self.failsafes.battery.set_load(armed=True, flying=False)
        self._set_home(self.fleet.pos[self.index].copy(), now)
        if self.mode is Mode.AUTO and self.auto_armed:
            self.auto.start_or_resume(now)
        return ACCEPTED

    def disarm(self, now: float) -> None:
        if not self.armed:
            return
        self.armed = False
        self.auto_armed = False
        self.fleet.set_ground(self.index)
        self.land_complete = True
        self.failsafes.battery.set_load(armed=False, flying=False)
        self.text(SEV_INFO, "Disarming motors")

    def _set_home(self, enu: NDArray[np.float64], now: float) -> None:
        self.home_enu = np.asarray(enu, dtype=float).copy()
        self.home_lla = self.geo.to_lla(self.home_enu)
        self.mission.set_home(self._home_item())
        self.outbox.append(build_message(self, 242, now))

    # ------------------------------------------------------------------ modes

    def set_mode(self, number: int, now: float) -> bool:
        """Change mode as ArduCopter's Copter::set_mode does; False (with STATUSTEXT) on failure."""
        try:
            mode = Mode(number)
        except ValueError:
            self.text(SEV_WARNING, f"No such mode {number}")
            return False
        if mode is self.mode:
            return True  # ArduCopter does not re-initialise the current mode
        rule = MODE_RULES[mode]
        reason: str | None = None
        if not rule.implemented:
            reason = "init failed"
        elif rule.needs_position and not self.ekf_ready and self.armed:  # disarmed: any mode (ignore_checks)
            reason = "requires position"
        elif mode is Mode.AUTO:
            reason = self.auto.init_failure()
        if reason is not None:
            self.text(SEV_WARNING, f"Mode change to {mode.name} failed: {reason}")
            return False
        previous = self.mode
        self.mode = mode
        self._enter_mode(mode, previous, now)
        self.outbox.append(self._heartbeat())
        return True

    def _enter_mode(self, mode: Mode, previous: Mode, now: float) -> None:
        f, i = self.fleet, self.index
        if previous is Mode.AUTO:
            self.auto.exit()
        self._rtl_stage = ""
        self.guided.reset()
        flying = self.armed and not self.land_complete
        if mode is Mode.AUTO:
            self.auto.enter(now)
        elif mode is Mode.RTL:
            if flying:
                self.rtl_begin(now)
        elif mode is Mode.LAND:
            if flying:
                self.land_begin(now, delay_s=0.0)
        elif flying:
            self.hold(now)  # GUIDED, LOITER, BRAKE, STABILIZE, ALT_HOLD, POSHOLD: stop and hold
        elif f.kind[i] != Guidance.GROUND and not self.armed:
            f.set_ground(i)

    def hold(self, now: float) -> None:
        s = self.speeds()
        self.fleet.set_velocity(self.index, np.zeros(3), amax_xy=s.acc_xy_m_s2, amax_z=s.acc_z_m_s2,
                                jerk=self.step_params().psc_jerk_xy)

    # ------------------------------------------------------------------ takeoff / land / RTL

    def _leave_ground(self) -> None:
        f, i = self.fleet, self.index
        f.tpos[i] = f.pos[i]
        f.tvel[i] = 0.0
        f.tacc[i] = 0.0
        f.kind[i] = Guidance.PATH
        self.land_complete = False
        self._landed_since_s = None

    def start_takeoff(self, alt_enu: float, now: float) -> None:
        s = self.speeds()
        if self.land_complete:
            self._leave_ground()
        dest = self.fleet.pos[self.index].copy()
        dest[2] = alt_enu
        self.fleet.start_leg(self.index, dest, vmax=s.up_m_s, amax=s.acc_z_m_s2, jerk=self.param("PSC_JERK_Z"),
                             brake_accel=s.acc_xy_m_s2)

    def takeoff_done(self) -> bool:
        return self.fleet.leg_finished(self.index) or (
            self.fleet.leg_remaining_m(self.index) < 0.1 and self.fleet.kind[self.index] == Guidance.PATH)

    def land_begin(self, now: float, delay_s: float) -> None:
        self._land_after_s = now + delay_s
        self.hold(now)

    def land_run(self, now: float) -> None:
        if now < self._land_after_s or self.land_complete:
            return
        s = self.speeds()
        high = self.param("LAND_SPEED_HIGH") / 100.0 or s.dn_m_s
        low = max(self.param("LAND_SPEED"), 30) / 100.0
        speed = high if self.rel_alt_m > self.param("LAND_ALT_LOW") / 100.0 else low
        self.fleet.set_velocity(self.index, np.array([0.0, 0.0, -speed]), amax_xy=s.acc_xy_m_s2, amax_z=s.acc_z_m_s2,
                                jerk=5.0)

    def pause_landing(self, until_s: float) -> None:
        """LAND waits until ``until_s`` before it descends (a failsafe's LAND_WITH_DELAY_MS)."""
        self._land_after_s = until_s

    def change_speed(self, kind: int, speed_m_s: float, now: float) -> None:
        """DO_CHANGE_SPEED, as a command or a mission item: kind 0/1 horizontal, 2 climb, 3 descent (§4)."""
        axis = 0 if kind in (0, 1) else kind
        if self.mode is Mode.GUIDED:
            self.guided.change_speed(axis, speed_m_s, now)
        elif self.mode is Mode.RTL or (self.mode is Mode.AUTO and self.auto.nav_stage == "rtl"):
            if axis == 0 and speed_m_s >= 0.1:
                self.rtl_speed = speed_m_s
                self.auto.retarget_current_leg(axis)
        else:
            self.auto.override_speed(axis, speed_m_s)

    def rtl_begin(self, now: float) -> None:
        climb_to = max(self.param("RTL_ALT") / 100.0, self.rel_alt_m + self.param("RTL_CLIMB_MIN") / 100.0)
        self._rtl_alt_enu = self.home_enu[2] + climb_to
        self.rtl_speed = (self.param("RTL_SPEED") or self.param("WPNAV_SPEED")) / 100.0
        s = self.speeds()
        if self.fleet.pos[self.index, 2] < self._rtl_alt_enu - 0.5:
            self._rtl_stage = "climb"
            dest = self.fleet.tpos[self.index].copy()
            dest[2] = self._rtl_alt_enu
            self.fleet.start_leg(self.index, dest, vmax=s.up_m_s, amax=s.acc_z_m_s2, jerk=s.jerk_m_s3,
                                 brake_accel=s.acc_xy_m_s2)
        else:
            self._rtl_alt_enu = float(self.fleet.pos[self.index, 2])
            self._rtl_return(now)

    def _rtl_return(self, now: float) -> None:
        _, up, dn, acc, acc_z, jerk, _ = self.speeds()
        self._rtl_stage = "return"
        dest = self.home_enu.copy()
        dest[2] = self._rtl_alt_enu
        u = dest - self.fleet.tpos[self.index]
        n = float(np.linalg.norm(u))
        u = u / n if n > 1e-9 else u
        self.fleet.start_leg(self.index, dest, vmax=leg_limit(u, self.rtl_speed, up, dn),
                             amax=leg_limit(u, acc, acc_z, acc_z), jerk=jerk, brake_accel=acc)

    def rtl_run(self, now: float) -> None:
        f, i = self.fleet, self.index
        if self._rtl_stage == "climb" and f.leg_finished(i):
            self._rtl_return(now)
        elif self._rtl_stage == "return" and f.leg_finished(i):
            self._rtl_stage = "loiter"
            self._rtl_until_s = now + self.param("RTL_LOIT_TIME") / 1000.0
        elif self._rtl_stage == "loiter" and now >= self._rtl_until_s:
            final = self.param("RTL_ALT_FINAL") / 100.0
            if final > 0:
                self._rtl_stage = "final"
                s = self.speeds()
                dest = f.tpos[i].copy()
                dest[2] = self.home_enu[2] + final
                f.start_leg(i, dest, vmax=s.dn_m_s, amax=s.acc_z_m_s2, jerk=s.jerk_m_s3, brake_accel=s.acc_xy_m_s2)
            else:
                self._rtl_stage = "land"
                self.land_begin(now, 0.0)
        elif self._rtl_stage == "land":
            self.land_run(now)

    def landing(self) -> bool:
        return self.mode is Mode.LAND or self._rtl_stage == "land" or self.auto.landing()

    # ------------------------------------------------------------------ parameters

    def _param_value(self, name: str, index: int) -> Any | None:
        found = self.params.exposed(name)
        if found is None:
            return None
        value, ptype = found
        return mavlink.MAVLink_param_value_message(name.encode(), float(value), ptype, len(self.params), index)

    def _queue_param_list(self) -> None:
        self._param_queue = list(range(len(self.params)))

    def _on_param_request_list(self, msg: Any, now: float) -> None:
        self.text(SEV_INFO, self.config.firmware)
        self.text(SEV_INFO, "SIM vehicle_sim")
        self.text(SEV_INFO, "Frame: QUAD/X")
        self._queue_param_list()

    def _on_param_request_read(self, msg: Any, now: float) -> None:
        """PARAM_VALUE, or PARAM_ERROR DOES_NOT_EXIST for a name (or index) this vehicle has not, as
        ArduPilot's ``GCS_MAVLINK::param_io_timer`` / ``send_parameter_async_replies`` answer
        (libraries/GCS_MAVLink/GCS_Param.cpp): the name as asked, the index as asked."""
        index = int(msg.param_index)
        name = self.params.by_index(index) if index >= 0 else _param_name(msg.param_id)
        out = self._param_value(name, self.params.index_of(name)) if name is not None and name in self.params else None
        if out is None:
            out = self._param_error(msg, "" if index >= 0 else _param_name(msg.param_id), index,
                                    mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
        self.outbox.append(out)

    @staticmethod
    def _param_error(msg: Any, name: str, index: int, error: int) -> Any:
        return mavlink.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                   name.encode()[:16], index, error)

    def _on_param_set(self, msg: Any, now: float) -> None:
        """As ArduPilot's ``GCS_MAVLINK::handle_param_set``: PARAM_ERROR DOES_NOT_EXIST for an unknown
        name, VALUE_OUT_OF_RANGE for NaN or Inf, PERMISSION_DENIED (and the value kept) for one it
        will not let a ground station write."""
        name = _param_name(msg.param_id)
        value = float(msg.param_value)
        result = self.params.set_exposed(name, value)
        if result is None:
            error = (mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST if name not in self.params
                     else mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
            self.outbox.append(self._param_error(msg, name, -1, error))
            return
        if result is False:
            self.text(SEV_WARNING, f"Param write denied ({name})")
            self.outbox.append(self._param_error(msg, name, -1, mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED))
        self._apply_param_changes(now)
        out = self._param_value(name, 65535)
        if out is not None:
            self.outbox.append(out)

    def _apply_param_changes(self, now: float) -> None:
        for name in self.params.changed:
            if name.startswith("SR0_"):
                group = next((g for g, (n, _) in STREAM_GROUPS.items() if name == f"SR0_{n}"), None)
                if group is not None:
                    self.streams.set_group_rate(group, self.param(name), now)
            elif name.startswith("WPNAV_"):
                self.auto.wpnav_changed(name, now)
        self.params.changed.clear()
        self._apply_params()

    def _on_request_data_stream(self, msg: Any, now: float) -> None:
        rate = float(msg.req_message_rate) if int(msg.start_stop) else 0.0
        self.streams.set_group_rate(int(msg.req_stream_id), rate, now)

    def _on_timesync(self, msg: Any, now: float) -> None:
        if int(msg.tc1) == 0:
            self.outbox.append(mavlink.MAVLink_timesync_message(int(now * 1e9), int(msg.ts1)))

    def _on_autopilot_version_request(self, msg: Any, now: float) -> None:
        self._deferred.append(build_message(self, 148, now))

    # ------------------------------------------------------------------ periodic update

    _deferred: list[Any]

    def update(self, now: float) -> None:
        """Advance modes, failsafes and timers to ``now`` (simulated seconds since boot)."""
        f, i = self.fleet, self.index
        if self.hold_until_s and now >= self.hold_until_s:
            self.hold_until_s = 0.0
            f.stuck[i] = False
        if not self.ekf_ready:
            self._boot(now)
        if self.armed:
            self._check_landing(now)
            if self.mode is Mode.GUIDED:
                self.guided.run(now)
            elif self.mode is Mode.AUTO:
                self.auto.run(now)
            elif self.mode is Mode.RTL:
                self.rtl_run(now)
            elif self.mode is Mode.LAND:
                self.land_run(now)
            elif self.mode in PILOT_CLIMB_MODES:
                self._pilot_run(now)
        elif now >= self._next_prearm_text_s and self._booted_texts:
            reason = self.prearm_failure()
            if reason is not None:
                self.text(SEV_CRITICAL, f"PreArm: {reason}")
            self._next_prearm_text_s = now + 30.0
        sp = self.step_params()
        self.failsafes.check(now, sp)
        if self.mission.state is TransferState.RECEIVING:  # idle, it has nothing to time out or send
            self.mission.handle_timeout(now)
            self._drain_mission(now)
        if self._param_queue:
            batch, self._param_queue = self._param_queue[:40], self._param_queue[40:]
            for k in batch:
                name = self.params.by_index(k)
                if name is not None:
                    self.outbox.append(self._param_value(name, k))

    def outbox_deferred(self) -> None:
        """Append messages answered with an ACK first (REQUEST_MESSAGE and friends) to the outbox."""
        if self._deferred:
            self.outbox.extend(m for m in self._deferred if m is not None)
            self._deferred.clear()

    def periodic(self, now: float) -> None:
        """Queue HEARTBEAT (1 Hz), TIMESYNC (every 10 s) and every telemetry message that is due."""
        if now >= self._next_heartbeat_s:
            self.outbox.append(self._heartbeat())
            self._next_heartbeat_s = now + 1.0
        if now >= self._next_timesync_s:
            self.outbox.append(mavlink.MAVLink_timesync_message(0, int(now * 1e9) + self.sysid))
            self._next_timesync_s = now + 10.0
        for msg_id in self.streams.due(now):
            built = build_message(self, msg_id, now)
            if built is not None:
                self.outbox.append(built)

    def _boot(self, now: float) -> None:
        if not self._booted_texts and now >= 0.5:
            self._booted_texts = True
            if self.mode is not Mode.STABILIZE and not self.armed:
                # ArduCopter ends init_ardupilot() in INITIAL_MODE (STABILIZE), undoing a mode a GCS set
                # while the heartbeat still said BOOT (seen on SITL, ArduCopter/system.cpp)
                previous, self.mode = self.mode, Mode.STABILIZE
                self._enter_mode(Mode.STABILIZE, previous, now)
            self.text(SEV_INFO, "ArduPilot Ready")
            self.text(SEV_INFO, "EKF3 IMU0 tilt alignment complete")
            self.text(SEV_INFO, "EKF3 IMU0 MAG0 initial yaw alignment complete")
            self._next_prearm_text_s = now
        if now >= self.config.boot_s:
            self.ekf_ready = True
            self.text(SEV_INFO, "EKF3 IMU0 origin set")
            self.text(SEV_INFO, "EKF3 IMU0 is using GPS")
            olat, olon, oalt = self.geo.to_lla(self.origin_enu)
            self.outbox.append(mavlink.MAVLink_gps_global_origin_message(
                deg_e7(olat), deg_e7(olon), milli(oalt), int(now * 1e6)))
            self._set_home(self.fleet.pos[self.index].copy(), now)

    def _check_landing(self, now: float) -> None:
        f, i = self.fleet, self.index
        on_ground = f.pos[i, 2] <= 0.02 and abs(f.vel[i, 2]) < 0.3
        if self.land_complete:
            if (now - (self._landed_since_s or now) >= self.param("DISARM_DELAY") > 0
                    and f.kind[i] == Guidance.GROUND):
                self.text(SEV_INFO, "Auto disarm")
                self.disarm(now)
            return
        if on_ground and (f.kind[i] == Guidance.VEL and f.vgoal[i, 2] < 0 or self.landing()):
            if self._landed_since_s is None:
                self._landed_since_s = now
            elif now - self._landed_since_s >= 1.0:
                self.land_complete = True
                f.set_ground(i)
                if self.landing():
                    self.disarm(now)
                self._landed_since_s = now
        else:
            self._landed_since_s = None

    # ------------------------------------------------------------------ the pilot's throttle

    def _on_rc_override(self, chan3_us: int, now: float) -> None:
        if chan3_us == 65535:
            return  # UINT16_MAX: leave the channel as it is
        self._rc_override = None if chan3_us == 0 else (chan3_us, now)  # 0 releases it back to the RC input

    def throttle_control(self, now: float) -> float:
        """The throttle stick, 0..1000 (RC3 between RC3_MIN and RC3_MAX; an override while it is fresh)."""
        us = self.rc_throttle_us
        if self._rc_override is not None:
            value, when = self._rc_override
            keep_s = self.param("RC_OVERRIDE_TIME")
            if now - when <= keep_s or keep_s < 0:
                us = value
            else:
                self._rc_override = None
        lo, hi = self.param("RC3_MIN"), self.param("RC3_MAX")
        return min(max((us - lo) / max(hi - lo, 1.0) * 1000.0, 0.0), 1000.0)  # every physics step: no numpy

    def pilot_climb_rate_m_s(self, now: float) -> float:
        """Copter::get_pilot_desired_climb_rate: 0 inside THR_DZ about mid-stick, down to -PILOT_SPEED_DN
        (0 means PILOT_SPEED_UP) at the bottom, up to PILOT_SPEED_UP at the top."""
        thr = self.throttle_control(now)
        dz = min(max(float(self.param("THR_DZ")), 0.0), 400.0)
        bottom, top = 500.0 - dz, 500.0 + dz
        up = self.param("PILOT_SPEED_UP") / 100.0
        dn = (abs(self.param("PILOT_SPEED_DN")) or self.param("PILOT_SPEED_UP")) / 100.0
        if thr < bottom:
            return dn * (thr - bottom) / bottom
        if thr > top:
            return up * (thr - top) / (1000.0 - top)
        return 0.0

    def _pilot_run(self, now: float) -> None:
        """ALT_HOLD, LOITER, POSHOLD: hold the horizontal position, climb or sink as the throttle says."""
        if self.guided.takeoff_running():  # a takeoff command in these modes climbs first
            return
        if self.land_complete:
            return
        acc = self.speeds().acc_xy_m_s2
        self.fleet.set_velocity(self.index, np.array([0.0, 0.0, self.pilot_climb_rate_m_s(now)]), amax_xy=acc,
                                amax_z=self.param("PILOT_ACCEL_Z") / 100.0, jerk=self.step_params().psc_jerk_xy)

    def _on_set_mode(self, msg: Any, now: float) -> None:
        if int(msg.base_mode) & 1:
            self.set_mode(int(msg.custom_mode), now)


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
