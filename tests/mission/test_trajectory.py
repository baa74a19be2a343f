"""Plan → trajectory: cells at steps, C¹ continuity, limits (8), the red-cell guarantee (Remark 3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from mission.errors import InfeasibleTrajectory, TrajectoryError
from mission.grid import Grid
from mission.trajectory import (
    DesignLimits,
    TrajectoryBundle,
    build_trajectory,
    validate_plan,
)
from mission.vehicle import VehicleLimits

GRID = Grid(nx=8, ny=8, n_steps=40, cell_m=10.0, dt_s=10.0)
EASY = DesignLimits(design_speed_m_s=5.0, design_accel_m_s2=2.0)


def no_red(grid: Grid = GRID) -> np.ndarray:
    return np.zeros(grid.shape, dtype=bool)


def dense(traj, n: int = 4001) -> np.ndarray:
    return np.linspace(traj.start_s, traj.end_s, n)


def forbidden_hits(traj, red: np.ndarray) -> int:
    """Independent, sampling-based check: samples of segment j in cells red at step_j or step_j+1."""
    grid = traj.grid
    z = dense(traj, 20001)
    cell = grid.enu_to_cell(traj.position(z))
    inside = grid.contains_cell(cell[:, 0], cell[:, 1])
    k = np.clip(np.floor(grid.time_to_step(z)).astype(int), traj.cells[0, 0], traj.cells[-1, 0] - 1)
    ci, cj = np.clip(cell[:, 0], 0, grid.nx - 1), np.clip(cell[:, 1], 0, grid.ny - 1)
    bad = red[k, ci, cj] | red[k + 1, ci, cj] | ~inside
    return int(bad.sum())


def test_passes_through_cell_centres_at_plan_steps():
    plan = [[3, 0, 0], [4, 1, 0], [5, 2, 1], [6, 2, 2]]
    traj = build_trajectory(plan, GRID, no_red(), limits=EASY)
    assert traj.start_s == 30.0 and traj.end_s == 60.0
    assert_allclose(traj.position([30.0, 40.0, 50.0, 60.0]), [[5, 5], [15, 5], [25, 15], [25, 25]])
    assert_allclose(traj.step_times_s, [30.0, 40.0, 50.0, 60.0])


def test_catmull_rom_velocity_at_knots_and_rest_at_the_ends():
    plan = [[0, 0, 0], [1, 1, 0], [2, 2, 1], [3, 2, 2]]
    traj = build_trajectory(plan, GRID, no_red(), limits=EASY, tangents="catmull-rom")
    # v_1 = (c_2 - c_0) / (t_2 - t_0) = ((25, 15) - (5, 5)) / 20 s = (1, 0.5) m/s
    assert_allclose(traj.velocity([10.0]), [[1.0, 0.5]])
    assert_allclose(traj.velocity([0.0, 30.0]), 0.0, atol=1e-12)


def test_spline_velocity_by_hand_and_continuous_acceleration():
    # Three collinear centres 10 m apart, h = 10 s, rest at both ends. The C² condition at the middle
    # knot, 2 (1/h + 1/h) v_1 = 3 (Δ/h² + Δ/h²), gives v_1 = 1.5 Δ / h = 1.5 m/s (Catmull-Rom: 1.0).
    plan = [[0, 0, 0], [1, 1, 0], [2, 2, 0]]
    traj = build_trajectory(plan, GRID, no_red(), limits=EASY)
    assert_allclose(traj.velocity([10.0]), [[1.5, 0.0]])
    wiggly = [[0, 0, 0], [1, 1, 1], [2, 3, 1], [3, 3, 3], [4, 2, 4], [5, 2, 4]]
    lim = DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0)
    traj = build_trajectory(wiggly, GRID, no_red(), limits=lim)
    inner = traj.knots_s[1:-1]
    assert_allclose(traj.acceleration(inner - 1e-7), traj.acceleration(inner + 1e-7), atol=1e-5)
    # and it is the gentlest: less acceleration energy than Catmull-Rom through the same centres
    cr = build_trajectory(wiggly, GRID, no_red(), limits=lim, tangents="catmull-rom")
    z = dense(traj)
    energy = [np.sum(np.linalg.norm(tr.acceleration(z), axis=1) ** 2) for tr in (traj, cr)]
    assert energy[0] < energy[1]


def test_velocity_is_continuous_across_knots():
    plan = [[0, 0, 0], [1, 1, 1], [2, 3, 1], [3, 3, 3], [4, 2, 4], [5, 2, 4]]
    traj = build_trajectory(plan, GRID, no_red(), limits=DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0))
    inner = traj.knots_s[1:-1]
    eps = 1e-7
    assert_allclose(traj.velocity(inner - eps), traj.velocity(inner + eps), atol=1e-5)
    assert_allclose(traj.position(inner - eps), traj.position(inner + eps), atol=1e-5)


def test_outside_its_span_it_holds_the_end_points():
    traj = build_trajectory([[2, 0, 0], [3, 1, 0]], GRID, no_red(), limits=EASY)
    assert_allclose(traj.position([0.0, 100.0]), [[5, 5], [15, 5]])
    assert_allclose(traj.velocity([0.0, 100.0]), 0.0)
    assert_allclose(traj.acceleration([0.0, 100.0]), 0.0)


def test_speed_limit_violation_names_the_segment_with_the_hand_computed_bound():
    # From rest to rest over L = 20 m in T = 2 s: the cubic peaks at 1.5 L / T = 15 m/s.
    grid = Grid(nx=8, ny=8, n_steps=10, cell_m=10.0, dt_s=2.0)
    plan = [[0, 0, 0], [1, 0, 0], [2, 2, 0], [3, 2, 0]]
    with pytest.raises(InfeasibleTrajectory) as info:
        build_trajectory(plan, grid, no_red(grid), limits=DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=100.0))
    err = info.value
    assert (err.segment, err.step, err.cause) == (1, 1, "speed")
    assert err.value == pytest.approx(15.0) and err.limit == 8.0
    assert "segment 1" in str(err) and "(0, 0)->(2, 0)" in str(err)
    assert isinstance(err, ValueError)


def test_acceleration_limit_violation_with_the_hand_computed_bound():
    # Rest to rest, L = 10 m, T = 10 s: acceleration 6 L / T² = 0.6 m/s² at both ends.
    plan = [[0, 0, 0], [1, 1, 0]]
    with pytest.raises(InfeasibleTrajectory) as info:
        build_trajectory(plan, GRID, no_red(), limits=DesignLimits(design_speed_m_s=5.0, design_accel_m_s2=0.5))
    assert info.value.cause == "accel" and info.value.value == pytest.approx(0.6)
    traj = build_trajectory(plan, GRID, no_red(), limits=DesignLimits(design_speed_m_s=5.0, design_accel_m_s2=0.6))
    assert traj.accel_bound_m_s2 == pytest.approx(0.6)
    assert traj.speed_bound_m_s == pytest.approx(1.5)


def test_jerk_is_checked_only_when_asked():
    plan = [[0, 0, 0], [1, 1, 0]]  # jerk of the rest-to-rest cubic: 12 L / T³ = 0.12 m/s³
    traj = build_trajectory(plan, GRID, no_red(), limits=EASY)
    assert traj.jerk_bound_m_s3 == pytest.approx(0.12)
    with pytest.raises(InfeasibleTrajectory, match="jerk"):
        build_trajectory(plan, GRID, no_red(),
                         limits=DesignLimits(design_speed_m_s=5.0, design_accel_m_s2=2.0, jerk_m_s3=0.1))


def test_jump_over_a_red_cell_is_rerouted_through_free_cells():
    red = no_red()
    red[:, 2, 1] = True
    plan = [[0, 1, 1], [1, 3, 1], [2, 4, 1]]  # l = 2 hop straight over the red cell (2, 1)
    slow = Grid(nx=8, ny=8, n_steps=40, cell_m=10.0, dt_s=20.0)
    traj = build_trajectory(plan, slow, red, limits=DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0))
    assert forbidden_hits(traj, red) == 0
    assert (traj.segment == 0).sum() == 3  # up, across, down: two intermediate destinations
    assert_allclose(traj.position([0.0, 20.0, 40.0]), [[15, 15], [35, 15], [45, 15]])
    # the 40 m detour, stopping at both turns, needs more than 3 m/s² in 10 s
    with pytest.raises(InfeasibleTrajectory, match="detour") as info:
        build_trajectory(plan, GRID, red, limits=DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0))
    assert (info.value.segment, info.value.cause) == (0, "accel")


def test_touching_a_red_corner_counts_as_entering_it():
    red = no_red()
    red[:, 1, 0] = True
    plan = [[0, 0, 0], [1, 1, 1]]  # the diagonal passes through the corner of red cell (1, 0)
    traj = build_trajectory(plan, GRID, red, limits=DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0))
    assert (traj.segment == 0).sum() == 2  # via the free cell (0, 1)
    assert_allclose(traj.position([5.0]), [[5.0, 15.0]])
    assert forbidden_hits(traj, red) == 0


def test_red_at_the_next_step_only_is_also_avoided():
    red = no_red()
    red[1, 1, 0] = True  # red at step 1 only, and a curve from step 0 to step 1 could pass it
    plan = [[0, 0, 0], [1, 1, 1], [2, 2, 1]]
    traj = build_trajectory(plan, GRID, red, limits=DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0))
    assert forbidden_hits(traj, red) == 0


def test_smooth_curve_that_would_clip_red_gets_stops_instead():
    # Catmull-Rom overshoots the corner at (1, 0) towards (2, 0); with (2, 0) red it must stop at the corner.
    red = no_red()
    red[:, 2, 0] = True
    red[:, 2, 1] = False
    plan = [[0, 0, 0], [1, 1, 0], [2, 1, 1], [3, 1, 2]]
    smooth = build_trajectory(plan, GRID, no_red(), limits=EASY)
    assert np.linalg.norm(smooth.velocity([10.0])) > 0
    traj = build_trajectory(plan, GRID, red, limits=EASY)
    assert forbidden_hits(traj, red) == 0


def test_unroutable_red_fails_naming_the_segment():
    red = no_red()
    red[:, 2, :] = True  # a wall across the grid
    plan = [[0, 0, 3], [1, 1, 3], [2, 3, 3]]
    with pytest.raises(InfeasibleTrajectory) as info:
        build_trajectory(plan, GRID, red, limits=DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0))
    assert (info.value.segment, info.value.cause) == (1, "red")
    assert "segment 1" in str(info.value)


def test_tension_zero_stays_on_the_lines_between_centres():
    plan = [[0, 0, 0], [1, 1, 1], [2, 2, 1], [3, 3, 3]]
    traj = build_trajectory(plan, GRID, no_red(), limits=DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0),
                            tension=0.0)
    centres = GRID.cell_center_enu(np.array(plan)[:, 1:])
    z = dense(traj, 301)
    p = traj.position(z)
    j = np.clip(np.floor(GRID.time_to_step(z)).astype(int), 0, 2)
    a, b = centres[j], centres[j + 1]
    cross = (b - a)[:, 0] * (p - a)[:, 1] - (b - a)[:, 1] * (p - a)[:, 0]
    assert_allclose(cross, 0.0, atol=1e-9)


def test_tolerance_is_validated_and_met():
    build_trajectory([[0, 0, 0], [1, 1, 0]], GRID, no_red(), limits=EASY, tolerance_m=5.0)
    with pytest.raises(TrajectoryError, match="tolerance_m"):
        build_trajectory([[0, 0, 0], [1, 1, 0]], GRID, no_red(), limits=EASY, tolerance_m=5.1)


@pytest.mark.parametrize(
    ("plan", "match"),
    [
        ([[0, 0, 0]], r"shape \(g\+1, 3\)"),
        ([[0, 0, 0], [2, 1, 0]], "consecutive"),
        ([[0, 0, 0], [1, 8, 0]], "outside"),
        ([[39, 0, 0], [40, 0, 0]], "leave the grid"),
        ([[0, 0, 0], [1, 0.5, 0]], "integers"),
    ],
)
def test_plan_validation(plan, match):
    with pytest.raises(TrajectoryError, match=match):
        validate_plan(plan, GRID)


def test_plan_validation_red_and_l():
    red = no_red()
    red[1, 1, 0] = True
    with pytest.raises(TrajectoryError, match="row 1 .* red"):
        validate_plan([[0, 0, 0], [1, 1, 0]], GRID, red)
    with pytest.raises(TrajectoryError, match="l = 2"):
        validate_plan([[0, 0, 0], [1, 2, 1]], GRID, l_cells=2)
    with pytest.raises(TrajectoryError, match="shape"):
        build_trajectory([[0, 0, 0], [1, 1, 0]], GRID, np.zeros((3, 3, 3), bool), limits=EASY)


def test_limits_from_ardupilot_parameters():
    d = DesignLimits.from_vehicle(VehicleLimits(speed_m_s=5.0, accel_m_s2=1.0), speed_fraction=0.9)
    assert (d.design_speed_m_s, d.design_accel_m_s2) == (4.5, 0.5)
    assert DesignLimits.from_vehicle(VehicleLimits(speed_m_s=5.0)).design_speed_m_s == 4.0  # DESIGN_FRACTION
    with pytest.raises(TrajectoryError, match="strictly"):
        DesignLimits.from_vehicle(VehicleLimits(), speed_fraction=1.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(TrajectoryError, match="accel_m_s2 must be positive"):
            VehicleLimits(accel_m_s2=bad)


def test_bundle_matches_each_trajectory():
    plans = [[[0, 0, 0], [1, 1, 0], [2, 2, 0]], [[5, 4, 4], [6, 4, 3]], [[1, 7, 7], [2, 6, 6], [3, 6, 5], [4, 6, 4]]]
    trajs = [build_trajectory(p, GRID, no_red(), limits=EASY) for p in plans]
    bundle = TrajectoryBundle(trajs)
    for z in ([3.0, 52.0, 17.5], [-5.0, 100.0, 10.0], [20.0, 60.0, 40.0]):
        for name in ("position", "velocity", "acceleration"):
            got = getattr(bundle, name)(z)
            want = np.array([getattr(t, name)([zz])[0] for t, zz in zip(trajs, z)])
            assert_allclose(got, want, atol=1e-12)
    with pytest.raises(TrajectoryError, match=r"shape \(3,\)"):
        bundle.position([1.0, 2.0])


# -- property tests over random plans --------------------------------------------------------------
MOVES = [(di, dj) for di in (-2, -1, 0, 1, 2) for dj in (-2, -1, 0, 1, 2) if di * di + dj * dj <= 4]


@st.composite
def plans_and_red(draw, with_red: bool):
    grid = Grid(nx=10, ny=10, n_steps=30, cell_m=10.0, dt_s=10.0)
    n = draw(st.integers(2, 12))
    k0 = draw(st.integers(0, 30 - n))
    i, j = draw(st.integers(0, 9)), draw(st.integers(0, 9))
    rows = [(k0, i, j)]
    for k in range(1, n):
        di, dj = draw(st.sampled_from(MOVES))
        i, j = int(np.clip(i + di, 0, 9)), int(np.clip(j + dj, 0, 9))
        rows.append((k0 + k, i, j))
    red = np.zeros(grid.shape, dtype=bool)
    if with_red:
        for _ in range(draw(st.integers(0, 15))):
            ri, rj = draw(st.integers(0, 9)), draw(st.integers(0, 9))
            ka = draw(st.integers(0, 29))
            red[ka : ka + draw(st.integers(1, 30)), ri, rj] = True
        plan = np.array(rows)
        red[plan[:, 0], plan[:, 1], plan[:, 2]] = False  # a planner never reserves a red cell
    return grid, np.array(rows), red


LIMITS = DesignLimits(design_speed_m_s=8.0, design_accel_m_s2=3.0)


def check_guarantees(traj, grid, plan, red, limits):
    z = dense(traj, 6001)
    speed = np.linalg.norm(traj.velocity(z), axis=1)
    accel = np.linalg.norm(traj.acceleration(z), axis=1)
    assert speed.max() <= limits.design_speed_m_s * (1 + 1e-9)
    assert accel.max() <= limits.design_accel_m_s2 * (1 + 1e-9)
    assert speed.max() <= traj.speed_bound_m_s * (1 + 1e-9)  # the certificate really bounds
    assert accel.max() <= traj.accel_bound_m_s2 * (1 + 1e-9)
    at_steps = grid.enu_to_cell(traj.position(grid.step_time_s(plan[:, 0])))
    assert np.array_equal(at_steps, plan[:, 1:])
    assert forbidden_hits(traj, red) == 0
    inner = traj.knots_s[1:-1]
    assert_allclose(traj.velocity(inner - 1e-7), traj.velocity(inner + 1e-7), atol=1e-4)
    # each piece lies in the bounding box of its own control points (convex hull)
    for piece in range(traj.control_m.shape[0]):
        zz = np.linspace(traj.knots_s[piece], traj.knots_s[piece + 1], 50)
        p = traj.position(zz)
        c = traj.control_m[piece]
        assert np.all(p >= c.min(axis=0) - 1e-9) and np.all(p <= c.max(axis=0) + 1e-9)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plans_and_red(with_red=False), st.sampled_from(["spline", "catmull-rom"]))
def test_random_plans_without_red_always_build_and_obey_limits(case, tangents):
    grid, plan, red = case
    traj = build_trajectory(plan, grid, red, limits=LIMITS, tangents=tangents)
    check_guarantees(traj, grid, plan, red, LIMITS)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plans_and_red(with_red=True), st.sampled_from(["spline", "catmull-rom"]))
def test_random_plans_with_red_never_enter_red_or_break_limits(case, tangents):
    grid, plan, red = case
    try:
        traj = build_trajectory(plan, grid, red, limits=LIMITS, tangents=tangents)
    except InfeasibleTrajectory as err:
        assert 0 <= err.segment < len(plan) - 1 and err.cause in {"red", "speed", "accel"}
        assert err.step == plan[err.segment, 0]
        event(f"infeasible: {err.cause}")
        return
    event("built with a detour" if len(traj.segment) > len(plan) - 1 else "built")
    check_guarantees(traj, grid, plan, red, LIMITS)
