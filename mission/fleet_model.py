"""A kinematic fleet for closed-loop experiments: double integrators with an autopilot tracker.

Theory of operation
-------------------
Every vehicle is a planar double integrator ``ÿ = u + ω + w_a`` with

- an autopilot that tracks the setpoint it is given (position ``r``, velocity ``ṙ``, acceleration
  ``r̈``, as a GUIDED position+velocity+acceleration target would be):
  ``u = r̈ + k_p (r − y) + k_d (ṙ − ẏ)``, clipped to ``‖u‖ ≤ accel_max`` (WPNAV_ACCEL);
- control noise ``ω ~ N(0, noise_var)`` drawn independently for each control channel (east,
  north) at every step, as in Section IV of the paper ("ω ~ N(0, 0.1) in each control
  channel"; we read the 0.1 as the variance, (m/s²)², i.e. a standard deviation of 0.316 m/s²);
- wind as a steady disturbance acceleration ``w_a = drag_per_s · w`` for a wind velocity ``w``;
- a speed limit ``‖ẏ‖ ≤ speed_max`` (WPNAV_SPEED);
- a *hold*: a held vehicle stays where it is with zero velocity (a delay injected from outside,
  e.g. a pilot pause or a slow take-off).

Integration is semi-implicit Euler with the caller's ``dt``. The noise comes from a
``numpy.random.Generator`` the caller injects (seeded), never from a global RNG.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mission._checks import check_fields
from mission.errors import ControlError
from mission.trajectory import VehicleLimits

__all__ = ["FleetParams", "FleetState", "KinematicFleet"]


@dataclass(frozen=True)
class FleetParams:
    """Vehicle limits, tracker gains, noise and wind coupling (SI units).

    Parameters
    ----------
    speed_max_m_s, accel_max_m_s2 : float
        Physical limits (WPNAV_SPEED and WPNAV_ACCEL of the vehicle).
    kp_per_s2, kd_per_s : float
        Tracker gains; the defaults (1, 2) are critically damped at 1 rad/s.
    noise_var : float
        Variance of ω per channel, (m/s²)².
    drag_per_s : float
        Wind coupling: wind ``w`` m/s adds ``drag_per_s · w`` m/s².
    """

    speed_max_m_s: float = 10.0
    accel_max_m_s2: float = 2.5
    kp_per_s2: float = 1.0
    kd_per_s: float = 2.0
    noise_var: float = 0.1
    drag_per_s: float = 0.1

    def __post_init__(self) -> None:
        check_fields(self, ("speed_max_m_s", "accel_max_m_s2", "kp_per_s2", "kd_per_s"), ControlError, positive=True)
        check_fields(self, ("noise_var", "drag_per_s"), ControlError, positive=False)

    @classmethod
    def from_vehicle(cls, vehicle: VehicleLimits, **kwargs: float) -> FleetParams:
        """Limits from a vehicle's WPNAV_SPEED and WPNAV_ACCEL; other fields by keyword.

        Examples
        --------
        >>> FleetParams.from_vehicle(VehicleLimits(wpnav_speed_cm_s=500)).speed_max_m_s
        5.0
        """
        return cls(speed_max_m_s=vehicle.speed_m_s, accel_max_m_s2=vehicle.accel_m_s2, **kwargs)


@dataclass(frozen=True, eq=False)
class FleetState:
    """Positions and velocities, ``(n, 2)`` each, local ENU metres and m/s."""

    position_m: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]

    def __post_init__(self) -> None:
        if self.position_m.ndim != 2 or self.position_m.shape[1] != 2 or self.velocity_m_s.shape != self.position_m.shape:
            raise ControlError(
                f"position_m and velocity_m_s must both have shape (n, 2), got {self.position_m.shape}"
                f" and {self.velocity_m_s.shape}"
            )

    @classmethod
    def at_rest(cls, position_m: ArrayLike) -> FleetState:
        """Vehicles hovering at ``position_m`` ``(n, 2)``."""
        p = np.array(position_m, dtype=np.float64)
        return cls(p, np.zeros_like(p))


def _vec2(name: str, value: ArrayLike, n: int) -> NDArray[np.float64]:
    v = np.asarray(value, dtype=np.float64)
    if v.shape == (2,):
        v = np.broadcast_to(v, (n, 2))
    if v.shape != (n, 2) or not np.all(np.isfinite(v)):
        raise ControlError(f"{name} must be finite with shape ({n}, 2) or (2,), got {v.shape}")
    return v


def _clip_norm(x: NDArray[np.float64], limit: float) -> NDArray[np.float64]:
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return x * np.minimum(1.0, limit / np.maximum(norm, 1e-300))


class KinematicFleet:
    """Steps a fleet of tracked double integrators.

    Parameters
    ----------
    params : FleetParams
    rng : numpy.random.Generator
        Source of the control noise (seeded by the caller).

    Examples
    --------
    With no noise, a vehicle on its setpoint stays there:

    >>> fleet = KinematicFleet(FleetParams(noise_var=0.0), np.random.default_rng(0))
    >>> s = FleetState.at_rest([[1.0, 2.0]])
    >>> s = fleet.step(s, ref_position_m=[[1.0, 2.0]], ref_velocity_m_s=[0.0, 0.0],
    ...                ref_accel_m_s2=[0.0, 0.0], dt_s=0.1)
    >>> s.position_m.tolist(), s.velocity_m_s.tolist()
    ([[1.0, 2.0]], [[0.0, 0.0]])
    """

    def __init__(self, params: FleetParams, rng: np.random.Generator) -> None:
        if not isinstance(params, FleetParams):
            raise ControlError(f"params must be a FleetParams, got {type(params).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise ControlError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.params = params
        self.rng = rng

    def step(
        self,
        state: FleetState,
        *,
        ref_position_m: ArrayLike,
        ref_velocity_m_s: ArrayLike,
        ref_accel_m_s2: ArrayLike,
        dt_s: float,
        wind_m_s: ArrayLike = (0.0, 0.0),
        held: ArrayLike | None = None,
    ) -> FleetState:
        """Advance all vehicles by ``dt_s``.

        Parameters
        ----------
        state : FleetState
        ref_position_m, ref_velocity_m_s, ref_accel_m_s2 : (n, 2) or (2,) float array-like
            Setpoints of the autopilot tracker.
        dt_s : float
        wind_m_s : (n, 2) or (2,) float array-like
            Wind velocity at each vehicle.
        held : (n,) bool array-like, optional
            Vehicles held in place for this step.

        Returns
        -------
        FleetState
        """
        n = state.position_m.shape[0]
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ControlError(f"dt_s must be positive and finite, got {dt_s!r}")
        r = _vec2("ref_position_m", ref_position_m, n)
        rd = _vec2("ref_velocity_m_s", ref_velocity_m_s, n)
        rdd = _vec2("ref_accel_m_s2", ref_accel_m_s2, n)
        wind = _vec2("wind_m_s", wind_m_s, n)
        hold = np.zeros(n, dtype=bool) if held is None else np.asarray(held, dtype=bool)
        if hold.shape != (n,):
            raise ControlError(f"held must have shape ({n},), got {hold.shape}")
        p = self.params
        y, v = state.position_m, state.velocity_m_s
        u = _clip_norm(rdd + p.kp_per_s2 * (r - y) + p.kd_per_s * (rd - v), p.accel_max_m_s2)
        omega = self.rng.normal(0.0, np.sqrt(p.noise_var), size=(n, 2)) if p.noise_var > 0 else 0.0
        v_new = _clip_norm(v + (u + omega + p.drag_per_s * wind) * dt_s, p.speed_max_m_s)
        v_new = np.where(hold[:, None], 0.0, v_new)
        return FleetState(y + v_new * dt_s, v_new)
