"""Structure-of-arrays fleet dynamics: every vehicle's guidance target and body, stepped together.

Theory of operation
-------------------
Each vehicle has a *target* (position, velocity, acceleration; ENU metres about the fleet origin)
produced by one of three guidance kinds, and a *body* that tracks the target with a PD(+I) loop
plus feed-forward, disturbed by wind, gusts and control noise:

- ``GROUND``: on the ground, target = body, nothing moves.
- ``PATH``: straight legs with a one-dimensional jerk-limited along-track profile (ArduPilot's
  S-curve idea, SCurve.cpp): accelerate at ≤ ``amax`` with jerk ≤ ``jerk`` to ≤ ``vmax``, then brake
  on the jerk-limited braking curve so the leg ends at zero speed. A *next* leg may be attached;
  once the remaining distance of the current leg falls below ``blend_d`` the next leg's profile
  starts and the two are **summed** (ArduPilot's corner blending). ``blend_d`` is chosen so the
  blended path stays within WPNAV_RADIUS of the corner (at the moment both legs have the same
  distance d to the corner the target is 2·d·sin(θ/2) from it). When the current leg's profile
  has finished, the next leg takes its place (``promoted``). A collinear next leg (within 1°, same
  speed limit) is merged into the current one instead, with the waypoint as a mark on it, so the
  vehicle keeps its speed through it as ArduPilot's summed profiles do.
- ``VEL``: velocity target shaped with acceleration and jerk limits (guided velocity, landing).

The per-vehicle autopilot (pure Python, :mod:`vehicle_sim.autopilot`) only starts legs and sets
goals; the per-step arithmetic here is numpy over all vehicles at once.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["Fleet", "Guidance", "leg_limit", "stopping_distance", "stopping_speed"]

G_M_S2 = 9.80665
_K_PROFILE = 2.5  # 1/s: gain of the along-track speed loop
_KP, _KD, _KI = 2.0, 2.8, 0.4  # body tracking gains (1/s², 1/s, 1/s³)
_DRAG_PER_S = 0.2  # wind drag on the body, 1/s
_GUST_TAU_S = 5.0
_COLLINEAR_COS = math.cos(math.radians(1.0))


class Guidance(enum.IntEnum):
    GROUND = 0
    PATH = 1
    VEL = 2


# The codes as plain ints for the per-vehicle calls: reading an enum member through its class costs
# ~2 us in Python 3.11 (EnumType.__getattr__), 100k times in a 100-vehicle, 10 s run.
_GROUND, _PATH, _VEL = int(Guidance.GROUND), int(Guidance.PATH), int(Guidance.VEL)


def stopping_speed(
    d_m: NDArray[np.float64], amax: NDArray[np.float64], jerk: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Largest speed (m/s) from which a jerk-limited stop (accel ≤ amax, jerk ≤ jerk) fits in ``d_m``.

    With the acceleration starting at zero: for v ≤ A²/J the stop takes d = v·sqrt(v/J), otherwise
    d = v/2·(v/A + A/J). All arrays have shape ``(n,)``.
    """
    d = np.maximum(d_m, 0.0)
    d_star = amax**3 / jerk**2
    low = np.cbrt(d * d * jerk)
    c = amax * amax / (2.0 * jerk)
    high = -c + np.sqrt(c * c + 2.0 * amax * d)
    return np.where(d <= d_star, low, high)


def leg_limit(u: NDArray[np.float64], lim_xy: float, lim_up: float, lim_dn: float) -> float:
    """Along-track limit whose horizontal part ≤ ``lim_xy`` and vertical part ≤ up/down limits."""
    uh = float(np.hypot(u[0], u[1]))
    lim = np.inf
    if uh > 1e-6:
        lim = lim_xy / uh
    if u[2] > 1e-6:
        lim = min(lim, lim_up / u[2])
    elif u[2] < -1e-6:
        lim = min(lim, lim_dn / -u[2])
    return float(lim)


