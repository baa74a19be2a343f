"""A kinematic fleet for closed-loop experiments: double integrators with an autopilot tracker.

Theory of operation
-------------------
Every vehicle is a planar double integrator ``ÿ = u + ω + w_a`` with

- an autopilot that tracks the setpoint it is given (position ``r``, velocity ``ṙ``, acceleration
  ``r̈``, as a GUIDED position+velocity+acceleration target would be):
  ``u = r̈ + k_p (r − y) + k_d (ṙ − ẏ) + k_i ∫(r − y)``, clipped to ``‖u‖ ≤ accel_max``
  (WPNAV_ACCEL); the integral (ArduPilot's position controller has one, PSC_VELXY_I) removes the
  steady offset a wind leaves, is clamped to ``‖k_i ∫‖ ≤ imax_m_s2`` and frozen while held;
- control noise ``ω ~ N(0, noise_var)`` drawn independently for each control channel (east,
  north) at every step, as in Section IV of the paper ("ω ~ N(0, 0.1) in each control
  channel"; we read the 0.1 as the variance, (m/s²)², i.e. a standard deviation of 0.316 m/s²);
- wind as a steady disturbance acceleration ``w_a = drag_per_s · w`` for a wind velocity ``w``;
- a speed limit ``‖ẏ‖ ≤ speed_max`` (WPNAV_SPEED);
- a *hold*: a held vehicle stays where it is with zero velocity (a delay injected from outside,
  e.g. a pilot pause or a slow take-off).

One call of :meth:`KinematicFleet.step` is one command interval ``dt`` of the ground station. The
autopilot runs ``substeps`` inner loops in it (semi-implicit Euler), carrying the position target
forward with the given velocity and acceleration as ArduPilot's GUIDED PosVelAccel sub-mode does,
so tracking errors are those of the vehicle and not of a coarse outer step. The noise is drawn once
per command interval and channel and held over it (a disturbance at the command rate). It comes
from a ``numpy.random.Generator`` the caller injects (seeded), never from a global RNG.

:func:`ardupilot_clock_rate` is the other half of an AUTO mission without a ground-station outer
loop: how ArduPilot's waypoint navigator advances its own clock along the S-curve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mission._checks import check_fields
from mission.errors import ControlError
from mission.vehicle import VehicleLimits

__all__ = ["FleetParams", "FleetState", "KinematicFleet", "ardupilot_clock_rate"]


@dataclass(frozen=True)
class FleetParams:
    """Vehicle limits, tracker gains, noise and wind coupling (SI units).

    Parameters
    ----------
    speed_max_m_s, accel_max_m_s2 : float
        Physical limits (WPNAV_SPEED and WPNAV_ACCEL of the vehicle).
    kp_per_s2, kd_per_s, ki_per_s3 : float
        Tracker gains; (1, 2) alone is critically damped at 1 rad/s, and ``k_i = 0.25`` keeps the
        PID well inside its stability bound ``k_i < k_p k_d``.
    imax_m_s2 : float
        Clamp on the integral's contribution to the acceleration command.
    substeps : int
        Inner autopilot loops per command interval.
    noise_var : float
        Variance of ω per channel, (m/s²)².
    drag_per_s : float
        Wind coupling: wind ``w`` m/s adds ``drag_per_s · w`` m/s².
    """

    speed_max_m_s: float = 10.0
    accel_max_m_s2: float = 2.5
    kp_per_s2: float = 1.0
    kd_per_s: float = 2.0
    ki_per_s3: float = 0.25
    imax_m_s2: float = 1.0
    noise_var: float = 0.1
    drag_per_s: float = 0.1
    substeps: int = 10

    def __post_init__(self) -> None:
        check_fields(self, ("speed_max_m_s", "accel_max_m_s2", "kp_per_s2", "kd_per_s"), ControlError, positive=True)
        check_fields(self, ("noise_var", "drag_per_s", "ki_per_s3", "imax_m_s2"), ControlError, positive=False)
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ControlError(f"substeps must be a positive integer, got {self.substeps!r}")
        if self.ki_per_s3 >= self.kp_per_s2 * self.kd_per_s:
            raise ControlError(
                f"ki_per_s3 must be below kp·kd = {self.kp_per_s2 * self.kd_per_s:g} for a stable tracker"
            )

    @classmethod
    def from_vehicle(cls, vehicle: VehicleLimits, **kwargs: float) -> FleetParams:
        """Limits from a vehicle's speed and acceleration; other fields by keyword.

        Examples
        --------
        >>> FleetParams.from_vehicle(VehicleLimits(speed_m_s=5.0)).speed_max_m_s
        5.0
        """
        return cls(speed_max_m_s=vehicle.speed_m_s, accel_max_m_s2=vehicle.accel_m_s2, **kwargs)


@dataclass(frozen=True, eq=False)
class FleetState:
    """``position_m``, ``velocity_m_s`` and tracker integrals ``integral_m_s`` (None = zero),
    ``(n, 2)`` each, in m, m/s and m·s."""

    position_m: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    integral_m_s: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if self.integral_m_s is None:
            object.__setattr__(self, "integral_m_s", np.zeros_like(self.position_m))
        shape = self.position_m.shape
        if len(shape) != 2 or shape[1] != 2 or self.velocity_m_s.shape != shape or self.integral_m_s.shape != shape:
            raise ControlError(
                f"position_m, velocity_m_s and integral_m_s must all have shape (n, 2), got {shape},"
                f" {self.velocity_m_s.shape} and {self.integral_m_s.shape}"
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
    ...                ref_accel_m_s2=[0.0, 0.0], physics_dt_s=0.1)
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
        physics_dt_s: float,
        wind_m_s: ArrayLike = (0.0, 0.0),
        held: ArrayLike | None = None,
    ) -> FleetState:
        """Advance all vehicles by ``physics_dt_s``.

        Parameters
        ----------
        state : FleetState
        ref_position_m, ref_velocity_m_s, ref_accel_m_s2 : (n, 2) or (2,) float array-like
            Setpoints of the autopilot tracker.
        physics_dt_s : float
        wind_m_s : (n, 2) or (2,) float array-like
            Wind velocity at each vehicle.
        held : (n,) bool array-like, optional
            Vehicles held in place for this step.

        Returns
        -------
        FleetState
        """
        n = state.position_m.shape[0]
        if not (np.isfinite(physics_dt_s) and physics_dt_s > 0):
            raise ControlError(f"physics_dt_s must be positive and finite, got {physics_dt_s!r}")
        r = _vec2("ref_position_m", ref_position_m, n)
        rd = _vec2("ref_velocity_m_s", ref_velocity_m_s, n)
        rdd = _vec2("ref_accel_m_s2", ref_accel_m_s2, n)
        wind = _vec2("wind_m_s", wind_m_s, n)
        hold = np.zeros(n, dtype=bool) if held is None else np.asarray(held, dtype=bool)
        if hold.shape != (n,):
            raise ControlError(f"held must have shape ({n},), got {hold.shape}")
        p = self.params
        y, v, integral = state.position_m, state.velocity_m_s, state.integral_m_s
        omega = self.rng.normal(0.0, np.sqrt(p.noise_var), size=(n, 2)) if p.noise_var > 0 else np.zeros((n, 2))
        disturbance = omega + p.drag_per_s * wind
        h = physics_dt_s / p.substeps
        free = ~hold[:, None]
        for k in range(p.substeps):
            tau = k * h
            err = r + rd * tau + 0.5 * rdd * tau**2 - y
            integral = integral + np.where(free, err, 0.0) * h
            if p.ki_per_s3 > 0:
                integral = _clip_norm(integral, p.imax_m_s2 / p.ki_per_s3)
            u = rdd + p.kp_per_s2 * err + p.kd_per_s * (rd + rdd * tau - v) + p.ki_per_s3 * integral
            v = _clip_norm(v + (_clip_norm(u, p.accel_max_m_s2) + disturbance) * h, p.speed_max_m_s)
            v = np.where(free, v, 0.0)
            y = y + v * h
        return FleetState(y, v, integral)


def ardupilot_clock_rate(
    dp_dzeta_m_s: ArrayLike, position_error_m: ArrayLike, velocity_m_s: ArrayLike, *, kp_per_s: float = 1.0
) -> NDArray[np.float64]:
    """Rate of ArduPilot's own mission clock along its path (AUTO, no outer loop).

    AC_WPNav::advance_wp_target_along_track scales the S-curve's time step by
    ``clamp(0.05 + (v·τ − k_p e·τ) / ‖ṗ‖, 0, 1)`` with ``τ`` the unit direction of the target's
    velocity ``ṗ``, ``e`` the position error (target − vehicle) and ``k_p`` PSC_POSXY_P: the clock
    never runs faster than planned, keeps a 5 % buffer, and waits for a vehicle that falls behind.

    Parameters
    ----------
    dp_dzeta_m_s : (n, 2) float array-like
        Path velocity ``p'(ζ)`` at the vehicle's clock, m/s.
    position_error_m : (n, 2) float array-like
        ``p(ζ) − y``, metres.
    velocity_m_s : (n, 2) float array-like
        Vehicle velocity, m/s.
    kp_per_s : float
        PSC_POSXY_P.

    Returns
    -------
    (n,) float ndarray in [0, 1]
        1 where the path is at rest.

    Examples
    --------
    >>> ardupilot_clock_rate([[4.0, 0.0], [4.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [2.0, 0.0], [5.0, 0.0]],
    ...                      [[4.0, 0.0], [3.0, 0.0], [0.0, 0.0]]).tolist()
    [1.0, 0.3, 1.0]
    """
    dp = np.asarray(dp_dzeta_m_s, dtype=np.float64)
    e = np.asarray(position_error_m, dtype=np.float64)
    v = np.asarray(velocity_m_s, dtype=np.float64)
    if dp.ndim != 2 or dp.shape[1] != 2 or e.shape != dp.shape or v.shape != dp.shape:
        raise ControlError(f"inputs must share one (n, 2) shape, got {dp.shape}, {e.shape}, {v.shape}")
    speed = np.linalg.norm(dp, axis=1)
    moving = speed > 1e-9
    tau = np.where(moving[:, None], dp / np.where(moving, speed, 1.0)[:, None], 0.0)
    along = np.einsum("nd,nd->n", v, tau) - kp_per_s * np.einsum("nd,nd->n", e, tau)
    rate = np.clip(0.05 + along / np.where(moving, speed, 1.0), 0.0, 1.0)
    return np.where(moving, rate, 1.0)
