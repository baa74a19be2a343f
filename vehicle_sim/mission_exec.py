"""AUTO mode: running the stored mission the way ArduCopter's mode_auto and AP_Mission do.

Rules followed (docs/ardupilot.md §2-§4, and AP_Mission::advance_current_nav_cmd as seen on
SITL): the DO items after NAV item n run when n *completes*, just before the next NAV item starts
("Reached command #6", "Mission: 7 ChangeSpeed", "Mission: 8 WP"; DO_CHANGE_SPEED completes at
once), and a waypoint and the DO items run as it completes send one MISSION_ITEM_REACHED, the last
DO item's seq (ArduPilot queues one reached index per link, overwritten in the same loop); a WAYPOINT with no
delay whose next NAV item is a WAYPOINT/SPLINE/LOITER in the same altitude frame gets a *next leg*
(pass-through, blended corner), otherwise the vehicle stops there and the waypoint counts once the profile has
finished and the vehicle is within WPNAV_RADIUS. param1 delay is whole seconds, counted from arrival. After the last
item the mission is COMPLETE and the vehicle holds in AUTO (or disarms if landed).
Entering AUTO re-initialises the waypoint controller (ModeAuto::init: wp_and_spline_init, desired speed
overrides cleared): the speed is WPNAV_SPEED again, and the first leg starts from the vehicle's own
position and velocity (ArduCopter: its stopping point), not from the previous mode's target. A lower
speed reaching a leg whose S-curve has started is limited as SCurve::set_speed_max limits it
(:func:`_lowered_limit`): the acceleration still ends at the speed it can no longer give up, and a slower
speed after it needs the cruise to last more than 12 jerk times (about 3.6 s with the default WPNAV_JERK
and ATC_INPUT_TC); otherwise the leg flies out its profile and the new speed applies from the next leg.
So a mission resumed at a waypoint flies the leg after it at WPNAV_SPEED's profile unless a
DO_CHANGE_SPEED runs *before* that waypoint starts (make the speed item current: AP_Mission::resume runs
the current DO item first).
SPLINE_WAYPOINT flies a cubic Hermite curve (tangents from the arrival direction and the next
waypoint) as short blended legs; LOITER_TURNS flies to its location and stops (no circling).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from utm_gcs.protocol import MissionItem, MissionServer, mavlink
from vehicle_sim.dynamics import Fleet, leg_limit, stopping_distance, stopping_speed
from vehicle_sim.modes import Mode
from vehicle_sim.params import Speeds

__all__ = ["AutoHost", "AutoMission", "NAV_COMMANDS"]

NAV_COMMANDS = frozenset({16, 17, 18, 19, 20, 21, 22, 31, 82, 92, 93, 94})
_PASS_THROUGH_NEXT = frozenset({16, 82, 17, 19, 94})
_NAMES = {16: "WP", 17: "LoitUnlim", 18: "LoitTurns", 19: "LoitTime", 20: "RTL", 21: "Land", 22: "Takeoff",
          31: "LoitAltitude", 82: "SplineWP", 93: "Delay", 94: "PayloadPlace", 112: "CondDelay", 113: "CondChangeAlt",
          114: "CondDist", 115: "CondYaw", 177: "Jump", 178: "ChangeSpeed", 179: "SetHome", 201: "SetROI",
          189: "LandStart", 183: "SetServo", 181: "SetRelay", 206: "SetCamTriggDst", 92: "GuidedEnable"}
NOT_STARTED, ACTIVE, COMPLETE = 2, 3, 5


def _lowered_limit(length_m: float, s_m: float, v: float, a: float, vmax_old: float, vmax_new: float, amax: float,
                   jerk: float, input_tc_s: float) -> tuple[float, float | None]:
    """The speed limit a started leg (at ``s_m`` of ``length_m``, speed ``v``, accel ``a``) flies with when
    its limit is lowered from ``vmax_old`` to ``vmax_new``, as SCurve::set_speed_max allows, and the limit
    it takes once its acceleration has ended (None: no change then).

    A leg still accelerating reaches at least what its profile can no longer give up (the speed at the end
    of the jerk-down, or at the end of the jerk-up phase when the constant-accel phase can still be cut);
    below that only a speed-change phase *after* the acceleration can slow it, and only if the cruise
    then lasts more than 12 jerk times (``jerk_time * 12 < L / V``; snap as
    AC_WPNav::calc_scurve_jerk_and_snap). A cruising leg slows at once under the same condition.
    """
    arr = lambda x: np.array([x], dtype=float)  # noqa: E731
    if vmax_new >= vmax_old:
        return vmax_new, None
    peak = min(vmax_old, max(float(stopping_speed(arr(length_m / 2.0), arr(amax), arr(jerk))[0]), v))
    accelerating = a > 0 and v < peak - 0.05
    if accelerating:
        floor = min(peak, max(v + a * a / (2.0 * jerk), min(peak, amax * amax / jerk)))
    else:
        floor = max(v, 0.1)
    if vmax_new >= floor:
        return vmax_new, None
    snap = jerk * math.pi / (2.0 * max(input_tc_s, 0.1)) * 0.5
    jerk_time = min((abs(floor - vmax_new) * math.pi / (4.0 * snap)) ** (1.0 / 3.0), jerk * math.pi / (2.0 * snap))
    accel_d = (v + floor) / 2.0 * max(floor - v, 0.0) / max(amax, 1e-3) if accelerating else 0.0
    stop_d = float(stopping_distance(arr(floor), arr(0.0), arr(amax), arr(jerk))[0])
    room = jerk_time * 12.0 < (length_m - s_m - accel_d - stop_d) / floor
    if not room:
        return floor, None
    return (floor, vmax_new) if accelerating else (vmax_new, None)


def _alt_frame_class(frame: int) -> int:
    return {0: 0, 5: 0, 2: 0, 3: 1, 6: 1, 10: 2, 11: 2}.get(frame, -1)


class AutoHost(Protocol):
    """What AUTO reads of its vehicle and the vehicle-level actions a mission item starts."""

    fleet: Fleet
    index: int
    mode: Mode
    armed: bool
    land_complete: bool
    auto_armed: bool
    rtl_speed: float
    mission: MissionServer
    outbox: list[Any]

    def text(self, severity: int, text: str) -> None: ...

    def param(self, name: str) -> float: ...

    def speeds(self) -> Speeds: ...

    def hold(self, now: float) -> None: ...

    def start_takeoff(self, alt_enu: float, now: float) -> None: ...

    def takeoff_done(self) -> bool: ...

    def land_begin(self, now: float, delay_s: float) -> None: ...

    def land_run(self, now: float) -> None: ...

    def rtl_begin(self, now: float) -> None: ...

    def rtl_run(self, now: float) -> None: ...

    def disarm(self, now: float) -> None: ...

    def change_speed(self, kind: int, speed_m_s: float, now: float) -> None: ...

    def target_to_enu(self, lat_e7: int, lon_e7: int, alt_m: float, frame: int) -> NDArray[np.float64] | None: ...


class AutoMission:
    """AUTO mode of one vehicle: where it is in its stored mission and what the running item does."""

    def __init__(self, host: AutoHost) -> None:
        self._host = host
        self.fleet, self.index, self.mission, self.outbox = host.fleet, host.index, host.mission, host.outbox
        self.text: Callable[[int, str], None] = host.text
        self.nav_seq = 0
        self.mission_state = NOT_STARTED
        self._resume_seq = 1
        self._nav: MissionItem | None = None
        self._nav_stage = ""
        self._nav_dest: NDArray[np.float64] | None = None
        self._nav_arrived_s: float | None = None
        self._nav_pass_through = False
        self._preloaded_seq = 0
        self._spline_active = False
        self._spline_left: list[NDArray[np.float64]] = []
        self._pending_spline: tuple[int, list[NDArray[np.float64]]] | None = None
        self._jump_counts: dict[int, int] = {}
        self.speed_override: dict[int, float] = {}
        self._slow_after_accel: dict[tuple[bytes, float], float] = {}  # leg -> limit once its acceleration ends
        self._paused = False

    @property
    def active(self) -> bool:
        return self.mission_state == ACTIVE

    def state_code(self) -> int:
        if not self.mission.items:
            return 1
        return self.mission_state

    def landing(self) -> bool:
        return self._host.mode is Mode.AUTO and self.active and self._nav_stage in ("land", "rtl_land")

    def init_failure(self) -> str | None:
        if not self._host.armed:
            return None
        if not self.mission.items:
            return "init failed"
        if self._host.land_complete and not self._starts_with_takeoff():
            self.text(2, "Auto: Missing Takeoff Cmd")
            return "init failed"
        return None

    def _starts_with_takeoff(self) -> bool:
        for item in self.mission.items:
            if item.command == 22:
                return True
            if item.command in NAV_COMMANDS and item.command != 93:
                return False
        return False

    def enter(self, now: float) -> None:
        f, i = self.fleet, self.index
        self.speed_override = {}  # ModeAuto::init: desired_speed_override = {0, 0, 0}, WPNAV_SPEED in force
        self._paused = False
        if not self._host.armed:
            return
        if not self._host.land_complete:  # wp_and_spline_init: the controller restarts from the vehicle itself
            f.tpos[i], f.tvel[i], f.tacc[i] = f.pos[i], f.vel[i], 0.0
        else:
            self._host.auto_armed = bool(int(self._host.param("AUTO_OPTIONS")) & 2)
            if not self._host.auto_armed:
                return  # armed on the ground: waits for MISSION_START (or pilot throttle)
        self.start_or_resume(now)

    def exit(self) -> None:
        if self.mission_state == ACTIVE:
            self._resume_seq = max(self.nav_seq, 1)
            self.mission_state = NOT_STARTED
        self.fleet.clear_next_leg(self.index)

    def start_or_resume(self, now: float) -> None:
        if not self.mission.items:
            return
        restart = int(self._host.param("MIS_RESTART")) == 1 or self.mission_state == COMPLETE
        seq = 1 if restart else min(max(self._resume_seq, 1), len(self.mission.items))
        self._jump_counts = {}
        self.mission_state = ACTIVE
        self._begin_at(seq, now)

    def _item(self, seq: int) -> MissionItem:
        return self.mission.items[seq - 1]

    def _begin_at(self, seq: int, now: float, *, after_nav: bool = False) -> None:
        """Run DO items from ``seq`` up to the first NAV item, then start that NAV item. ``after_nav``:
        they follow a NAV item that just completed (their MISSION_ITEM_REACHED replaces its, and a
        leg preloaded for another item is dropped)."""
        n = len(self.mission.items)
        while seq <= n and self._item(seq).command not in NAV_COMMANDS:
            seq = self._run_do(seq, now, merge=after_nav)
        if seq > n:
            self._finish(now)
            return
        if after_nav and self._preloaded_seq and self._preloaded_seq != seq:
            self._preloaded_seq = 0
        self._start_nav(seq, now)

    def _run_do(self, seq: int, now: float, *, merge: bool = False) -> int:
        """Execute the DO/CONDITION item ``seq``; return the seq to look at next."""
        item = self._item(seq)
        if item.command == 177:  # DO_JUMP
            target, repeat = int(item.param1), int(item.param2)
            done = self._jump_counts.get(seq, 0)
            if 1 <= target <= len(self.mission.items) and (repeat < 0 or done < repeat):
                self._jump_counts[seq] = done + 1
                return target
            return seq + 1
        self.text(6, f"Mission: {seq} {_NAMES.get(item.command, 'Cmd')}")
        if item.command == 178:
            if item.param2 > 0:
                self._host.change_speed(int(item.param1), float(item.param2), now)
        self._reached(seq, announce=False, merge=merge)
        return seq + 1

    def _reached(self, seq: int, *, announce: bool = True, merge: bool = False) -> None:
        if announce:
            self.text(6, f"Reached command #{seq}")
        if merge:  # one reached index per link: a DO item completing with its NAV item overwrites it
            for k in range(len(self.outbox) - 1, -1, -1):
                if self.outbox[k].get_type() == "MISSION_ITEM_REACHED":
                    del self.outbox[k]
                    break
        self.outbox.append(mavlink.MAVLink_mission_item_reached_message(seq))

    def _next_nav(self, seq: int) -> int | None:
        """The seq of the NAV item after ``seq`` (following DO_JUMPs, without counting them); DO items
        passed are not run."""
        n = len(self.mission.items)
        counts = dict(self._jump_counts)
        j, hops = seq + 1, 0
        while j <= n and hops < 1000:
            hops += 1
            item = self._item(j)
            if item.command in NAV_COMMANDS:
                return j
            if item.command == 177:
                target, repeat = int(item.param1), int(item.param2)
                if 1 <= target <= n and (repeat < 0 or counts.get(j, 0) < repeat):
                    counts[j] = counts.get(j, 0) + 1
                    j = target
                    continue
            j += 1
        return None

    def _loc(self, item: MissionItem) -> NDArray[np.float64]:
        """ENU destination of a positional item (lat = lon = 0: current/previous; alt = 0: previous alt)."""
        prev = self._nav_dest if self._nav_dest is not None else self.fleet.pos[self.index].copy()
        if item.x == 0 and item.y == 0:
            dest = prev.copy()
        else:
            enu = self._host.target_to_enu(item.x, item.y, item.z if item.z != 0 else 0.0, item.frame)
            dest = enu if enu is not None else prev.copy()
        if item.z == 0:
            dest[2] = prev[2]
        else:
            enu = self._host.target_to_enu(0, 0, item.z, item.frame)
            if enu is not None:
                dest[2] = enu[2]
        return dest

    def _limits_to(self, start: NDArray[np.float64], dest: NDArray[np.float64]) -> tuple[float, float, float]:
        spd, up, dn, acc, acc_z, jerk, _ = self._host.speeds()
        spd = self.speed_override.get(0, spd)
        up = self.speed_override.get(2, up)
        dn = self.speed_override.get(3, dn)
        u = dest - start
        n = float(np.linalg.norm(u))
        u = u / n if n > 1e-9 else np.zeros(3)
        return leg_limit(u, spd, up, dn), leg_limit(u, acc, acc_z, acc_z), jerk

    def _start_nav(self, seq: int, now: float) -> None:
        f, i = self.fleet, self.index
        item = self._item(seq)
        self.nav_seq = seq
        self._nav = item
        self._nav_arrived_s = None
        self._nav_pass_through = False
        self._spline_active = False
        self.text(6, f"Mission: {seq} {_NAMES.get(item.command, 'Cmd')}")
        cmd = item.command
        if cmd == 22:  # TAKEOFF: vertical climb to the item's altitude (lat/lon ignored)
            alt = self._loc(MissionItem(16, frame=item.frame, z=item.z or 1.0))[2]
            if self._host.land_complete:
                alt = max(alt, f.pos[i, 2] + 1.0)
            self._nav_stage = "takeoff"
            dest = f.pos[i].copy()
            dest[2] = alt
            self._nav_dest = dest
            if f.pos[i, 2] >= alt - 0.1 and not self._host.land_complete:
                self._nav_done(now)
                return
            self._host.start_takeoff(alt, now)
        elif cmd == 82:
            self._nav_stage = "wp"
            self._start_spline(seq, item)
        elif cmd in (16, 17, 18, 19, 31, 94):
            dest = self._loc(item)
            self._nav_stage = "wp"
            if self._preloaded_seq != seq:
                vmax, amax, jerk = self._limits_to(f.tpos[i], dest)
                f.start_leg(i, dest, vmax=vmax, amax=amax, jerk=jerk, brake_accel=self._host.speeds().acc_xy_m_s2)
            self._preloaded_seq = 0
            self._nav_dest = dest
            self._attach_next_leg(seq, item, dest)
        elif cmd == 21:  # LAND
            self._nav_dest = self._loc(item) if (item.x or item.y) else f.pos[i].copy()
            if item.x or item.y:
                dest = self._nav_dest.copy()
                dest[2] = f.tpos[i, 2]
                vmax, amax, jerk = self._limits_to(f.tpos[i], dest)
                f.start_leg(i, dest, vmax=vmax, amax=amax, jerk=jerk, brake_accel=self._host.speeds().acc_xy_m_s2)
                self._nav_stage = "land_approach"
            else:
                self._nav_stage = "land"
                self._host.land_begin(now, 0.0)
        elif cmd == 20:
            self._nav_stage = "rtl"
            self._host.rtl_begin(now)
        elif cmd == 93:  # NAV_DELAY: param1 seconds
            self._nav_stage = "delay"
            self._nav_arrived_s = now
            self._host.hold(now)
        else:  # NAV_GUIDED_ENABLE and anything else: skipped
            self.text(4, f"Skipping invalid cmd #{cmd}")
            self._nav_done(now)
            return

    def _attach_next_leg(self, seq: int, item: MissionItem, dest: NDArray[np.float64]) -> None:
        f, i = self.fleet, self.index
        nxt = self._next_nav(seq)
        if (item.command not in (16, 82) or int(item.param1) > 0 or nxt is None
                or self._item(nxt).command not in _PASS_THROUGH_NEXT
                or _alt_frame_class(self._item(nxt).frame) != _alt_frame_class(item.frame)):
            f.clear_next_leg(i)
            self._nav_pass_through = False
            return
        saved = self._nav_dest
        self._nav_dest = dest
        if self._item(nxt).command == 82:
            chords = self._spline_chords(nxt, dest, f.leg_u[i].copy())
            self._pending_spline = (nxt, chords[1:])
            nxt_dest = chords[0]
        else:
            nxt_dest = self._loc(self._item(nxt))
        self._nav_dest = saved
        vmax, amax, _ = self._limits_to(dest, nxt_dest)
        f.set_next_leg(i, nxt_dest, vmax=vmax, amax=amax, radius_m=self._host.speeds().radius_m)
        self._nav_pass_through = bool(f.has_next[i] or np.isfinite(f.pass_mark[i]))

    # ---------------------------------------------------------------- SPLINE_WAYPOINT

    def _spline_chords(self, seq: int, start: NDArray[np.float64],
                       start_dir: NDArray[np.float64] | None) -> list[NDArray[np.float64]]:
        """Points along a cubic Hermite curve from ``start`` to item ``seq``, ending exactly at it.

        The start tangent follows the direction the vehicle arrives with; the end tangent points at
        the next waypoint when the vehicle flies through (as AC_WPNav's spline does), otherwise along
        the chord. The curve is flown as short blended legs, every ~8 m.
        """
        item = self._item(seq)
        saved = self._nav_dest
        self._nav_dest = start
        dest = self._loc(item)
        chord = dest - start
        length = float(np.linalg.norm(chord))
        if length < 1e-6:
            self._nav_dest = saved
            return [dest]
        t0 = start_dir * length if start_dir is not None and np.linalg.norm(start_dir) > 0.5 else chord
        t1 = chord
        nxt = self._next_nav(seq)
        if nxt is not None and int(item.param1) == 0 and self._item(nxt).command in (16, 82):
            self._nav_dest = dest
            ahead = self._loc(self._item(nxt)) - start
            if np.linalg.norm(ahead) > 1e-6:
                t1 = ahead / np.linalg.norm(ahead) * length
        self._nav_dest = saved
        k = int(np.clip(np.ceil(length / 8.0), 2, 16))
        t = np.arange(1, k + 1, dtype=float)[:, None] / k
        h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
        pts = h00 * start + h10 * t0 + h01 * dest + h11 * t1
        pts[-1] = dest
        return list(pts)

    def _start_spline(self, seq: int, item: MissionItem) -> None:
        f, i = self.fleet, self.index
        pending = self._pending_spline
        if self._preloaded_seq == seq and pending is not None and pending[0] == seq:
            chords = list(pending[1])  # the first chord is already the current leg
        else:
            speed = float(np.linalg.norm(f.tvel[i]))
            direction = f.tvel[i] / speed if speed > 0.5 else None
            chords = self._spline_chords(seq, f.tpos[i].copy(), direction)
            vmax, amax, jerk = self._limits_to(f.tpos[i], chords[0])
            f.start_leg(i, chords[0], vmax=vmax, amax=amax, jerk=jerk, brake_accel=self._host.speeds().acc_xy_m_s2)
            chords = chords[1:]
        self._pending_spline = None
        self._preloaded_seq = 0
        self._nav_dest = chords[-1] if chords else f.leg_a[i] + f.leg_u[i] * f.leg_len[i]
        self._spline_left = chords
        self._advance_spline(seq, item)

    def _advance_spline(self, seq: int, item: MissionItem) -> None:
        """Attach the next chord; once the current leg ends at the waypoint, attach as for a WAYPOINT."""
        f, i = self.fleet, self.index
        assert self._nav_dest is not None
        end = f.leg_a[i] + f.leg_u[i] * f.leg_len[i]
        if self._spline_left:
            point = self._spline_left.pop(0)
            vmax, amax, _ = self._limits_to(end, point)
            f.set_next_leg(i, point, vmax=vmax, amax=amax, radius_m=self._host.speeds().radius_m)
            self._nav_pass_through = True
            self._spline_active = True
            if f.has_next[i] or np.isfinite(f.pass_mark[i]):
                return
            f.start_leg(i, point, vmax=vmax, amax=amax, jerk=self._host.speeds().jerk_m_s3)  # degenerate chord
            return
        self._spline_active = not np.allclose(end, self._nav_dest, atol=1e-3)
        if not self._spline_active:
            self._attach_next_leg(seq, item, self._nav_dest)
        else:
            self._nav_pass_through = True

    def run(self, now: float) -> None:
        """Check the current NAV item for completion (called every autopilot step while armed in AUTO)."""
        if not self.active or self._nav is None:
            return
        if self._slow_after_accel:
            self._speed_change_phase()
        f, i = self.fleet, self.index
        stage = self._nav_stage
        if stage == "takeoff":
            if self._host.takeoff_done():
                self._nav_done(now)
        elif stage == "wp":
            if self._spline_active:
                if f.promoted[i]:
                    f.promoted[i] = False
                    self._advance_spline(self.nav_seq, self._nav)
                return
            if self._nav_pass_through and f.promoted[i]:
                f.promoted[i] = False
                nxt = self._next_nav(self.nav_seq)
                self._preloaded_seq = nxt or 0
                self._nav_done(now)
                return
            if not self._nav_pass_through and f.leg_finished(i):
                if self._nav_arrived_s is None:
                    assert self._nav_dest is not None
                    if np.linalg.norm(f.pos[i] - self._nav_dest) > self._host.speeds().radius_m:
                        return
                    self._nav_arrived_s = now
                cmd = self._nav.command
                delay = int(self._nav.param1) if cmd in (16, 82, 19) else 0
                if cmd == 17:
                    return  # LOITER_UNLIM: forever
                if math.floor(now - self._nav_arrived_s) >= delay:
                    self._nav_done(now)
        elif stage == "land_approach":
            if f.leg_finished(i):
                self._nav_stage = "land"
                self._host.land_begin(now, 0.0)
        elif stage == "land":
            self._host.land_run(now)
        elif stage == "rtl":
            self._host.rtl_run(now)
        elif stage == "delay":
            if now - (self._nav_arrived_s or now) >= self._nav.param1:
                self._nav_done(now)

    def _nav_done(self, now: float) -> None:
        self._reached(self.nav_seq)
        self._begin_at(self.nav_seq + 1, now, after_nav=True)  # its DO items run now, then the next NAV item

    def _finish(self, now: float) -> None:
        self.mission_state = COMPLETE
        self._nav_stage = "complete"
        self.text(6, "Mission complete")  # *unverified* wording; ArduPilot logs the completion
        if self._host.armed and self._host.land_complete:
            self._host.disarm(now)
        elif self._host.armed and self.fleet.kind[self.index] != 1:
            self._host.hold(now)

    def mission_changed(self, now: float) -> None:
        if not self.mission.items:
            self.mission_state = NOT_STARTED
            self._resume_seq = 1
            return
        if self._host.mode is Mode.AUTO and self.active and self._nav_stage == "wp":
            self.text(6, "Auto mission changed, restarted command")
            self._preloaded_seq = 0
            self._begin_at(min(self.nav_seq, len(self.mission.items)), now)
        elif self.mission_state == COMPLETE:
            self.mission_state = NOT_STARTED

    def set_current(self, seq: int, now: float, *, resume: bool = False) -> bool:
        n = len(self.mission.items)
        if seq < 0 or seq > n or n == 0:
            return False
        seq = max(seq, 1)
        if self._host.mode is Mode.AUTO and self.active:
            self._preloaded_seq = 0
            self._begin_at(seq, now)
            return True
        # not running: only the resume point moves; a completed mission does not restart by itself. A DO
        # item made current runs first when the mission resumes (AP_Mission::resume), MISSION_CURRENT
        # shows the NAV item after it
        self._resume_seq = seq
        self.nav_seq = seq if self._item(seq).command in NAV_COMMANDS else (self._next_nav(seq) or seq)
        if self.mission_state == COMPLETE:
            self.mission_state = NOT_STARTED
        if resume and self._host.mode is Mode.AUTO and self._host.armed and not self._host.land_complete:
            self.mission_state = ACTIVE
            self._jump_counts = {}
            self._begin_at(seq, now)  # DO_SET_MISSION_CURRENT param2 = 1: reset and resume
        return True

    def on_mission_set_current(self, msg: Any, now: float) -> None:
        seq = int(msg.seq)
        if self.set_current(seq, now):
            self.outbox.append(mavlink.MAVLink_mission_current_message(
                seq, len(self.mission.items), self.state_code(), 1 if self._host.mode is Mode.AUTO else 0))

    def pause_continue(self, resume: bool, now: float) -> bool:
        f, i = self.fleet, self.index
        if not resume:
            if self._host.mode is Mode.AUTO and self._nav_stage != "wp":
                return False
            self._paused = True
            self._host.hold(now)
            return True
        if not self._paused:
            return True
        self._paused = False
        if self._host.mode is Mode.AUTO and self._nav_dest is not None:
            vmax, amax, jerk = self._limits_to(f.tpos[i], self._nav_dest)
            f.start_leg(i, self._nav_dest, vmax=vmax, amax=amax, jerk=jerk, brake_accel=self._host.speeds().acc_xy_m_s2)
            self._attach_next_leg(self.nav_seq, self._nav, self._nav_dest)  # type: ignore[arg-type]
        return True

    @property
    def nav_stage(self) -> str:
        return self._nav_stage

    def override_speed(self, axis: int, speed_m_s: float) -> None:
        """DO_CHANGE_SPEED in AUTO (axis 0 horizontal, 2 climb, 3 descent): kept until AUTO is entered
        again, pushed into the legs at once (§4)."""
        self.speed_override[axis] = speed_m_s
        if axis == 0 and speed_m_s < 0.1:
            return  # accepted but not applied to the legs (§4 clamps)
        self.retarget_current_leg(axis)

    def retarget_current_leg(self, axis: int) -> None:
        """Push the new maximum into the current and next legs, unless braking into a stop (§4)."""
        f, i = self.fleet, self.index
        if f.kind[i] != 1 or self._nav_stage not in ("wp", "land_approach", "rtl"):
            return
        u = f.leg_u[i]
        spd, up, dn, acc, acc_z, jerk, _ = self._host.speeds()
        returning = self._nav_stage == "rtl" or self._host.mode is Mode.RTL
        xy = self._host.rtl_speed if returning else self.speed_override.get(0, spd)
        vmax = leg_limit(u, xy, self.speed_override.get(2, up), self.speed_override.get(3, dn))
        stopping = not f.has_next[i]
        tc = self._host.param("ATC_INPUT_TC")
        if not (stopping and f.braking(i)):
            later = None
            if f.s[i] > 0 or f.v[i] > 0:
                vmax, later = _lowered_limit(f.leg_len[i], f.s[i], f.v[i], f.a[i], f.vmax[i], vmax, f.amax[i],
                                             f.jerk[i], tc)
            f.vmax[i] = vmax
            key = self._leg_key()
            self._slow_after_accel.pop(key, None)
            if later is not None:
                self._slow_after_accel[key] = later
        if f.has_next[i]:
            vmax2 = leg_limit(f.nxt_u[i], xy, self.speed_override.get(2, up), self.speed_override.get(3, dn))
            later = None
            if f.blending[i] and (f.s2[i] > 0 or f.v2[i] > 0):
                vmax2, later = _lowered_limit(f.nxt_len[i], f.s2[i], f.v2[i], f.a2[i], f.vmax2[i], vmax2,
                                              f.amax2[i], f.jerk[i], tc)
            f.vmax2[i] = vmax2
            key = self._leg_key(after=True)  # what the next leg is called once it is the current one
            self._slow_after_accel.pop(key, None)
            if later is not None:
                self._slow_after_accel[key] = later

    def _leg_key(self, *, after: bool = False) -> tuple[bytes, float]:
        """The current leg (``after``: the next one, as it will be once promoted): its start and length."""
        f, i = self.fleet, self.index
        if after:
            return (f.leg_a[i] + f.leg_u[i] * f.leg_len[i]).tobytes(), float(f.nxt_len[i])
        return f.leg_a[i].tobytes(), float(f.leg_len[i])

    def _speed_change_phase(self) -> None:
        """A lower speed that waited for the end of the current leg's acceleration (SCurve's speed change)."""
        f, i = self.fleet, self.index
        pending, now_key = self._slow_after_accel, self._leg_key()
        vmax = pending.get(now_key)
        if vmax is not None and f.kind[i] == 1 and (f.a[i] <= 1e-3 or f.v[i] >= f.vmax[i] - 0.01):
            f.vmax[i] = min(f.vmax[i], vmax)  # the acceleration has ended
            del pending[now_key]
        nxt = self._leg_key(after=True) if f.has_next[i] else None
        for key in [k for k in pending if k not in (now_key, nxt)]:
            del pending[key]  # the leg it was meant for is over

    def wpnav_changed(self, name: str, now: float) -> None:
        """A live WPNAV_* change: SPEED applies when no override is active; SPEED_UP/DN always."""
        if name == "WPNAV_SPEED" and 0 in self.speed_override:
            return
        if self._host.mode is Mode.AUTO and self.active:
            self.retarget_current_leg(0)