def stopping_distance(v: NDArray[np.float64], a: NDArray[np.float64], amax: NDArray[np.float64],
                      jerk: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance (m) of the shortest jerk-limited stop from speed ``v`` and acceleration ``a``.

    Three phases: jerk -J down to a peak deceleration a_p (-amax, or less when the speed is low:
    a_p = -sqrt((a² + 2Jv)/2)), hold a_p, jerk +J back to zero as the speed reaches zero.
    """
    a_p = -np.minimum(np.sqrt(np.maximum((a * a + 2.0 * jerk * v) / 2.0, 0.0)), amax)
    t1 = np.maximum(a - a_p, 0.0) / jerk
    s1 = v * t1 + a * t1**2 / 2.0 - jerk * t1**3 / 6.0
    v1 = v + (a + a_p) / 2.0 * t1
    t3 = -a_p / jerk
    t2 = np.maximum(v1 - a_p * a_p / (2.0 * jerk), 0.0) / np.maximum(-a_p, 1e-9)
    s2 = v1 * t2 + a_p * t2**2 / 2.0
    v2 = v1 + a_p * t2
    s3 = v2 * t3 + a_p * t3**2 / 2.0 + jerk * t3**3 / 6.0
    return s1 + s2 + np.maximum(s3, 0.0)


def _profile(s, v, a, length, vmax, amax, jerk, dt):  # type: ignore[no-untyped-def]
    """One step of the along-track profile for arrays of legs; returns new (s, v, a).

    Bang-bang on jerk around the braking boundary: brake (jerk -J towards -amax) once the
    remaining distance is within the shortest jerk-limited stopping distance of the present state,
    otherwise steer the speed to ``vmax`` (predicting the speed gained while the acceleration
    returns to zero, so ``vmax`` is not overshot).
    """
    def advance(a_des):  # type: ignore[no-untyped-def]
        a_new = a + np.clip(a_des - a, -jerk * dt, jerk * dt)
        v_new = np.maximum(v + 0.5 * (a + a_new) * dt, 0.0)
        a_new = np.where(v_new <= 0.0, np.maximum(a_new, 0.0), a_new)
        return s + 0.5 * (v + v_new) * dt, v_new, a_new

    v_pred = v + a * np.abs(a) / (2.0 * jerk)
    s_c, v_c, a_c = advance(np.clip((vmax - v_pred) * _K_PROFILE, -amax, amax))
    # look one step ahead: if cruising on would leave too little room to stop, brake now
    brake = length - s_c < stopping_distance(v_c, a_c, amax, jerk)
    s_b, v_b, a_b = advance(-amax)
    s_new = np.where(brake, s_b, s_c)
    v_new = np.where(brake, v_b, v_c)
    a_new = np.where(brake, a_b, a_c)
    end = s_new >= length
    s_new = np.minimum(s_new, length)
    v_new = np.where(end, 0.0, v_new)
    a_new = np.where(end, 0.0, a_new)
    arrived = (length - s_new < 0.05) & (v_new < 0.1)
    return (np.where(arrived, length, s_new), np.where(arrived, 0.0, v_new), np.where(arrived, 0.0, a_new))


class Fleet:
    """State of ``n`` vehicles as arrays; row ``i`` is vehicle ``i`` (system id ``i + 1``).

    Parameters
    ----------
    n : int
        Number of vehicles.
    rng : numpy.random.Generator
        Seeded source of gusts and control noise.
    wind_m_s : (3,) float array-like
        Mean wind velocity, ENU m/s (the air moves this way).
    gust_m_s : float
        Standard deviation of the gust process (per vehicle, Ornstein-Uhlenbeck, τ = 5 s).
    noise_m_s2 : float
        Standard deviation of white noise added to the commanded acceleration, per axis.
    """

    def __init__(self, n: int, *, rng: np.random.Generator, wind_m_s: NDArray[np.float64] | None = None,
                 gust_m_s: float = 0.0, noise_m_s2: float = 0.0) -> None:
        z3 = lambda: np.zeros((n, 3))  # noqa: E731
        z1 = lambda: np.zeros(n)  # noqa: E731
        self.n = n
        self.rng = rng
        self.wind_m_s = np.zeros(3) if wind_m_s is None else np.asarray(wind_m_s, dtype=float)
        self.gust_m_s = float(gust_m_s)
        self.noise_m_s2 = float(noise_m_s2)
        self.pos, self.vel, self.acc = z3(), z3(), z3()
        self.tpos, self.tvel, self.tacc = z3(), z3(), z3()
        self.kind = np.zeros(n, dtype=np.int8)
        # bumped by every guidance command of a row below: a caller that re-sends the same velocity goal
        # every step (GUIDED) skips it while the row's guidance is still the one it set
        self.commanded = [0] * n
        self.yaw_rad = z1()
        self.angle_max_rad = np.full(n, np.radians(30.0))
        # current leg
        self.leg_a, self.leg_u, self.leg_len = z3(), z3(), z1()
        self.s, self.v, self.a = z1(), z1(), z1()
        self.vmax, self.amax, self.jerk = np.ones(n), np.ones(n), np.ones(n)
        # next leg (blended once the current one is within blend_d of its end)
        self.nxt_u, self.nxt_len = z3(), z1()
        self.s2, self.v2, self.a2 = z1(), z1(), z1()
        self.vmax2, self.amax2 = np.ones(n), np.ones(n)
        self.has_next = np.zeros(n, dtype=bool)
        self.blending = np.zeros(n, dtype=bool)
        self.blend_d = z1()
        # velocity left over when a leg starts off-axis; it decays at resid_decel
        self.resid, self.resid_off = z3(), z3()
        self.resid_decel = np.ones(n)
        # velocity guidance
        self.vgoal = z3()
        self.vel_amax_xy, self.vel_amax_z, self.vel_jerk = np.ones(n), np.ones(n), np.ones(n)
        # body tracking state and disturbances
        self.integ = z3()
        self.gust = z3()
        self.stuck = np.zeros(n, dtype=bool)
        # per-step events
        self.promoted = np.zeros(n, dtype=bool)
        self.pass_mark = np.full(n, np.inf)  # along-track distance of a collinear pass-through waypoint
        self._tacc_prev = z3()

    # ---------------------------------------------------------------- commands (one vehicle)

    def set_ground(self, i: int) -> None:
        self.commanded[i] += 1
        self.kind[i] = _GROUND
        self.has_next[i] = self.blending[i] = False
        self.vel[i] = self.tvel[i] = self.tacc[i] = self.acc[i] = 0.0
        self.integ[i] = 0.0

    def start_leg(self, i: int, dest: NDArray[np.float64], *, vmax: float, amax: float, jerk: float,
                  brake_accel: float | None = None) -> None:
        """Start a straight leg from the current target to ``dest`` (ENU m) with along-track limits.

        Velocity across the new direction decays at ``brake_accel`` (default ``amax``; pass the
        horizontal limit for a vertical leg started while moving).
        """
        start = self.tpos[i].copy()
        delta = np.asarray(dest, dtype=float) - start
        length = float(np.linalg.norm(delta))
        u = delta / length if length > 1e-9 else np.zeros(3)
        v_along = max(float(self.tvel[i] @ u), 0.0) if length > 1e-9 else 0.0
        self.commanded[i] += 1
        self.kind[i] = _PATH
        self.leg_a[i], self.leg_u[i], self.leg_len[i] = start, u, length
        self.s[i], self.v[i], self.a[i] = 0.0, min(v_along, vmax), 0.0
        self.vmax[i], self.amax[i], self.jerk[i] = vmax, amax, jerk
        self.resid[i] = self.tvel[i] - self.v[i] * u
        self.resid_off[i] = 0.0
        self.resid_decel[i] = amax if brake_accel is None else brake_accel
        self.has_next[i] = self.blending[i] = False
        self.pass_mark[i] = np.inf

    def set_next_leg(self, i: int, dest: NDArray[np.float64], *, vmax: float, amax: float, radius_m: float) -> None:
        self.commanded[i] += 1
        """Attach the leg after the current one (from its end to ``dest``), to be blended at the corner."""
        start = self.leg_a[i] + self.leg_u[i] * self.leg_len[i]
        delta = np.asarray(dest, dtype=float) - start
        length = float(np.linalg.norm(delta))
        if length < 1e-6 or self.leg_len[i] < 1e-6:
            self.has_next[i] = False
            return
        u2 = delta / length
        cos_t = float(np.clip(self.leg_u[i] @ u2, -1.0, 1.0))
        if cos_t > _COLLINEAR_COS and abs(vmax - self.vmax[i]) < 1e-9:
            # collinear: one longer leg, the waypoint is a mark on it (ArduPilot loses no speed here)
            self.pass_mark[i] = self.leg_len[i]
            self.leg_len[i] += length
            self.has_next[i] = self.blending[i] = False
            return
        half_sin = np.sqrt(max(0.0, (1.0 - cos_t) / 2.0))  # sin(θ/2)
        brake_d = float(self.vmax[i] / 2.0 * (self.vmax[i] / self.amax[i] + self.amax[i] / self.jerk[i]))
        cap = radius_m / (2.0 * half_sin) if half_sin > 1e-6 else np.inf
        self.nxt_u[i], self.nxt_len[i] = u2, length
        self.vmax2[i], self.amax2[i] = vmax, amax
        self.blend_d[i] = min(brake_d, cap, self.leg_len[i], length)
        self.s2[i] = self.v2[i] = self.a2[i] = 0.0
        self.has_next[i], self.blending[i] = True, False

    def clear_next_leg(self, i: int) -> None:
        if np.isfinite(self.pass_mark[i]):  # undo a collinear merge
            self.leg_len[i] = self.pass_mark[i]
            self.s[i] = min(self.s[i], self.leg_len[i])
            self.pass_mark[i] = np.inf
        self.has_next[i] = self.blending[i] = False

    def set_velocity(self, i: int, vgoal: NDArray[np.float64], *, amax_xy: float, amax_z: float, jerk: float) -> None:
        """Shape the target towards velocity ``vgoal`` (ENU m/s) from its current state."""
        self.commanded[i] += 1
        kind = int(self.kind[i])
        if kind != _VEL:
            if kind == _GROUND:
                self.tacc[i] = 0.0
            self.kind[i] = _VEL
        self.has_next[i] = self.blending[i] = False
        self.vgoal[i] = vgoal
        self.vel_amax_xy[i], self.vel_amax_z[i], self.vel_jerk[i] = amax_xy, amax_z, jerk

    def leg_remaining_m(self, i: int) -> float:
        return float(self.leg_len[i] - self.s[i])

    def leg_finished(self, i: int) -> bool:
        return bool(int(self.kind[i]) == _PATH and self.s[i] >= self.leg_len[i] and self.v[i] == 0.0
                    and not self.blending[i])

    def braking(self, i: int) -> bool:
        """True once the current leg follows its braking curve (its speed limit is below vmax)."""
        sl = slice(i, i + 1)
        d_stop = stopping_distance(self.v[sl], self.a[sl], self.amax[sl], self.jerk[sl])[0]
        return bool(self.leg_len[i] - self.s[i] <= d_stop + 0.5)

    # ---------------------------------------------------------------- the step (all vehicles)

    def step(self, dt: float) -> None:
        """Advance every vehicle by ``dt`` seconds of simulated time."""
        any_stuck = bool(self.stuck.any())
        if any_stuck:
            saved = [x.copy() for x in self._state_arrays()]
        self.promoted[:] = False
        self._tacc_prev = self.tacc.copy()
        err_p = self.tpos - self.pos  # tracking errors at the start of the step
        err_v = self.tvel - self.vel
        path = self.kind == _PATH
        if path.any():
            self._step_path(path, dt)
        vel = self.kind == _VEL
        if vel.any():
            self._step_vel(vel, dt)
        ground = self.kind == _GROUND
        if ground.any():  # (a masked write costs microseconds even when it selects nothing)
            self.tpos[ground] = self.pos[ground]
            self.tvel[ground] = 0.0
            self.tacc[ground] = 0.0
            err_p[ground] = 0.0
            err_v[ground] = 0.0
        self._step_body(ground, err_p, err_v, dt)
        self._step_yaw(dt)
        if any_stuck:
            for arr, old in zip(self._state_arrays(), saved):
                arr[self.stuck] = old[self.stuck]
            self.vel[self.stuck] = 0.0
            self.acc[self.stuck] = 0.0
            self.promoted[self.stuck] = False

    def _state_arrays(self) -> list[NDArray]:
        return [
            self.pos,
            self.vel,
            self.acc,
            self.tpos,
            self.tvel,
            self.tacc,
            self.s,
            self.v,
            self.a,
            self.s2,
            self.pass_mark,
            self.v2,
            self.a2,
            self.leg_a,
            self.leg_u,
            self.leg_len,
            self.blending,
            self.has_next,
            self.resid,
            self.resid_off,
            self.integ,
            self.yaw_rad,
            self.kind,
        ]

    def _step_path(self, m: NDArray[np.bool_], dt: float) -> None:
        start_blend = m & self.has_next & ~self.blending & (self.leg_len - self.s <= self.blend_d)
        self.blending |= start_blend
        s, v, a = _profile(self.s[m], self.v[m], self.a[m], self.leg_len[m], self.vmax[m], self.amax[m],
                           self.jerk[m], dt)
        self.s[m], self.v[m], self.a[m] = s, v, a
        b = m & self.blending
        if b.any():
            cruise = np.minimum(self.vmax[b], self.vmax2[b])
            room = np.maximum(cruise - self.v[b], 0.0)
            s2, v2, a2 = _profile(self.s2[b], self.v2[b], self.a2[b], self.nxt_len[b], np.minimum(self.vmax2[b], room),
                                  self.amax2[b], self.jerk[b], dt)
            self.s2[b], self.v2[b], self.a2[b] = s2, v2, a2
        # residual off-axis velocity decays
        rn = np.linalg.norm(self.resid[m], axis=1)
        keep = np.where(rn > 1e-9, np.maximum(rn - self.resid_decel[m] * dt, 0.0) / np.maximum(rn, 1e-9), 0.0)
        self.resid[m] *= keep[:, None]
        self.resid_off[m] += self.resid[m] * dt
        bl = self.blending[m][:, None]
        self.tpos[m] = (self.leg_a[m] + self.resid_off[m] + self.s[m, None] * self.leg_u[m]
                        + np.where(bl, self.s2[m, None] * self.nxt_u[m], 0.0))
        self.tvel[m] = (
            self.v[m, None] * self.leg_u[m] + self.resid[m] + np.where(bl, self.v2[m, None] * self.nxt_u[m], 0.0)
        )
        self.tacc[m] = self.a[m, None] * self.leg_u[m] + np.where(bl, self.a2[m, None] * self.nxt_u[m], 0.0)
        # a leg that started with off-axis velocity ends displaced by resid_off: fly back to its end
        off = m & (self.s >= self.leg_len) & (self.v == 0.0) & ~self.blending & ~self.has_next
        if off.any():
            for i in np.nonzero(off & (np.linalg.norm(self.resid_off, axis=1) > 0.02)
                                & (np.linalg.norm(self.resid, axis=1) == 0.0))[0]:
                dest = self.leg_a[i] + self.leg_u[i] * self.leg_len[i]
                self.start_leg(int(i), dest, vmax=float(self.vmax[i]), amax=float(self.amax[i]),
                               jerk=float(self.jerk[i]))
        passed = m & (self.s >= self.pass_mark)
        if passed.any():
            self.pass_mark[passed] = np.inf
            self.promoted |= passed
        # promote: the current leg is done, the blended next leg becomes current
        done = m & self.blending & (self.s >= self.leg_len) & (self.v == 0.0)
        if done.any():
            self.leg_a[done] = self.leg_a[done] + self.leg_u[done] * self.leg_len[done, None]
            self.leg_u[done], self.leg_len[done] = self.nxt_u[done], self.nxt_len[done]
            self.s[done], self.v[done], self.a[done] = self.s2[done], self.v2[done], self.a2[done]
            self.vmax[done], self.amax[done] = self.vmax2[done], self.amax2[done]
            self.blending[done] = self.has_next[done] = False
            self.promoted |= done

    def _step_vel(self, m: NDArray[np.bool_], dt: float) -> None:
        jerk = self.vel_jerk[m, None]
        tacc = self.tacc[m]
        v_pred = self.tvel[m] + tacc * np.abs(tacc) / (2.0 * jerk)
        a_des = (self.vgoal[m] - v_pred) * _K_PROFILE
        h = np.linalg.norm(a_des[:, :2], axis=1)
        scale = np.minimum(1.0, self.vel_amax_xy[m] / np.maximum(h, 1e-9))
        a_des[:, :2] *= scale[:, None]
        a_des[:, 2] = np.clip(a_des[:, 2], -self.vel_amax_z[m], self.vel_amax_z[m])
        new_acc = tacc + np.clip(a_des - tacc, -jerk * dt, jerk * dt)
        self.tvel[m] += 0.5 * (tacc + new_acc) * dt
        self.tpos[m] += self.tvel[m] * dt
        self.tacc[m] = new_acc

    def _step_body(self, ground: NDArray[np.bool_], err_p: NDArray[np.float64], err_v: NDArray[np.float64],
                   dt: float) -> None:
        self.integ = np.clip(self.integ + err_p * dt, -5.0, 5.0)
        # feed-forward with the target's mean acceleration over the step (the target integrates with
        # the trapezoid rule), so an undisturbed body follows its target exactly
        cmd = 0.5 * (self._tacc_prev + self.tacc) + _KP * err_p + _KD * err_v
        wind = self.wind_active
        if wind:  # the integrator only has a steady disturbance to remove when there is one
            cmd += _KI * self.integ
        h = np.linalg.norm(cmd[:, :2], axis=1)
        lim = G_M_S2 * np.tan(self.angle_max_rad)
        cmd[:, :2] *= np.minimum(1.0, lim / np.maximum(h, 1e-9))[:, None]
        cmd[:, 2] = np.clip(cmd[:, 2], -0.8 * G_M_S2, G_M_S2)
        if self.gust_m_s > 0.0:
            k = dt / _GUST_TAU_S
            self.gust += -self.gust * k + self.rng.normal(0.0, self.gust_m_s * np.sqrt(2.0 * k), self.gust.shape)
        if wind:
            disturb = _DRAG_PER_S * (self.wind_m_s + self.gust - self.vel)
            disturb[:, 2] *= 0.3
            if self.noise_m_s2 > 0.0:
                disturb += self.rng.normal(0.0, self.noise_m_s2, disturb.shape)
            cmd += disturb
        acc = np.where(ground[:, None], 0.0, cmd)
        new_vel = self.vel + acc * dt
        self.pos += 0.5 * (self.vel + new_vel) * dt
        self.vel = new_vel
        self.acc = acc
        below = self.pos[:, 2] < 0.0
        if below.any():
            self.pos[below, 2] = 0.0
            self.vel[below, 2] = np.maximum(self.vel[below, 2], 0.0)
            self.tpos[below & (self.tpos[:, 2] < 0.0), 2] = 0.0

    @property
    def wind_active(self) -> bool:
        return bool(self.gust_m_s > 0.0 or self.noise_m_s2 > 0.0 or np.any(self.wind_m_s != 0.0))

    def _step_yaw(self, dt: float) -> None:
        speed = np.hypot(self.tvel[:, 0], self.tvel[:, 1])
        want = np.arctan2(self.tvel[:, 0], self.tvel[:, 1])  # heading from north, clockwise
        diff = (want - self.yaw_rad + np.pi) % (2.0 * np.pi) - np.pi
        step = np.clip(diff, -np.radians(90.0) * dt, np.radians(90.0) * dt)
        self.yaw_rad = np.where(speed > 1.0, (self.yaw_rad + step) % (2.0 * np.pi), self.yaw_rad)
