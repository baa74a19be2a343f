"""GUIDED mode of the simulated copter: SET_POSITION_TARGET_*, DO_REPOSITION, fly-to items, GUID_TIMEOUT.

Rules (docs/ardupilot.md §5): targets are never acknowledged and are dropped unless the mode is
GUIDED; an invalid target (frame, type_mask combination, NaN, a velocity over 1000 m/s, a bad lat/lon)
makes the vehicle brake and hover; a group (position, velocity, acceleration) counts as given only if
none of its three ignore bits is set; velocity and acceleration targets time out after GUID_TIMEOUT.
Yaw and yaw-rate fields are not simulated: the heading follows the direction of travel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from utm_gcs.protocol import MissionItem, mavlink
from vehicle_sim.dynamics import leg_limit
from vehicle_sim.modes import Mode

if TYPE_CHECKING:
    from vehicle_sim.autopilot import Vehicle

__all__ = ["GuidedMixin", "GuidedState"]


@dataclass(slots=True)
class GuidedState:
    submode: str = "none"  # none, takeoff, pos, velaccel, posvel, accel
    last_target_s: float = 0.0
    vel_enu: NDArray[np.float64] | None = None
    acc_enu: NDArray[np.float64] | None = None
    pos_enu: NDArray[np.float64] | None = None
    speed_xy: float | None = None  # DO_CHANGE_SPEED in GUIDED, reset at every sub-mode switch
    speed_up: float | None = None
    speed_dn: float | None = None
    takeoff_alt_enu: float = 0.0
    applied_to: NDArray[np.float64] | None = None  # the vel_enu _guided_apply_velocity last gave the fleet
    applied: tuple[Any, ...] = ()  # ... under these limits and fleet command count (_velaccel_key)



class GuidedMixin:
    """The GUIDED-mode part of :class:`~vehicle_sim.autopilot.Vehicle`."""


    def _guided_accepts_targets(self: Vehicle) -> bool:
        return self.mode is Mode.GUIDED and self.armed and not self.land_complete

    def _guided_limits(self: Vehicle) -> tuple[float, float, float, float, float]:
        spd, up, dn, acc, acc_z, jerk, _ = self.speeds()
        g = self.guided
        return (g.speed_xy or spd, g.speed_up or up, g.speed_dn or dn, acc, acc_z)

    def _guided_switch(self: Vehicle, submode: str) -> None:
        if self.guided.submode != submode:
            self.guided = GuidedState(submode=submode)

    def _guided_pos(self: Vehicle, dest: NDArray[np.float64], now: float) -> None:
        if self.land_complete:
            return
        self._guided_switch("pos")
        spd, up, dn, acc, acc_z = self._guided_limits()
        u = dest - self.fleet.tpos[self.index]
        n = float(np.linalg.norm(u))
        u = u / n if n > 1e-9 else np.zeros(3)
        self.fleet.start_leg(self.index, dest, vmax=leg_limit(u, spd, up, dn), amax=leg_limit(u, acc, acc_z, acc_z),
                             jerk=self.step_params().psc_jerk_xy, brake_accel=acc)
        self.guided.pos_enu = np.asarray(dest, dtype=float)

    def _guided_stop(self: Vehicle, now: float) -> None:
        self._guided_switch("velaccel")
        self.guided.vel_enu = np.zeros(3)
        self.guided.last_target_s = now
        self._hold(now)

    def _guided_velocity(
        self: Vehicle,
        vel: NDArray[np.float64],
        acc: NDArray[np.float64] | None,
        pos: NDArray[np.float64] | None,
        now: float,
    ) -> None:
        submode = "velaccel" if pos is None else "posvel"
        if vel is None:
            submode = "accel"
        self._guided_switch(submode)
        g = self.guided
        g.vel_enu, g.acc_enu, g.pos_enu, g.last_target_s = vel, acc, pos, now
        self._guided_apply_velocity(now)

    def _guided_apply_velocity(self: Vehicle, now: float) -> None:
        g = self.guided
        f, i = self.fleet, self.index
        # velaccel: the same goal every step until a new target, speed or parameter, or another command
        if g.submode == "velaccel" and g.applied_to is g.vel_enu and g.applied == self._velaccel_key():
            return
        spd, up, dn, acc, acc_z = self._guided_limits()
        if g.submode == "accel":
            goal = f.tvel[i] + (g.acc_enu if g.acc_enu is not None else 0.0) * 0.5
        else:
            goal = np.array(g.vel_enu, dtype=float)
            if g.submode == "posvel" and g.pos_enu is not None:
                carried = g.pos_enu + goal * (now - g.last_target_s)
                goal = goal + 1.0 * (carried - f.tpos[i])
            if g.speed_xy is not None:
                h = math.hypot(goal[0], goal[1])
                if h > g.speed_xy:
                    goal[:2] *= g.speed_xy / h
        f.set_velocity(i, goal, amax_xy=acc, amax_z=acc_z, jerk=self.step_params().psc_jerk_xy)
        if g.submode == "velaccel":
            g.applied_to, g.applied = g.vel_enu, self._velaccel_key()

    def _velaccel_key(self: Vehicle) -> tuple[Any, ...]:
        g = self.guided
        return g.speed_xy, g.speed_up, g.speed_dn, self.params.version, self.fleet.commanded[self.index]

    def _guided_run(self: Vehicle, now: float) -> None:
        g = self.guided
        if g.submode == "takeoff":
            if self._takeoff_done():
                g.submode = "none"
            return
        if g.submode in ("velaccel", "posvel", "accel"):
            timeout = self.step_params().guid_timeout_s
            if now - g.last_target_s > timeout:
                if g.submode == "posvel" and g.pos_enu is not None and g.vel_enu is not None:
                    carried = g.pos_enu + g.vel_enu * timeout
                    self._guided_pos(carried, now)
                else:
                    g.vel_enu = np.zeros(3)
                    g.acc_enu = None
                    g.submode = "velaccel"
                    g.last_target_s = math.inf
                    self._hold(now)
            elif math.isfinite(g.last_target_s):
                self._guided_apply_velocity(now)

    def _on_position_target_local(self: Vehicle, msg: Any, now: float) -> None:
        if not self._guided_accepts_targets():
            return
        mask, frame = int(msg.type_mask), int(msg.coordinate_frame)
        f, i = self.fleet, self.index
        yaw = float(f.yaw_rad[i])
        pos_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
        vel_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        acc_ned = np.array([msg.afx, msg.afy, msg.afz], dtype=float)
        if frame in (8, 9):  # BODY_NED, BODY_OFFSET_NED: rotate by heading, position relative to the vehicle
            c, s = math.cos(yaw), math.sin(yaw)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            pos_ned, vel_ned, acc_ned = rot @ pos_ned, rot @ vel_ned, rot @ acc_ned
        if frame == 1:
            base = self.origin_enu
        elif frame in (7, 8, 9):
            base = f.pos[i]
        else:
            self._guided_stop(now)
            return
        ned_to_enu = lambda v: np.array([v[1], v[0], -v[2]])  # noqa: E731
        self._guided_target(mask, base + ned_to_enu(pos_ned), ned_to_enu(vel_ned), ned_to_enu(acc_ned), now)

    def _on_position_target_global(self: Vehicle, msg: Any, now: float) -> None:
        if not self._guided_accepts_targets():
            return
        mask = int(msg.type_mask)
        pos = None
        if not mask & 7:
            pos = self._global_to_enu(int(msg.lat_int), int(msg.lon_int), float(msg.alt), int(msg.coordinate_frame))
            if pos is None:
                self._guided_stop(now)
                return
        elif int(msg.coordinate_frame) not in (0, 3, 5, 6, 10, 11):
            self._guided_stop(now)
            return
        vel = np.array([msg.vy, msg.vx, -msg.vz], dtype=float)
        acc = np.array([msg.afy, msg.afx, -msg.afz], dtype=float)
        if pos is not None and not mask & 0x38:
            mask |= 0x1C0  # GLOBAL_INT ignores acceleration with pos+vel
        self._guided_target(mask, pos, vel, acc, now)

    def _guided_target(self: Vehicle, mask: int, pos: NDArray[np.float64] | None, vel: NDArray[np.float64],
                       acc: NDArray[np.float64], now: float) -> None:
        use_pos, use_vel, use_acc = not mask & 0x7, not mask & 0x38, not mask & 0x1C0
        if mask & 512 and use_acc:
            use_acc = False
            use_pos = use_vel = False  # force with accel: invalid
        bad_vel = use_vel and (not np.all(np.isfinite(vel)) or np.any(np.abs(vel) > 1000.0))
        bad_pos = use_pos and (pos is None or not np.all(np.isfinite(pos)))
        bad_acc = use_acc and not np.all(np.isfinite(acc))
        if bad_vel or bad_pos or bad_acc:
            self._guided_stop(now)
        elif use_pos and not use_vel and not use_acc:
            self._guided_pos(pos, now)  # type: ignore[arg-type]
        elif use_vel and not use_pos:
            self._guided_velocity(vel, acc if use_acc else None, None, now)
        elif use_pos and use_vel:
            self._guided_velocity(vel, acc if use_acc else None, pos, now)
        elif use_acc and not use_pos and not use_vel:
            self._guided_velocity(None, acc, None, now)  # type: ignore[arg-type]
        else:
            self._guided_stop(now)

    def _guided_fly_to(self: Vehicle, msg: Any, now: float) -> None:
        if self.mode is not Mode.GUIDED:
            self.outbox.append(mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), 1, 0))
            return
        item = MissionItem.from_message(msg)
        dest = self._global_to_enu(item.x, item.y, item.z, item.frame)
        ok = dest is not None and self._guided_accepts_targets()
        if ok:
            if int(msg.current) == 3:
                dest = self.fleet.tpos[self.index].copy()
                dest[2] = self._global_to_enu(item.x, item.y, item.z, item.frame)[2]  # type: ignore[index]
            self._guided_pos(dest, now)  # type: ignore[arg-type]
        self.outbox.append(mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                               0 if ok else 1, 0))

    def _global_to_enu(self: Vehicle, lat_e7: int, lon_e7: int, alt_m: float, frame: int) -> NDArray[np.float64] | None:
        """ENU position of a global target in a MAV_FRAME; None if the frame or values are invalid."""
        if abs(lat_e7) > 900_000_000 or abs(lon_e7) > 1_800_000_000 or not math.isfinite(alt_m):
            return None
        if frame in (0, 5, 2):
            alt_amsl = alt_m
        elif frame in (3, 6, 10, 11):  # terrain is flat at home altitude in the simulator
            alt_amsl = float(self.geo.alt_m + self.home_enu[2] + alt_m)
        else:
            return None
        if lat_e7 == 0 and lon_e7 == 0:
            enu = self.fleet.pos[self.index].copy()
            enu[2] = alt_amsl - self.geo.alt_m
            return enu
        return self.geo.to_enu(lat_e7 / 1e7, lon_e7 / 1e7, alt_amsl)

