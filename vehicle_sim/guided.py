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
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from utm_gcs.protocol import MissionItem, mavlink
from vehicle_sim.dynamics import Fleet, leg_limit
from vehicle_sim.modes import Mode
from vehicle_sim.params import ParamStore, Speeds, StepParams

__all__ = ["Guided", "GuidedHost", "GuidedState"]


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
    applied_to: NDArray[np.float64] | None = None  # the vel_enu _guided_apply_velocity last gave the fleet
    applied: tuple[Any, ...] = ()  # ... under these limits and fleet command count (_velaccel_key)


class GuidedHost(Protocol):
    """What GUIDED reads of its vehicle and asks of it."""

    fleet: Fleet
    index: int
    mode: Mode
    armed: bool
    land_complete: bool
    origin_enu: NDArray[np.float64]
    params: ParamStore
    outbox: list[Any]

    def speeds(self) -> Speeds: ...

    def step_params(self) -> StepParams: ...

    def hold(self, now: float) -> None: ...

    def takeoff_done(self) -> bool: ...

    def target_to_enu(self, lat_e7: int, lon_e7: int, alt_m: float, frame: int) -> NDArray[np.float64] | None: ...


class Guided:
    """GUIDED mode of one vehicle: its targets (``state``), reset at every mode change (:meth:`reset`)."""

    def __init__(self, host: GuidedHost) -> None:
        self._host = host
        self.state = GuidedState()

    def reset(self, submode: str = "none") -> None:
        self.state = GuidedState(submode=submode)

    def takeoff_running(self) -> bool:
        """A takeoff command is still climbing (it ends the sub-mode once done)."""
        if self.state.submode != "takeoff":
            return False
        if self._host.takeoff_done():
            self.state.submode = "none"
        return True

    def accepts_targets(self) -> bool:
        h = self._host
        return h.mode is Mode.GUIDED and h.armed and not h.land_complete

    def _limits(self) -> tuple[float, float, float, float, float]:
        s, g = self._host.speeds(), self.state
        return (g.speed_xy or s.xy_m_s, g.speed_up or s.up_m_s, g.speed_dn or s.dn_m_s, s.acc_xy_m_s2, s.acc_z_m_s2)

    def _switch(self, submode: str) -> None:
        if self.state.submode != submode:
            self.state = GuidedState(submode=submode)

    def go_to(self, dest: NDArray[np.float64], now: float) -> None:
        """A position target: fly there and hold (no timeout)."""
        h = self._host
        if h.land_complete:
            return
        self._switch("pos")
        spd, up, dn, acc, acc_z = self._limits()
        u = dest - h.fleet.tpos[h.index]
        n = float(np.linalg.norm(u))
        u = u / n if n > 1e-9 else np.zeros(3)
        h.fleet.start_leg(h.index, dest, vmax=leg_limit(u, spd, up, dn), amax=leg_limit(u, acc, acc_z, acc_z),
                          jerk=h.step_params().psc_jerk_xy, brake_accel=acc)
        self.state.pos_enu = np.asarray(dest, dtype=float)

    def stop(self, now: float) -> None:
        self._switch("velaccel")
        self.state.vel_enu = np.zeros(3)
        self.state.last_target_s = now
        self._host.hold(now)

    def change_speed(self, axis: int, speed_m_s: float, now: float) -> None:
        """DO_CHANGE_SPEED in GUIDED: the position controller's limit until the next sub-mode switch."""
        g = self.state
        if axis == 0:
            g.speed_xy = speed_m_s
        elif axis == 2:
            g.speed_up = speed_m_s
        else:
            g.speed_dn = speed_m_s
        if g.submode == "pos" and g.pos_enu is not None:
            self.go_to(g.pos_enu, now)

    def _velocity(
        self,
        vel: NDArray[np.float64],
        acc: NDArray[np.float64] | None,
        pos: NDArray[np.float64] | None,
        now: float,
    ) -> None:
        submode = "velaccel" if pos is None else "posvel"
        if vel is None:
            submode = "accel"
        self._switch(submode)
        g = self.state
        g.vel_enu, g.acc_enu, g.pos_enu, g.last_target_s = vel, acc, pos, now
        self._apply_velocity(now)

    def _apply_velocity(self, now: float) -> None:
        g, h = self.state, self._host
        f, i = h.fleet, h.index
        # velaccel: the same goal every step until a new target, speed or parameter, or another command
        if g.submode == "velaccel" and g.applied_to is g.vel_enu and g.applied == self._velaccel_key():
            return
        spd, up, dn, acc, acc_z = self._limits()
        if g.submode == "accel":
            goal = f.tvel[i] + (g.acc_enu if g.acc_enu is not None else 0.0) * 0.5
        else:
            goal = np.array(g.vel_enu, dtype=float)
            if g.submode == "posvel" and g.pos_enu is not None:
                carried = g.pos_enu + goal * (now - g.last_target_s)
                goal = goal + 1.0 * (carried - f.tpos[i])
            if g.speed_xy is not None:
                hs = math.hypot(goal[0], goal[1])
                if hs > g.speed_xy:
                    goal[:2] *= g.speed_xy / hs
        f.set_velocity(i, goal, amax_xy=acc, amax_z=acc_z, jerk=h.step_params().psc_jerk_xy)
        if g.submode == "velaccel":
            g.applied_to, g.applied = g.vel_enu, self._velaccel_key()

    def _velaccel_key(self) -> tuple[Any, ...]:
        g, h = self.state, self._host
        return g.speed_xy, g.speed_up, g.speed_dn, h.params.version, h.fleet.commanded[h.index]

    def run(self, now: float) -> None:
        """One autopilot step in GUIDED: the takeoff's end, the targets' GUID_TIMEOUT."""
        g = self.state
        if self.takeoff_running():
            return
        if g.submode in ("velaccel", "posvel", "accel"):
            timeout = self._host.step_params().guid_timeout_s
            if now - g.last_target_s > timeout:
                if g.submode == "posvel" and g.pos_enu is not None and g.vel_enu is not None:
                    carried = g.pos_enu + g.vel_enu * timeout
                    self.go_to(carried, now)
                else:
                    g.vel_enu = np.zeros(3)
                    g.acc_enu = None
                    g.submode = "velaccel"
                    g.last_target_s = math.inf
                    self._host.hold(now)
            elif math.isfinite(g.last_target_s):
                self._apply_velocity(now)

    def on_position_target_local(self, msg: Any, now: float) -> None:
        if not self.accepts_targets():
            return
        h = self._host
        mask, frame = int(msg.type_mask), int(msg.coordinate_frame)
        f, i = h.fleet, h.index
        # NED to ENU as plain tuples: a ground station sends these several times a second per vehicle
        pos, vel, acc = (msg.y, msg.x, -msg.z), (msg.vy, msg.vx, -msg.vz), (msg.afy, msg.afx, -msg.afz)
        if frame in (8, 9):  # BODY_NED, BODY_OFFSET_NED: rotate by heading, position relative to the vehicle
            yaw = float(f.yaw_rad[i])
            c, s = math.cos(yaw), math.sin(yaw)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            ned = np.array([[msg.x, msg.y, msg.z], [msg.vx, msg.vy, msg.vz], [msg.afx, msg.afy, msg.afz]], dtype=float)
            (pn, pe, pd), (vn, ve, vd), (an, ae, ad) = (rot @ row for row in ned)
            pos, vel, acc = (pe, pn, -pd), (ve, vn, -vd), (ae, an, -ad)
        if frame == 1:
            base = h.origin_enu
        elif frame in (7, 8, 9):
            base = f.pos[i]
        else:
            self.stop(now)
            return
        self._target(mask, base + np.array(pos, dtype=float), np.array(vel, dtype=float), np.array(acc, dtype=float),
                     now)

    def on_position_target_global(self, msg: Any, now: float) -> None:
        if not self.accepts_targets():
            return
        mask = int(msg.type_mask)
        pos = None
        if not mask & 7:
            pos = self._host.target_to_enu(int(msg.lat_int), int(msg.lon_int), float(msg.alt),
                                           int(msg.coordinate_frame))
            if pos is None:
                self.stop(now)
                return
        elif int(msg.coordinate_frame) not in (0, 3, 5, 6, 10, 11):
            self.stop(now)
            return
        vel = np.array([msg.vy, msg.vx, -msg.vz], dtype=float)
        acc = np.array([msg.afy, msg.afx, -msg.afz], dtype=float)
        if pos is not None and not mask & 0x38:
            mask |= 0x1C0  # GLOBAL_INT ignores acceleration with pos+vel
        self._target(mask, pos, vel, acc, now)

    def _target(self, mask: int, pos: NDArray[np.float64] | None, vel: NDArray[np.float64],
                acc: NDArray[np.float64], now: float) -> None:
        use_pos, use_vel, use_acc = not mask & 0x7, not mask & 0x38, not mask & 0x1C0
        if mask & 512 and use_acc:
            use_acc = False
            use_pos = use_vel = False  # force with accel: invalid
        bad_vel = use_vel and not all(math.isfinite(x) and abs(x) <= 1000.0 for x in vel.tolist())
        bad_pos = use_pos and (pos is None or not all(map(math.isfinite, pos.tolist())))
        bad_acc = use_acc and not all(map(math.isfinite, acc.tolist()))
        if bad_vel or bad_pos or bad_acc:
            self.stop(now)
        elif use_pos and not use_vel and not use_acc:
            self.go_to(pos, now)  # type: ignore[arg-type]
        elif use_vel and not use_pos:
            self._velocity(vel, acc if use_acc else None, None, now)
        elif use_pos and use_vel:
            self._velocity(vel, acc if use_acc else None, pos, now)
        elif use_acc and not use_pos and not use_vel:
            self._velocity(None, acc, None, now)  # type: ignore[arg-type]
        else:
            self.stop(now)

    def fly_to(self, msg: Any, now: float) -> None:
        """A "fly to here" MISSION_ITEM(_INT) (current 2, or 3 for an altitude change only)."""
        h = self._host
        if h.mode is not Mode.GUIDED:
            h.outbox.append(mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), 1, 0))
            return
        item = MissionItem.from_message(msg)
        dest = h.target_to_enu(item.x, item.y, item.z, item.frame)
        ok = dest is not None and self.accepts_targets()
        if ok:
            if int(msg.current) == 3:
                dest = h.fleet.tpos[h.index].copy()
                dest[2] = h.target_to_enu(item.x, item.y, item.z, item.frame)[2]  # type: ignore[index]
            self.go_to(dest, now)  # type: ignore[arg-type]
        h.outbox.append(mavlink.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                            0 if ok else 1, 0))
