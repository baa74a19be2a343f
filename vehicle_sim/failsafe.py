"""Failsafes of the simulated copter: GCS heartbeat loss and battery, decided as ArduCopter's events.cpp does.

The geofence (FENCE_ENABLE) has the max-altitude and home-circle fences of AC_Fence (no polygons):
"<names> breached" at NOTICE, FENCE_ACTION as Copter::fence_check, LAND beyond 100 m outside.
Texts are "<Type> Failsafe[ - action]" at WARNING; a landed vehicle is disarmed; FS_OPTIONS bits
3 (continue landing), 1 (continue AUTO) and 4 (continue in pilot-flown modes: STABILIZE, ALT_HOLD,
LOITER, POSHOLD) are honoured; SmartRTL and DO_LAND_START are not simulated and fall back to RTL/LAND.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from vehicle_sim.modes import Mode
from vehicle_sim.params import StepParams
from vehicle_sim.schedule import next_due

__all__ = ["Battery", "FailsafeHost", "Failsafes", "fence_names"]

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE = 2, 4, 5
_FENCE_NAMES = ("Max Alt", "Circle", "Polygon", "Min Alt")
_FENCE_GIVE_UP_M = 100.0  # AC_FENCE_GIVE_UP_DISTANCE: further outside than this, just land


_GCS_PERIOD_S = 1.0 / 3.0
_BATTERY_PERIOD_S = 0.1


def fence_names(breaches: int) -> str:
    """AC_Fence::get_fence_names: "Max Alt fence", "Max Alt and Circle fences"."""
    names = [name for bit, name in enumerate(_FENCE_NAMES) if breaches & (1 << bit)]
    if len(names) <= 1:
        text = "".join(names)
    else:
        text = ", ".join(names[:-1]) + " and " + names[-1]
    return text + (" fences" if len(names) > 1 else " fence")


class FailsafeHost(Protocol):
    """What the failsafes read of their vehicle and the actions they take on it."""

    mode: Mode
    armed: bool
    land_complete: bool
    auto_armed: bool
    home_enu: NDArray[np.float64]

    @property
    def position_enu(self) -> NDArray[np.float64]: ...

    @property
    def rel_alt_m(self) -> float: ...

    def text(self, severity: int, text: str) -> None: ...

    def set_mode(self, number: int, now: float) -> bool: ...

    def disarm(self, now: float) -> None: ...

    def landing(self) -> bool: ...

    def pause_landing(self, until_s: float) -> None: ...


class Battery:
    """A 3S pack drained by the current the vehicle draws: 15 A flying, 1.5 A armed, 0.5 A idle."""

    def __init__(self) -> None:
        self.consumed_mah = 0.0
        self.voltage_v = 12.6
        self.current_a = 0.5
        self._last_s: float | None = None

    def set_load(self, *, armed: bool, flying: bool) -> None:
        self.current_a = 15.0 if flying else (1.5 if armed else 0.5)

    def drain(self, now: float, capacity_mah: float, *, armed: bool, flying: bool) -> None:
        dt = 0.0 if self._last_s is None else now - self._last_s
        self._last_s = now
        self.set_load(armed=armed, flying=flying)
        self.consumed_mah += self.current_a * dt / 3.6
        frac = min(self.consumed_mah / max(capacity_mah, 1.0), 1.2)
        self.voltage_v = 12.6 - 2.4 * frac - 0.01 * self.current_a

    def remaining_pct(self, capacity_mah: float) -> int:
        return int(max(0.0, min(100.0, 100.0 * (1.0 - self.consumed_mah / max(capacity_mah, 1.0)))))


class Failsafes:
    """The GCS, battery and fence failsafes of one vehicle, checked every autopilot step by :meth:`check`."""

    # FailsafeAction per FS_GCS_ENABLE and per BATT_FS_*_ACT value [ArduCopter/events.cpp]
    _GCS_ACTIONS = {1: "RTL", 2: "RTL", 3: "SMARTRTL", 4: "SMARTRTL_LAND", 5: "LAND", 6: "AUTO_DO_LAND_START",
                    7: "BRAKE_LAND"}
    _BATT_ACTIONS = {1: "LAND", 2: "RTL", 3: "SMARTRTL", 4: "SMARTRTL_LAND", 5: "TERMINATE",
                     6: "AUTO_DO_LAND_START", 7: "BRAKE_LAND"}
    _PILOT_MODES = frozenset({Mode.STABILIZE, Mode.ALT_HOLD, Mode.LOITER, Mode.POSHOLD})

    def __init__(self, host: FailsafeHost) -> None:
        self._host = host
        self.gcs_active = False
        self.battery_active = False
        self.battery = Battery()
        self.fence_breaches = 0  # the fence bits breached at the last check
        self._gcs_last_s: float | None = None
        self._low_since_s: float | None = None
        self._due_s = [0.0, 0.0]  # when the GCS and the battery checks run next

    @property
    def active(self) -> bool:
        return self.gcs_active or self.battery_active

    def heard_gcs(self, now: float) -> None:
        """A HEARTBEAT (or RC override) from SYSID_MYGCS arrived."""
        self._gcs_last_s = now

    def check(self, now: float, sp: StepParams) -> None:
        """One autopilot step. Each check runs at ArduCopter's scheduler rate [ArduCopter/Copter.cpp]:
        the GCS failsafe in three_hz_loop (3 Hz), the battery's reading and failsafe in
        update_batt_compass (10 Hz), the fence in fence_check (25 Hz: every simulated step)."""
        due = self._due_s
        if now >= due[0]:
            due[0] = next_due(due[0], now, _GCS_PERIOD_S)
            if self._gcs_last_s is not None and sp.fs_gcs_enable != 0:  # else off, or no GCS heard yet
                self._gcs(now, sp)
        if now >= due[1]:
            due[1] = next_due(due[1], now, _BATTERY_PERIOD_S)
            self._battery(now, sp)
        if sp.fence_enable == 1:
            self._fence(now, sp)
        else:
            self.fence_breaches = 0

    def _announce(self, kind: str, action: str | None = None) -> None:
        self._host.text(SEV_WARNING, f"{kind} Failsafe - {action}" if action else f"{kind} Failsafe")

    def _should_disarm(self) -> bool:
        h = self._host
        if h.mode is Mode.AUTO:
            return not h.auto_armed and h.land_complete
        return h.land_complete

    def _do_action(self, action: str | None, now: float) -> None:
        """do_failsafe_action: SmartRTL and DO_LAND_START are not simulated and fall back to RTL/LAND."""
        h = self._host
        if action in ("RTL", "SMARTRTL", "AUTO_DO_LAND_START"):
            if not h.set_mode(Mode.RTL, now):
                self._land_with_pause(now)
        elif action in ("LAND", "SMARTRTL_LAND"):
            self._land_with_pause(now)
        elif action == "BRAKE_LAND":
            if not h.set_mode(Mode.BRAKE, now):
                self._land_with_pause(now)
        elif action == "TERMINATE":
            h.disarm(now)

    def _land_with_pause(self, now: float) -> None:
        if self._host.set_mode(Mode.LAND, now):
            self._host.pause_landing(now + 4.0)  # LAND_WITH_DELAY_MS

    def _gcs(self, now: float, sp: StepParams) -> None:
        """failsafe_gcs_check / failsafe_gcs_on_event: only HEARTBEATs from SYSID_MYGCS count."""
        h = self._host
        enabled = sp.fs_gcs_enable
        assert self._gcs_last_s is not None and enabled != 0  # check() calls this only then
        lost = now - self._gcs_last_s > sp.fs_gcs_timeout_s
        if not lost:
            if self.gcs_active:
                self.gcs_active = False
                h.text(SEV_WARNING, "GCS Failsafe Cleared")
            return
        if self.gcs_active:
            return
        self.gcs_active = True
        options = sp.fs_options
        action: str | None = self._GCS_ACTIONS.get(enabled, "RTL")
        if not h.armed:
            action = None
            self._announce("GCS")
        elif self._should_disarm():
            h.disarm(now)
            action = None
            self._announce("GCS", "Disarming")
        elif h.landing() and self.battery_active:
            action = "LAND"
            self._announce("GCS + Battery", "Continuing Landing")
        elif h.landing() and options & 8:
            action = "LAND"
            self._announce("GCS", "Continuing Landing")
        elif h.mode is Mode.AUTO and options & 2:
            action = None
            self._announce("GCS", "Continuing Auto Mode")
        elif options & 16 and h.mode in self._PILOT_MODES:
            action = None
            self._announce("GCS", "Continuing Pilot Control")
        else:
            self._announce("GCS")
        if action == "LAND" and h.landing():
            return  # already landing: carry on
        self._do_action(action, now)

    def _battery(self, now: float, sp: StepParams) -> None:
        h, b = self._host, self.battery
        b.drain(now, sp.batt_capacity_mah, armed=h.armed, flying=h.armed and not h.land_complete)
        low_v = sp.batt_low_volt
        low = (low_v > 0 and b.voltage_v < low_v) or (
            0 < sp.batt_low_mah and b.consumed_mah > sp.batt_capacity_mah - sp.batt_low_mah
        )
        if not low:
            self._low_since_s = None
            return
        if self._low_since_s is None:
            self._low_since_s = now
        if self.battery_active or now - self._low_since_s < sp.batt_low_timer_s:
            return
        self.battery_active = True
        h.text(SEV_CRITICAL, f"Battery 1 is low {b.voltage_v:.2f}V used {b.consumed_mah:.0f} mAh")
        action = self._BATT_ACTIONS.get(sp.batt_fs_low_act)
        if not h.armed:
            return
        if self._should_disarm():
            h.disarm(now)
            self._announce("Battery", "Disarming")
            return
        if h.landing() and sp.fs_options & 8 and action is not None:
            self._announce("Battery", "Continuing Landing")
            return
        self._announce("Battery")
        self._do_action(action, now)

    def _fence(self, now: float, sp: StepParams) -> None:
        """Copter::fence_check with the max-altitude (bit 0) and circle (bit 1) fences."""
        h = self._host
        types = sp.fence_type
        pos = h.position_enu
        alt_over = h.rel_alt_m - sp.fence_alt_max_m
        radius_over = float(np.hypot(*(pos[:2] - h.home_enu[:2]))) - sp.fence_radius_m
        breaches = (1 if types & 1 and alt_over > 0 else 0) | (2 if types & 2 and radius_over > 0 else 0)
        previous = self.fence_breaches
        self.fence_breaches = breaches
        if previous and not breaches:
            if not h.land_complete:
                h.text(SEV_NOTICE, "Fence breach cleared")
            return
        new = breaches & ~previous
        if not new or not h.armed:
            return
        if not h.land_complete:
            h.text(SEV_NOTICE, f"{fence_names(new)} breached")
        action = sp.fence_action
        if action == 0:
            return
        if self._should_disarm() and not new & 1:
            h.disarm(now)
        elif max(alt_over if new & 1 else 0.0, radius_over if new & 2 else 0.0) > _FENCE_GIVE_UP_M:
            h.set_mode(Mode.LAND, now)
        elif action in (2, 5):
            h.set_mode(Mode.LAND, now)
        elif action == 4:
            if not h.set_mode(Mode.BRAKE, now):
                h.set_mode(Mode.LAND, now)
        elif not h.set_mode(Mode.RTL, now):
            h.set_mode(Mode.LAND, now)
