"""ArduPilot's waypoint-navigation parameters in either naming, decoded once, and read without I/O.

Two namings (docs/ardupilot.md section 9): the classic one (WPNAV_SPEED cm/s, WPNAV_ACCEL cm/s²,
WPNAV_JERK m/s³, WPNAV_RADIUS cm, up to V4.7) and the 2026 one (WP_SPD m/s, WP_ACC m/s², WP_JERK
m/s³, WP_RADIUS_M m, V4.8 on). A vehicle's naming is told by its answers: PARAM_VALUE for a name it
has, PARAM_ERROR (MAV_PARAM_ERROR_DOES_NOT_EXIST) for one it has not, as ArduPilot's
``GCS_MAVLINK::param_io_timer`` answers a PARAM_REQUEST_READ (libraries/GCS_MAVLink/GCS_Param.cpp).

- :class:`VehicleParams` is the one decoder: parameters by either naming → the SI
  :class:`~mission.vehicle.VehicleLimits`, with ArduPilot's floors and defaults
  (``AC_WPNav::wp_and_spline_init``: speed at least 10 cm/s, radius at least 5 cm, a non-positive
  acceleration is the 250 cm/s² default, a non-positive jerk is the acceleration), and the naming,
  so that messages name each parameter as the vehicle does (:meth:`VehicleParams.describe`).
- :func:`translate` turns a parameter named and valued in either scheme into the vehicle's
  (``WPNAV_ACCEL=500`` is ``WP_ACC=5`` on 2026 firmware).
- :class:`ParamExchange` is the sans-I/O read (or write): every name still unanswered is asked
  again every ``resend_s`` until the deadline, so a read survives heavy loss; a PARAM_ERROR settles
  that name at once (never a wait); a quantity asked by several names (one per naming) is done
  with the first PARAM_VALUE for any of them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from mission.vehicle import VehicleLimits
from utm_gcs.protocol.codec import mavlink
from utm_gcs.protocol.errors import ParamError, ParamRefused, ParamTimeout, ParamUnknown
from utm_gcs.protocol.plan_mission import WaypointNav

__all__ = ["CLASSIC", "NAMINGS", "NEW_2026", "ParamExchange", "VehicleParams", "limit_names", "naming_of",
           "translate"]

CLASSIC, NEW_2026 = "classic", "2026"
NAMINGS = (CLASSIC, NEW_2026)

# classic name -> (2026 name, classic value per 2026 value): the renames of ArduPilot master 2026
RENAMES: dict[str, tuple[str, float]] = {
    "WPNAV_SPEED": ("WP_SPD", 100.0), "WPNAV_SPEED_UP": ("WP_SPD_UP", 100.0),
    "WPNAV_SPEED_DN": ("WP_SPD_DN", 100.0), "WPNAV_ACCEL": ("WP_ACC", 100.0),
    "WPNAV_ACCEL_Z": ("WP_ACC_Z", 100.0), "WPNAV_ACCEL_C": ("WP_ACC_CNR", 100.0),
    "WPNAV_RADIUS": ("WP_RADIUS_M", 100.0), "WPNAV_JERK": ("WP_JERK", 1.0),
    "LAND_SPEED": ("LAND_SPD_MS", 100.0), "RTL_ALT": ("RTL_ALT_M", 100.0), "ANGLE_MAX": ("ATC_ANGLE_MAX", 100.0),
}
_CLASSIC_OF = {new: (old, scale) for old, (new, scale) in RENAMES.items()}


@dataclass(frozen=True)
class _Limit:
    field: str          # of VehicleLimits
    classic: str        # parameter name, classic naming
    classic_unit: str
    si_unit: str


_LIMITS = (
    _Limit("speed_m_s", "WPNAV_SPEED", "cm/s", "m/s"),
    _Limit("accel_m_s2", "WPNAV_ACCEL", "cm/s²", "m/s²"),
    _Limit("jerk_m_s3", "WPNAV_JERK", "m/s³", "m/s³"),
    _Limit("radius_m", "WPNAV_RADIUS", "cm", "m"),
)
_SPEED_FLOOR_M_S, _RADIUS_FLOOR_M = 0.10, 0.05  # AC_WPNav: WPNAV_WP_SPEED_MIN 10 cm/s, WPNAV_WP_RADIUS_MIN 5 cm


def _name(classic: str, naming: str) -> str:
    return RENAMES[classic][0] if naming == NEW_2026 and classic in RENAMES else classic


def limit_names(naming: str) -> tuple[str, ...]:
    """The speed, acceleration, jerk and radius parameters in ``naming``.

    >>> limit_names("2026")
    ('WP_SPD', 'WP_ACC', 'WP_JERK', 'WP_RADIUS_M')
    """
    _check_naming(naming)
    return tuple(_name(lim.classic, naming) for lim in _LIMITS)


def naming_of(name: str) -> str | None:
    """The naming a renamed parameter belongs to (None for one both namings share, e.g. FS_GCS_ENABLE).

    >>> naming_of("WP_ACC"), naming_of("WPNAV_ACCEL"), naming_of("FS_GCS_ENABLE")
    ('2026', 'classic', None)
    """
    return NEW_2026 if name in _CLASSIC_OF else CLASSIC if name in RENAMES else None


def translate(name: str, value: float, naming: str) -> tuple[str, float]:
    """``name = value`` (in either naming, in that naming's units) as the vehicle of ``naming`` has it.

    >>> translate("WPNAV_ACCEL", 500.0, "2026"), translate("WP_SPD", 4.0, "classic")
    (('WP_ACC', 5.0), ('WPNAV_SPEED', 400.0))
    >>> translate("WPNAV_ACCEL", 500.0, "classic"), translate("FS_GCS_ENABLE", 1.0, "2026")
    (('WPNAV_ACCEL', 500.0), ('FS_GCS_ENABLE', 1.0))
    """
    _check_naming(naming)
    if naming == NEW_2026 and name in RENAMES:
        new, scale = RENAMES[name]
        return new, value / scale
    if naming == CLASSIC and name in _CLASSIC_OF:
        old, scale = _CLASSIC_OF[name]
        return old, value * scale
    return name, value


def _check_naming(naming: str) -> None:
    if naming not in NAMINGS:
        raise ValueError(f"naming must be one of {NAMINGS}, got {naming!r}")


@dataclass(frozen=True)
class VehicleParams:
    """A vehicle's limits as it reported them, and the naming it reported them in.

    Examples
    --------
    >>> VehicleParams.decode({"WPNAV_SPEED": 500.0, "WPNAV_ACCEL": 100.0, "WPNAV_RADIUS": 200.0}).limits
    VehicleLimits(speed_m_s=5.0, accel_m_s2=1.0, jerk_m_s3=1.0, radius_m=2.0)
    >>> p = VehicleParams.decode({"WP_SPD": 7.5, "WP_ACC": 1.0, "WP_JERK": 0.0, "WP_RADIUS_M": 1.0})
    >>> p.naming, p.limits.jerk_m_s3, p.describe()
    ('2026', 1.0, 'WP_SPD 7.5 m/s, WP_ACC 1 m/s²')
    """

    limits: VehicleLimits
    naming: str = CLASSIC

    def __post_init__(self) -> None:
        _check_naming(self.naming)

    @classmethod
    def decode(cls, params: Mapping[str, float]) -> VehicleParams:
        """The limits from parameters by either naming (the 2026 names win if both are present),
        with ArduPilot's floors and defaults (module notes); a missing one takes its default.

        Raises
        ------
        ParamError
            A value that is not a finite number.
        """
        naming = NEW_2026 if any(_name(lim.classic, NEW_2026) in params for lim in _LIMITS) else CLASSIC
        si: dict[str, float] = {}
        for lim in _LIMITS:
            name = _name(lim.classic, naming)
            if name not in params:
                continue
            raw = params[name]
            if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
                raise ParamError(f"{name} must be a finite number, got {raw!r}", names=(name,))
            si[lim.field] = translate(lim.classic, float(raw), NEW_2026)[1] if naming == CLASSIC else float(raw)
        default = VehicleLimits()
        speed = max(si.get("speed_m_s", default.speed_m_s), _SPEED_FLOOR_M_S)
        accel = si.get("accel_m_s2", default.accel_m_s2)
        accel = accel if accel > 0 else default.accel_m_s2
        jerk = si.get("jerk_m_s3", default.jerk_m_s3)
        radius = max(si.get("radius_m", default.radius_m), _RADIUS_FLOOR_M)
        return cls(VehicleLimits(speed, accel, jerk if jerk > 0 else accel, radius), naming)

    @property
    def nav(self) -> WaypointNav:
        """The waypoint speed and radius an AUTO mission is built for."""
        return WaypointNav(self.limits.speed_m_s, self.limits.radius_m, speed_said=self.describe(("speed_m_s",)))

    def name(self, classic: str) -> str:
        """A parameter's name in this vehicle's naming (``"WPNAV_SPEED"`` is ``"WP_SPD"`` on 2026)."""
        return _name(classic, self.naming)

    def describe(self, fields: Sequence[str] = ("speed_m_s", "accel_m_s2")) -> str:
        """The limits ``fields`` as this vehicle names them, in its units: ``WPNAV_SPEED 500 cm/s, ...``."""
        parts = []
        for lim in _LIMITS:
            if lim.field in fields:
                si = getattr(self.limits, lim.field)
                value = si if self.naming == NEW_2026 else translate(_name(lim.classic, NEW_2026), si, CLASSIC)[1]
                unit = lim.si_unit if self.naming == NEW_2026 else lim.classic_unit
                parts.append(f"{self.name(lim.classic)} {value:g} {unit}")
        return ", ".join(parts)


class ParamExchange:
    """Read parameters (PARAM_REQUEST_READ) or write one (PARAM_SET), with resends and a deadline.

    Parameters
    ----------
    target_system, target_component : int
    groups : sequence of sequences of str
        What to read: each group is one quantity by its alternative names (e.g.
        ``("WPNAV_SPEED", "WP_SPD")``); the first PARAM_VALUE for any name of a group answers it, a
        PARAM_ERROR removes that name from the group, and a group whose every name got PARAM_ERROR
        is *unknown* (:attr:`unknown`).
    set_value : float, optional
        Write instead: one group of one name, sent as PARAM_SET with this value; the PARAM_VALUE of
        that name answers it, a PARAM_ERROR ends it with :class:`ParamUnknown` or :class:`ParamRefused`.
    resend_s, deadline_s : float
        Ask again after ``resend_s`` without an answer; give up ``deadline_s`` after the start with
        :class:`ParamTimeout` naming what is still unanswered.
    required : bool
        Reading: a group that is unknown fails the exchange (:class:`ParamUnknown`) instead of being
        reported in :attr:`unknown`.

    Attributes
    ----------
    values : dict
        Name (as the vehicle answered it) → value.
    unknown : list of tuple of str
        Groups the vehicle has none of.
    """

    def __init__(self, target_system: int, target_component: int, groups: Sequence[Sequence[str]], *,
                 set_value: float | None = None, resend_s: float = 0.5, deadline_s: float = 10.0,
                 required: bool = False) -> None:
        if not groups or any(not g for g in groups):
            raise ValueError("groups must name at least one parameter each")
        if set_value is not None and (len(groups) != 1 or len(groups[0]) != 1):
            raise ValueError("a write names exactly one parameter")
        if not (resend_s > 0 and deadline_s > 0):
            raise ValueError("resend_s and deadline_s must be positive")
        self.target = (int(target_system), int(target_component))
        self.groups = [tuple(str(n) for n in g) for g in groups]
        self.set_value = None if set_value is None else float(set_value)
        self.resend_s, self.deadline_s, self.required = float(resend_s), float(deadline_s), bool(required)
        self.values: dict[str, float] = {}
        self.unknown: list[tuple[str, ...]] = []
        self.error: ParamError | None = None
        self.requests = 0
        self._open = [list(g) for g in self.groups]  # per group: names still asked (empty when settled)
        self._done = [False] * len(self.groups)
        self._out: list[Any] = []
        self._next: float | None = None
        self._end: float | None = None
        self._started = False

    # -- driving (the same interface as CommandSender) -------------------------------------------
    def start(self, now: float) -> None:
        if self._started:
            raise ParamError("ParamExchange.start() called twice")
        self._started = True
        self._end = now + self.deadline_s
        self._send(now)

    def pop_outgoing(self) -> list[Any]:
        out, self._out = self._out, []
        return out

    @property
    def finished(self) -> bool:
        return self.error is not None or all(self._done)

    def next_deadline(self) -> float | None:
        if self.finished or self._next is None or self._end is None:
            return None
        return min(self._next, self._end)

    def receive(self, msg: Any, now: float) -> None:
        if self.finished or msg.get_srcSystem() != self.target[0]:
            return
        kind = msg.get_type()
        if kind not in ("PARAM_VALUE", "PARAM_ERROR"):
            return
        name = str(msg.param_id)
        for k, names in enumerate(self._open):
            if self._done[k] or name not in names:
                continue
            if kind == "PARAM_VALUE":
                self.values[name] = float(msg.param_value)
                self._settle(k)
            else:
                self._on_error(k, name, int(msg.error))

    def handle_timeout(self, now: float) -> None:
        if self.finished or self._end is None:
            return
        if now >= self._end:
            waiting = [n for k, names in enumerate(self._open) if not self._done[k] for n in names]
            self.error = ParamTimeout(
                f"no PARAM_VALUE for {' or '.join(waiting)} within {self.deadline_s:g} s "
                f"({self.requests} request(s), {self.resend_s:g} s apart)", names=tuple(waiting))
            return
        if self._next is not None and now >= self._next:
            self._send(now)

    # -- internals --------------------------------------------------------------------------------
    def _settle(self, k: int) -> None:
        self._done[k] = True
        self._open[k] = []

    def _on_error(self, k: int, name: str, code: int) -> None:
        if self.set_value is not None:
            what = _PARAM_ERRORS.get(code, f"error {code}")
            cls = ParamUnknown if code == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST else ParamRefused
            self.error = cls(f"the vehicle refused to set {name} to {self.set_value:g}: {what}", names=(name,))
            return
        if code != mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST:
            return  # not an answer about the name: keep asking
        self._open[k].remove(name)
        if self._open[k]:
            return
        if self.required:
            self.error = ParamUnknown(f"the vehicle has no parameter {' or '.join(self.groups[k])}",
                                      names=self.groups[k])
            return
        self.unknown.append(self.groups[k])
        self._settle(k)

    def _send(self, now: float) -> None:
        ts, tc = self.target
        for k, names in enumerate(self._open):
            if self._done[k]:
                continue
            for name in names:
                key = name.encode()[:16]
                if self.set_value is None:
                    self._out.append(mavlink.MAVLink_param_request_read_message(ts, tc, key, -1))
                else:
                    self._out.append(mavlink.MAVLink_param_set_message(ts, tc, key, self.set_value,
                                                                       mavlink.MAV_PARAM_TYPE_REAL32))
                self.requests += 1
        self._next = now + self.resend_s


_PARAM_ERRORS = {
    mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST: "it has no such parameter",
    mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE: "value out of range",
    mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED: "permission denied",
    mavlink.MAV_PARAM_ERROR_COMPONENT_NOT_FOUND: "component not found",
    mavlink.MAV_PARAM_ERROR_READ_ONLY: "read-only",
}
