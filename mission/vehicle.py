"""A vehicle's horizontal navigation limits, in SI units: the one value every layer shares.

The ground station reads them from the vehicle (``utm_gcs.protocol.vehicle_params`` decodes either
ArduPilot naming: WPNAV_SPEED cm/s … or WP_SPD m/s …); the scenario checks its grid against them,
the trajectory designs within them (:class:`~mission.trajectory.DesignLimits`) and the
time-critical controller caps its rate by them (:class:`~mission.timecritical.ControllerParams`).

The plan is designed at :data:`DESIGN_FRACTION` of the vehicle's waypoint speed, ``v_μ = 0.8 v_max``
(condition (8) of the paper demands ``v_μ < v_max``); the head-room left is what the controller may
spend catching up: its default rate bound :data:`RATE_MAX` is ``1 / DESIGN_FRACTION``.
"""

from __future__ import annotations

from dataclasses import dataclass

from mission._checks import check_fields
from mission.errors import TrajectoryError

__all__ = ["DESIGN_FRACTION", "RATE_MAX", "VehicleLimits"]

DESIGN_FRACTION = 0.8
"""The share of the vehicle's waypoint speed a plan is designed for (``v_μ / v_max``)."""

RATE_MAX = 1.0 / DESIGN_FRACTION
"""The controller's default bound on ζ̇: at the design speed, exactly the vehicle's waypoint speed."""


@dataclass(frozen=True)
class VehicleLimits:
    """A vehicle's waypoint navigation limits, SI units (ArduPilot's defaults by default).

    Parameters
    ----------
    speed_m_s : float
        Waypoint speed ``v_max`` (WPNAV_SPEED / 100, or WP_SPD), m/s.
    accel_m_s2 : float
        Horizontal acceleration ``a_max`` (WPNAV_ACCEL / 100, or WP_ACC), m/s².
    jerk_m_s3 : float
        Jerk (WPNAV_JERK, or WP_JERK), m/s³.
    radius_m : float
        Waypoint radius (WPNAV_RADIUS / 100, or WP_RADIUS_M), m: the bound on an AUTO corner cut.

    Examples
    --------
    >>> v = VehicleLimits()
    >>> v.speed_m_s, v.accel_m_s2, v.jerk_m_s3, v.radius_m, v.design_speed_m_s
    (10.0, 2.5, 1.0, 2.0, 8.0)
    """

    speed_m_s: float = 10.0
    accel_m_s2: float = 2.5
    jerk_m_s3: float = 1.0
    radius_m: float = 2.0

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "accel_m_s2", "jerk_m_s3", "radius_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TrajectoryError(f"{name} must be a number, got {value!r}")
        check_fields(self, ("speed_m_s", "accel_m_s2", "jerk_m_s3", "radius_m"), TrajectoryError, positive=True)

    @property
    def design_speed_m_s(self) -> float:
        """The speed a plan for this vehicle may ask for: ``DESIGN_FRACTION × speed_m_s``."""
        return DESIGN_FRACTION * self.speed_m_s
