"""The kinematic fleet: noise statistics, limits, hold, wind, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mission.errors import ControlError
from mission.fleet_model import FleetParams, FleetState, KinematicFleet, ardupilot_clock_rate
from mission.vehicle import VehicleLimits


def fleet(seed=0, **kw) -> KinematicFleet:
    return KinematicFleet(FleetParams(**kw), np.random.default_rng(seed))


def hover(f: KinematicFleet, state: FleetState, steps: int, dt: float = 0.1, **kw) -> FleetState:
    for _ in range(steps):
        state = f.step(state, ref_position_m=np.zeros(2), ref_velocity_m_s=np.zeros(2),
                       ref_accel_m_s2=np.zeros(2), physics_dt_s=dt, **kw)
    return state


def test_noise_has_the_papers_variance_per_channel():
    # One inner step from rest on the setpoint: Δv = ω·dt, so Var(Δv / dt) = noise_var = 0.1 per channel.
    f = fleet(seed=3, noise_var=0.1, substeps=1)
    s = f.step(FleetState.at_rest(np.zeros((20000, 2))), ref_position_m=np.zeros(2), ref_velocity_m_s=np.zeros(2),
               ref_accel_m_s2=np.zeros(2), physics_dt_s=0.5)
    w = s.velocity_m_s / 0.5
    assert_allclose(w.var(axis=0), [0.1, 0.1], rtol=0.05)
    assert abs(np.corrcoef(w.T)[0, 1]) < 0.03  # independent channels


def test_same_seed_same_flight_and_different_seed_differs():
    a = hover(fleet(seed=7), FleetState.at_rest(np.zeros((3, 2))), 50)
    b = hover(fleet(seed=7), FleetState.at_rest(np.zeros((3, 2))), 50)
    c = hover(fleet(seed=8), FleetState.at_rest(np.zeros((3, 2))), 50)
    assert np.array_equal(a.position_m, b.position_m)
    assert not np.array_equal(a.position_m, c.position_m)


def test_wind_leaves_the_hand_computed_steady_offset_without_integral():
    # drag 0.1 /s × wind 5 m/s = 0.5 m/s² disturbance; a PD tracker with k_p = 1 settles 0.5 m downwind.
    pd = fleet(noise_var=0.0, drag_per_s=0.1, ki_per_s3=0.0)
    s = hover(pd, FleetState.at_rest([[0.0, 0.0]]), 600, wind_m_s=[5.0, 0.0])
    assert_allclose(s.position_m, [[0.5, 0.0]], atol=1e-3)
    # the integral term removes it
    s = hover(fleet(noise_var=0.0, drag_per_s=0.1), FleetState.at_rest([[0.0, 0.0]]), 1200, wind_m_s=[5.0, 0.0])
    assert_allclose(s.position_m, [[0.0, 0.0]], atol=1e-3)
    assert_allclose(0.25 * s.integral_m_s, [[-0.5, 0.0]], atol=1e-3)  # k_i ∫e cancels the wind


def test_speed_and_acceleration_limits():
    f = fleet(noise_var=0.0, speed_max_m_s=3.0, accel_max_m_s2=1.0, substeps=1)
    s = FleetState.at_rest([[0.0, 0.0]])
    far = np.array([[1000.0, 0.0]])
    v_prev = 0.0
    for _ in range(100):
        s = f.step(s, ref_position_m=far, ref_velocity_m_s=np.zeros(2), ref_accel_m_s2=np.zeros(2), physics_dt_s=0.1)
        speed = np.linalg.norm(s.velocity_m_s)
        assert speed <= 3.0 + 1e-12
        assert speed - v_prev <= 1.0 * 0.1 + 1e-12
        v_prev = speed
    assert speed == pytest.approx(3.0)


def test_a_held_vehicle_does_not_move():
    f = fleet(noise_var=0.1)
    s = FleetState(np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([[2.0, 0.0], [2.0, 0.0]]))
    s2 = f.step(s, ref_position_m=[[5.0, 0.0], [5.0, 1.0]], ref_velocity_m_s=[2.0, 0.0], ref_accel_m_s2=[0.0, 0.0],
                physics_dt_s=0.5, held=[True, False])
    assert_allclose(s2.position_m[0], [0.0, 0.0])
    assert_allclose(s2.velocity_m_s[0], [0.0, 0.0])
    assert s2.position_m[1, 0] > 1.0


def test_tracks_a_moving_setpoint_with_feedforward_exactly_without_noise():
    f = fleet(noise_var=0.0, substeps=1)
    s = FleetState(np.array([[0.0, 0.0]]), np.array([[2.0, 0.0]]))
    for k in range(1, 50):
        s = f.step(s, ref_position_m=[[2.0 * 0.1 * (k - 1), 0.0]], ref_velocity_m_s=[2.0, 0.0],
                   ref_accel_m_s2=[0.0, 0.0], physics_dt_s=0.1)
    assert_allclose(s.position_m, [[2.0 * 0.1 * 49, 0.0]], atol=1e-9)


def test_inner_loops_carry_the_target_forward():
    # A target accelerating at 1 m/s² from rest, refreshed every 1 s. After 6 s it moves at 6 m/s. One Euler
    # step per command lags the velocity by a whole a·dt; ten inner loops carrying the target forward do not.
    errors = []
    for sub in (1, 10):
        f = fleet(noise_var=0.0, substeps=sub, ki_per_s3=0.0, accel_max_m_s2=5.0, speed_max_m_s=100.0)
        s = FleetState.at_rest([[0.0, 0.0]])
        for k in range(6):
            s = f.step(s, ref_position_m=[[0.5 * k * k, 0.0]], ref_velocity_m_s=[float(k), 0.0],
                       ref_accel_m_s2=[1.0, 0.0], physics_dt_s=1.0)
        errors.append(abs(s.velocity_m_s[0, 0] - 6.0))
    assert errors[0] == pytest.approx(2.0) and errors[1] < 0.1


def test_ardupilot_clock_waits_for_a_vehicle_that_falls_behind():
    # on the target at the planned speed: 0.05 + 4/4 clamps to 1; 2 m behind at 3 m/s: 0.05 + (3 − 2)/4 = 0.3
    r = ardupilot_clock_rate([[4.0, 0.0], [4.0, 0.0], [0.0, 4.0]], [[0.0, 0.0], [2.0, 0.0], [0.0, 9.0]],
                             [[4.0, 0.0], [3.0, 0.0], [0.0, 0.0]])
    assert_allclose(r, [1.0, 0.3, 0.0])
    # a cross-track error does not slow the clock; a vehicle ahead never speeds it up beyond 1
    assert_allclose(ardupilot_clock_rate([[4.0, 0.0]], [[0.0, 3.0]], [[4.0, 0.0]]), [1.0])
    assert_allclose(ardupilot_clock_rate([[4.0, 0.0]], [[-5.0, 0.0]], [[6.0, 0.0]]), [1.0])


def test_limits_from_the_vehicle_and_validation():
    p = FleetParams.from_vehicle(VehicleLimits(speed_m_s=12.0, accel_m_s2=4.0))
    assert (p.speed_max_m_s, p.accel_max_m_s2) == (12.0, 4.0)
    with pytest.raises(ControlError, match="noise_var"):
        FleetParams(noise_var=-1.0)
    with pytest.raises(ControlError, match="stable"):
        FleetParams(ki_per_s3=2.0)
    with pytest.raises(ControlError, match="Generator"):
        KinematicFleet(FleetParams(), 42)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"ref_position_m must be finite with shape \(1, 2\)"):
        fleet().step(FleetState.at_rest([[0.0, 0.0]]), ref_position_m=[[0.0, 0.0, 0.0]], ref_velocity_m_s=[0, 0],
                     ref_accel_m_s2=[0, 0], physics_dt_s=0.1)
