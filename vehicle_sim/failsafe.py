"""Failsafes of the simulated copter: GCS heartbeat loss and battery, decided as ArduCopter's events.cpp does.

The geofence (FENCE_ENABLE) has the max-altitude and home-circle fences of AC_Fence (no polygons):
"<names> breached" at NOTICE, FENCE_ACTION as Copter::fence_check, LAND beyond 100 m outside.
Texts are "<Type> Failsafe[ - action]" at WARNING; a landed vehicle is disarmed; FS_OPTIONS bits
3 (continue landing), 1 (continue AUTO) and 4 (continue in pilot-flown modes: STABILIZE, ALT_HOLD,
LOITER, POSHOLD) are honoured; SmartRTL and DO_LAND_START are not simulated and fall back to RTL/LAND.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from vehicle_sim.modes import Mode

if TYPE_CHECKING:
    from vehicle_sim.autopilot import StepParams, Vehicle

__all__ = ["FailsafeMixin", "fence_names"]

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE = 2, 4, 5
_FENCE_NAMES = ("Max Alt", "Circle", "Polygon", "Min Alt")
_FENCE_GIVE_UP_M = 100.0  # AC_FENCE_GIVE_UP_DISTANCE: further outside than this, just land


def fence_names(breaches: int) -> str:
    """AC_Fence::get_fence_names: "Max Alt fence", "Max Alt and Circle fences"."""
    names = [name for bit, name in enumerate(_FENCE_NAMES) if breaches & (1 << bit)]
    if len(names) <= 1:
        text = "".join(names)
    else:
        text = ", ".join(names[:-1]) + " and " + names[-1]
    return text + (" fences" if len(names) > 1 else " fence")


class FailsafeMixin:
    """The failsafe part of :class:`~vehicle_sim.autopilot.Vehicle`."""


    # FailsafeAction per FS_GCS_ENABLE and per BATT_FS_*_ACT value [ArduCopter/events.cpp]
    _GCS_ACTIONS = {1: "RTL", 2: "RTL", 3: "SMARTRTL", 4: "SMARTRTL_LAND", 5: "LAND", 6: "AUTO_DO_LAND_START",
                    7: "BRAKE_LAND"}
    _BATT_ACTIONS = {1: "LAND", 2: "RTL", 3: "SMARTRTL", 4: "SMARTRTL_LAND", 5: "TERMINATE",
                     6: "AUTO_DO_LAND_START", 7: "BRAKE_LAND"}
    _PILOT_MODES = frozenset({Mode.STABILIZE, Mode.ALT_HOLD, Mode.LOITER, Mode.POSHOLD})

    def _announce_failsafe(self: Vehicle, kind: str, action: str | None = None) -> None:
        self.text(SEV_WARNING, f"{kind} Failsafe - {action}" if action else f"{kind} Failsafe")

    def _should_disarm_on_failsafe(self: Vehicle) -> bool:
        if self.mode is Mode.AUTO:
            return not self.auto_armed and self.land_complete
        return self.land_complete

    def _do_failsafe_action(self: Vehicle, action: str | None, now: float) -> None:
        """do_failsafe_action: SmartRTL and DO_LAND_START are not simulated and fall back to RTL/LAND."""
        if action in ("RTL", "SMARTRTL", "AUTO_DO_LAND_START"):
            if not self.set_mode(Mode.RTL, now):
                self._land_with_pause(now)
        elif action in ("LAND", "SMARTRTL_LAND"):
            self._land_with_pause(now)
        elif action == "BRAKE_LAND":
            if not self.set_mode(Mode.BRAKE, now):
                self._land_with_pause(now)
        elif action == "TERMINATE":
            self.disarm(now)

    def _land_with_pause(self: Vehicle, now: float) -> None:
        if self.set_mode(Mode.LAND, now):
            self._land_after_s = now + 4.0  # LAND_WITH_DELAY_MS

    def _failsafe_gcs(self: Vehicle, now: float, sp: StepParams) -> None:
        """failsafe_gcs_check / failsafe_gcs_on_event: only HEARTBEATs from SYSID_MYGCS count."""
        enabled = sp.fs_gcs_enable
        if self._gcs_last_s is None or enabled == 0:
            return
        lost = now - self._gcs_last_s > sp.fs_gcs_timeout_s
        if not lost:
            if self.failsafe_gcs:
                self.failsafe_gcs = False
                self.text(SEV_WARNING, "GCS Failsafe Cleared")
            return
        if self.failsafe_gcs:
            return
        self.failsafe_gcs = True
        options = sp.fs_options
        action: str | None = self._GCS_ACTIONS.get(enabled, "RTL")
        if not self.armed:
            action = None
            self._announce_failsafe("GCS")
        elif self._should_disarm_on_failsafe():
            self.disarm(now)
            action = None
            self._announce_failsafe("GCS", "Disarming")
        elif self._landing() and self.failsafe_battery:
            action = "LAND"
            self._announce_failsafe("GCS + Battery", "Continuing Landing")
        elif self._landing() and options & 8:
            action = "LAND"
            self._announce_failsafe("GCS", "Continuing Landing")
        elif self.mode is Mode.AUTO and options & 2:
            action = None
            self._announce_failsafe("GCS", "Continuing Auto Mode")
        elif options & 16 and self.mode in self._PILOT_MODES:
            action = None
            self._announce_failsafe("GCS", "Continuing Pilot Control")
        else:
            self._announce_failsafe("GCS")
        if action == "LAND" and self._landing():
            return  # already landing: carry on
        self._do_failsafe_action(action, now)

    def _battery(self: Vehicle, now: float, sp: StepParams) -> None:
        dt = 0.0 if self._batt_last_s is None else now - self._batt_last_s
        self._batt_last_s = now
        flying = self.armed and not self.land_complete
        self.battery_current_a = 15.0 if flying else (1.5 if self.armed else 0.5)
        self.battery_consumed_mah += self.battery_current_a * dt / 3.6
        frac = min(self.battery_consumed_mah / max(sp.batt_capacity_mah, 1.0), 1.2)
        self.battery_voltage_v = 12.6 - 2.4 * frac - 0.01 * self.battery_current_a
        low_v = sp.batt_low_volt
        low = (low_v > 0 and self.battery_voltage_v < low_v) or (
            0 < sp.batt_low_mah and self.battery_consumed_mah > sp.batt_capacity_mah - sp.batt_low_mah
        )
        if not low:
            self._low_since_s = None
            return
        if self._low_since_s is None:
            self._low_since_s = now
        if self.failsafe_battery or now - self._low_since_s < sp.batt_low_timer_s:
            return
        self.failsafe_battery = True
        self.text(SEV_CRITICAL, f"Battery 1 is low {self.battery_voltage_v:.2f}V used "
                                f"{self.battery_consumed_mah:.0f} mAh")
        action = self._BATT_ACTIONS.get(int(self._p("BATT_FS_LOW_ACT")))
        if not self.armed:
            return
        if self._should_disarm_on_failsafe():
            self.disarm(now)
            self._announce_failsafe("Battery", "Disarming")
            return
        if self._landing() and sp.fs_options & 8 and action is not None:
            self._announce_failsafe("Battery", "Continuing Landing")
            return
        self._announce_failsafe("Battery")
        self._do_failsafe_action(action, now)


    def _fence_check(self: Vehicle, now: float, sp: StepParams) -> None:
        """Copter::fence_check with the max-altitude (bit 0) and circle (bit 1) fences."""
        if sp.fence_enable != 1:
            self._fence_breaches = 0
            return
        types = sp.fence_type
        pos = self.fleet.pos[self.index]
        alt_over = self.rel_alt_m - sp.fence_alt_max_m
        radius_over = float(np.hypot(*(pos[:2] - self.home_enu[:2]))) - sp.fence_radius_m
        breaches = (1 if types & 1 and alt_over > 0 else 0) | (2 if types & 2 and radius_over > 0 else 0)
        previous = self._fence_breaches
        self._fence_breaches = breaches
        if previous and not breaches:
            if not self.land_complete:
                self.text(SEV_NOTICE, "Fence breach cleared")
            return
        new = breaches & ~previous
        if not new or not self.armed:
            return
        if not self.land_complete:
            self.text(SEV_NOTICE, f"{fence_names(new)} breached")
        action = sp.fence_action
        if action == 0:
            return
        if self._should_disarm_on_failsafe() and not new & 1:
            self.disarm(now)
        elif max(alt_over if new & 1 else 0.0, radius_over if new & 2 else 0.0) > _FENCE_GIVE_UP_M:
            self.set_mode(Mode.LAND, now)
        elif action in (2, 5):
            self.set_mode(Mode.LAND, now)
        elif action == 4:
            if not self.set_mode(Mode.BRAKE, now):
                self.set_mode(Mode.LAND, now)
        elif not self.set_mode(Mode.RTL, now):
            self.set_mode(Mode.LAND, now)
