"""The time-critical law (10), the abort rule (9), neighbour sets, and the controller's life cycle."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from mission.errors import ControlError
from mission.grid import Grid
from mission.timecritical import (
    ControllerParams,
    ControllerState,
    OpStatus,
    TimeCriticalController,
    abort_exceeded,
    law_terms,
    neighbour_matrix,
)
from mission.trajectory import DesignLimits, TrajectoryBundle, build_trajectory
from mission.vehicle import RATE_MAX, VehicleLimits

GRID = Grid(nx=12, ny=12, n_steps=40, cell_m=10.0, dt_s=10.0)
LIMITS = DesignLimits(design_speed_m_s=5.0, design_accel_m_s2=2.0)
RED = np.zeros(GRID.shape, dtype=bool)
PLANS = [
    [[0, 0, 0], [1, 1, 0], [2, 2, 0], [3, 3, 0], [4, 4, 0], [5, 5, 0]],
    [[0, 0, 1], [1, 1, 1], [2, 2, 1], [3, 3, 1], [4, 4, 1], [5, 5, 1]],
    [[1, 0, 2], [2, 1, 2], [3, 2, 2], [4, 3, 2], [5, 4, 2], [6, 5, 2]],
    [[0, 11, 11], [1, 10, 11], [2, 9, 11]],
]


def controller(params: ControllerParams, plans=PLANS) -> TimeCriticalController:
    bundle = TrajectoryBundle([build_trajectory(p, GRID, RED, limits=LIMITS) for p in plans])
    return TimeCriticalController(bundle, neighbour_matrix(plans, r_cells=1, m_steps=1), params)


def terms(**kw):
    base = dict(
        zeta_s=[10.0], rate=[1.0], t_s=10.0, dp_dzeta_m_s=[[4.0, 0.0]], position_error_m=[[0.0, 0.0]],
        adjacency=[[False]], params=ControllerParams(a=0.3, b=1.0, c=0.25, delta_v=0.1),
    )
    base.update(kw)
    return law_terms(base.pop("zeta_s"), base.pop("rate"), base.pop("t_s"), **base)


def test_on_schedule_every_term_vanishes():
    t = terms()
    for name in ("rate", "schedule", "consensus", "position"):
        assert_allclose(getattr(t, name), 0.0)


def test_rate_term_sign_and_size():
    # running 20 % fast: −b (ζ̇ − 1) = −1 · 0.2
    assert_allclose(terms(rate=[1.2]).rate, [-0.2])
    assert_allclose(terms(rate=[0.5]).rate, [0.5])


def test_schedule_term_sign_and_size():
    # two seconds ahead of the plan clock: −c (ζ − t) = −0.25 · 2
    assert_allclose(terms(zeta_s=[12.0]).schedule, [-0.5])
    assert_allclose(terms(zeta_s=[7.0]).schedule, [0.75])
    assert_allclose(terms(zeta_s=[12.0], params=ControllerParams(c=0.0)).schedule, [0.0])


def test_consensus_term_sign_and_size():
    # op 0 is 1 s ahead of its neighbour op 1: −a Σ (ζ_0 − ζ_1) = −0.3 for op 0, +0.3 for op 1
    t = terms(
        zeta_s=[11.0, 10.0, 50.0], rate=[1.0, 1.0, 1.0], dp_dzeta_m_s=np.zeros((3, 2)),
        position_error_m=np.zeros((3, 2)), adjacency=[[0, 1, 0], [1, 0, 0], [0, 0, 0]],
    )
    assert_allclose(t.consensus, [-0.3, 0.3, 0.0])
    # an inactive neighbour does not count
    t = terms(
        zeta_s=[11.0, 10.0], rate=[1.0, 1.0], dp_dzeta_m_s=np.zeros((2, 2)), position_error_m=np.zeros((2, 2)),
        adjacency=[[0, 1], [1, 0]], active=[True, False],
    )
    assert_allclose(t.consensus, [0.0, 0.0])


def test_position_term_sign_and_size():
    # desired point 2 m ahead of the vehicle along p' = (4, 0): ᾱ = 4·2 / (4 + 0.1); the term is −ᾱ
    t = terms(position_error_m=[[2.0, 0.0]])
    assert_allclose(t.position, [-8.0 / 4.1])
    # vehicle ahead of its point: virtual time speeds up
    assert terms(position_error_m=[[-2.0, 0.0]]).position[0] > 0
    # purely cross-track error does not change the pace
    assert_allclose(terms(position_error_m=[[0.0, 3.0]]).position, [0.0])
    # hovering point (p' = 0): ᾱ = 0 whatever the error, thanks to δ_v > 0
    assert_allclose(terms(dp_dzeta_m_s=[[0.0, 0.0]], position_error_m=[[5.0, 5.0]]).position, [0.0])


def test_total_is_the_sum_of_equation_10():
    t = terms(zeta_s=[9.0], rate=[1.1], position_error_m=[[1.0, 1.0]])
    assert_allclose(t.total, [-0.1 + 0.25 + 0.0 - 4.0 / 4.1])


def test_law_input_validation():
    with pytest.raises(ControlError, match=r"position_error_m must have shape \(1, 2\)"):
        terms(position_error_m=[[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="finite"):
        terms(position_error_m=[[np.nan, 0.0]])


def test_abort_rule_boundary():
    assert abort_exceeded([95.0, 105.0], 100.0, 5.0).tolist() == [False, False]  # |ζ − t| = θ: not exceeded
    assert abort_exceeded([np.nextafter(95.0, 0), np.nextafter(105.0, 200)], 100.0, 5.0).tolist() == [True, True]


def active_state(ctl, zeta, rate=None):
    n = ctl.n_ops
    return ControllerState(
        np.asarray(zeta, float), np.ones(n) if rate is None else np.asarray(rate, float),
        np.full(n, OpStatus.ACTIVE, dtype=np.int8),
    )


def test_controller_aborts_exactly_past_theta():
    ctl = controller(ControllerParams(theta_s=5.0), PLANS[:1])
    t = 30.0
    for zeta, expect in ((t - 5.0, False), (np.nextafter(t - 5.0, 0), True), (t + 5.0, False), (t + 5.000001, True)):
        state = active_state(ctl, [zeta])
        y = ctl.trajectories.position([zeta])
        new, cmd = ctl.step(state, t_s=t, control_dt_s=0.5, positions_m=y)
        assert bool(new.status[0] == OpStatus.ABORTED) is expect
        assert len(cmd.aborts) == int(expect)
        if expect:
            ab = cmd.aborts[0]
            assert ab.op == 0 and ab.zeta_s == zeta and ab.theta_s == 5.0
            assert "exceeds θ = 5 s" in ab.reason and "(9)" in ab.reason
            assert new.zeta_s[0] == zeta  # an aborted operation stops integrating
            assert_allclose(cmd.velocity_m_s, 0.0)  # and is told to hold


def test_fixed_point_on_schedule_gives_no_correction():
    ctl = controller(ControllerParams(a=0.5, b=1.0, c=0.25, delta_v=0.1))
    state = ctl.initial_state()
    dt = 0.5
    for k in range(int(70 / dt)):
        t = k * dt
        state_zeta = np.where(state.status == OpStatus.ACTIVE, state.zeta_s, t)
        y = ctl.trajectories.position(state_zeta)  # every vehicle exactly on its desired point
        state, cmd = ctl.step(state, t_s=t, control_dt_s=dt, positions_m=y)
        active = cmd.status == OpStatus.ACTIVE
        assert_allclose(cmd.zeta_accel, 0.0, atol=1e-12)
        assert_allclose(cmd.rate[active], 1.0)
        assert_allclose(cmd.zeta_s[active], t, atol=1e-9)
        assert_allclose(cmd.position_m[active], y[active])
        assert not cmd.aborts
    assert np.all(state.status == OpStatus.DONE)


def test_life_cycle_pending_active_done():
    ctl = controller(ControllerParams(), PLANS[2:3])  # starts at step 1 = 10 s, ends at 60 s
    state = ctl.initial_state()
    assert state.status[0] == OpStatus.PENDING and state.zeta_s[0] == 10.0
    state, cmd = ctl.step(state, t_s=5.0, control_dt_s=1.0, positions_m=[[np.nan, np.nan]])
    assert cmd.status[0] == OpStatus.PENDING
    assert_allclose(cmd.position_m, [[5.0, 25.0]])  # the start point, to hover at
    state, cmd = ctl.step(state, t_s=10.0, control_dt_s=1.0, positions_m=[[5.0, 25.0]])
    assert cmd.status[0] == OpStatus.ACTIVE and cmd.zeta_s[0] == 10.0 and state.zeta_s[0] == pytest.approx(11.0)
    with pytest.raises(ControlError, match="operation 0 is active"):
        ctl.step(state, t_s=11.0, control_dt_s=1.0, positions_m=[[np.nan, 0.0]])


def run_with_hold(params: ControllerParams, hold=(12.0, 20.0), dt=0.25, t_end=40.0):
    """Perfect trackers except op 0, which is frozen in place during ``hold``; returns t − ζ."""
    plans = PLANS[:3]
    bundle = TrajectoryBundle([build_trajectory(p, GRID, RED, limits=LIMITS) for p in plans])
    ctl = TimeCriticalController(bundle, neighbour_matrix(plans, r_cells=2, m_steps=1), params)
    state = ctl.initial_state()
    y = ctl.trajectories.position(state.zeta_s)
    lag = []
    for k in range(int(t_end / dt)):
        t = k * dt
        state, cmd = ctl.step(state, t_s=t, control_dt_s=dt, positions_m=y)
        lag.append(np.where(cmd.status == OpStatus.ACTIVE, t - cmd.zeta_s, np.nan))
        frozen = y[0].copy()
        y = ctl.trajectories.position(state.zeta_s)  # where a perfect tracker is at t + dt
        if hold[0] <= t < hold[1]:
            y[0] = frozen
    return np.array(lag)


def test_position_term_makes_the_desired_point_wait_for_a_held_vehicle():
    lag = run_with_hold(ControllerParams(a=0.0, c=0.0, theta_s=100.0))
    assert np.nanmax(lag[:, 0]) > 2.0  # ζ_0 fell behind t while the vehicle was held
    assert np.nanmax(np.abs(lag[:, 1:])) < 1e-9  # with a = 0 the others do not notice


def test_consensus_spreads_a_delay_to_neighbours():
    a0 = run_with_hold(ControllerParams(a=0.0, c=0.25, theta_s=100.0))
    a1 = run_with_hold(ControllerParams(a=0.5, c=0.25, theta_s=100.0))
    assert np.nanmax(a1[:, 1]) > 0.3 and np.nanmax(a1[:, 2]) > 0.1  # neighbours slow down with op 0
    assert np.nanmax(a1[:, 0]) < np.nanmax(a0[:, 0])  # and op 0's own lag is smaller: the delay is shared


def test_schedule_term_recovers_the_plan_clock_after_a_delay():
    verbatim = run_with_hold(ControllerParams(a=0.0, c=0.0, theta_s=100.0), t_end=50.0)
    anchored = run_with_hold(ControllerParams(a=0.0, c=0.25, theta_s=100.0), t_end=50.0)
    assert verbatim[-1, 0] > 2.0  # the paper's (10) alone keeps the delay
    assert abs(anchored[-1, 0]) < 0.5 * verbatim[-1, 0]


def test_rate_stays_within_its_bounds():
    ctl = controller(ControllerParams(c=5.0, rate_max=1.1, theta_s=100.0), PLANS[:1])
    state = active_state(ctl, [5.0])  # 15 s late at t = 20
    for k in range(20):
        state, cmd = ctl.step(state, t_s=20.0 + k * 0.5, control_dt_s=0.5,
                              positions_m=ctl.trajectories.position(state.zeta_s))
        assert 0.0 <= cmd.rate[0] <= 1.1 + 1e-12
    assert cmd.rate[0] == pytest.approx(1.1)


def test_each_operation_is_capped_by_its_own_vehicle():
    """Vehicle 0 is slow but agile, vehicle 1 fast but sluggish: each operation's rate cap takes its own
    vehicle's speed and acceleration, never the slowest vehicle's speed paired with its acceleration."""
    prm = ControllerParams.for_vehicles([VehicleLimits(speed_m_s=5.0, accel_m_s2=5.0),
                                         VehicleLimits(speed_m_s=10.0, accel_m_s2=1.0)], rate_max=3.0)
    assert prm.rate_max == 3.0 and ControllerParams().rate_max == RATE_MAX == 1.25
    dp = np.array([[4.0, 0.0], [4.0, 0.0]])    # both at 4 m/s of path per plan second, on a straight
    ddp = np.zeros((2, 2))
    assert_allclose(prm.rate_cap(dp, ddp), [1.25, 2.5])  # 5 / 4 and 10 / 4
    dp = np.zeros((2, 2))                      # both in a turn of 1 m/s² of path acceleration
    ddp = np.array([[1.0, 0.0], [1.0, 0.0]])
    assert_allclose(prm.rate_cap(dp, ddp), [np.sqrt(5.0), 1.0])
    picked = prm.select([1])
    assert picked.speed_max_m_s == (10.0,) and picked.accel_max_m_s2 == (1.0,)
    ctl = controller(prm.select([0, 1]), plans=PLANS[:2])
    assert ctl.params.speed_max_m_s == (5.0, 10.0)
    with pytest.raises(ControlError, match="2 per-operation values for 4 operations"):
        controller(prm)
    with pytest.raises(ControlError, match="speed_max_m_s must be"):
        ControllerParams(speed_max_m_s=(5.0, -1.0))


def test_controller_validation():
    ctl = controller(ControllerParams(), PLANS[:2])
    with pytest.raises(ControlError, match=r"positions_m must have shape \(2, 2\)"):
        ctl.step(ctl.initial_state(), t_s=0.0, control_dt_s=0.5, positions_m=[[0.0, 0.0]])
    with pytest.raises(ControlError, match="symmetric"):
        TimeCriticalController(ctl.trajectories, [[False, True], [False, False]], ControllerParams())
    with pytest.raises(ControlError, match="rate_max"):
        ControllerParams(rate_max=0.9)
    with pytest.raises(ValueError, match="theta_s"):
        ControllerParams(theta_s=0.0)


# -- neighbour sets -----------------------------------------------------------------------------------
def brute_neighbours(plans, r, m):
    n = len(plans)
    out = np.zeros((n, n), dtype=bool)
    for a, b in itertools.permutations(range(n), 2):
        for pa in plans[a]:
            for pb in plans[b]:
                if abs(pa[0] - pb[0]) <= m and max(abs(pa[1] - pb[1]), abs(pa[2] - pb[2])) <= r:
                    out[a, b] = True
    return out


def test_neighbours_by_hand():
    # ops 0, 1, 2 fly side by side one row apart (op 2 one step later); op 3 is far away
    nb = neighbour_matrix(PLANS, r_cells=1, m_steps=1)
    assert nb.astype(int).tolist() == [[0, 1, 0, 0], [1, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 0]]
    # op 2 is two rows from op 0: a neighbour only with r = 2
    assert neighbour_matrix(PLANS, r_cells=2, m_steps=1)[0, 2]
    # op 2 at step k is at (k-1, 2), diagonal to op 1 at (k, 1): a neighbour even with m = 0
    nb0 = neighbour_matrix(PLANS, r_cells=1, m_steps=0)
    assert nb0[1, 2] and not neighbour_matrix(PLANS, r_cells=0, m_steps=0)[1, 2]


plan_st = st.lists(
    st.tuples(st.integers(0, 8), st.integers(0, 6), st.integers(0, 6)), min_size=1, max_size=5
).map(lambda rows: [[k, i, j] for k, i, j in rows])


@settings(max_examples=60, deadline=None)
@given(st.lists(plan_st, min_size=1, max_size=5), st.integers(0, 2), st.integers(0, 2))
def test_neighbours_match_brute_force(plans, r, m):
    assert np.array_equal(neighbour_matrix(plans, r_cells=r, m_steps=m), brute_neighbours(plans, r, m))


def test_two_ground_stations_exchanging_zeta_equal_one_controller():
    # Ops 0 and 1 flown by station A, op 2 by station B; each learns the other's ζ(t) every step.
    plans = [PLANS[0], PLANS[1], [[0, 0, 2], [1, 1, 2], [2, 2, 2], [3, 3, 2], [4, 4, 2], [5, 5, 2]]]
    bundle = TrajectoryBundle([build_trajectory(p, GRID, RED, limits=LIMITS) for p in plans])
    adj = neighbour_matrix(plans, r_cells=2, m_steps=1)
    prm = ControllerParams(a=0.5, c=0.25, theta_s=100.0)
    one = TimeCriticalController(bundle, adj, prm)
    a = TimeCriticalController(bundle, adj, prm, remote=[False, False, True])
    b = TimeCriticalController(bundle, adj, prm, remote=[True, True, False])
    s1, sa, sb = one.initial_state(), a.initial_state(), b.initial_state()
    assert sa.status.tolist() == [OpStatus.PENDING, OpStatus.PENDING, OpStatus.REMOTE]
    dt = 0.25
    y = bundle.position(s1.zeta_s)

    def report(state):
        return np.where(state.status == OpStatus.ACTIVE, state.zeta_s, np.nan)

    for k in range(int(45 / dt)):
        t = k * dt
        ra, rb = report(sb), report(sa)  # what each station hears from the other
        s1, c1 = one.step(s1, t_s=t, control_dt_s=dt, positions_m=y)
        sa, ca = a.step(sa, t_s=t, control_dt_s=dt, positions_m=np.where([[1], [1], [0]], y, np.nan), remote_zeta_s=ra)
        sb, cb = b.step(sb, t_s=t, control_dt_s=dt, positions_m=np.where([[0], [0], [1]], y, np.nan), remote_zeta_s=rb)
        assert_allclose(ca.zeta_s[:2], c1.zeta_s[:2], atol=1e-12)
        assert_allclose(cb.zeta_s[2], c1.zeta_s[2], atol=1e-12)
        assert_allclose(ca.velocity_m_s[:2], c1.velocity_m_s[:2], atol=1e-12)
        assert cb.status[0] == OpStatus.REMOTE and cb.rate[0] == 0.0
        frozen = y[0].copy()
        y = bundle.position(s1.zeta_s)
        if 12.0 <= t < 20.0:
            y[0] = frozen
    assert np.nanmax(np.abs(t - c1.zeta_s)) > 0  # the hold really perturbed the schedule


def test_a_silent_remote_neighbour_does_not_count():
    ctl = controller(ControllerParams(a=0.1, c=0.0, theta_s=100.0), PLANS[:2])
    remote = TimeCriticalController(ctl.trajectories, ctl.adjacency, ctl.params, remote=[False, True])
    state = remote.initial_state()
    y = ctl.trajectories.position([0.0, 0.0])
    _, cmd = remote.step(state, t_s=0.0, control_dt_s=0.5, positions_m=y, remote_zeta_s=[np.nan, -3.0])
    assert cmd.zeta_accel[0] == pytest.approx(-0.1 * (0.0 - (-3.0)))  # −a (ζ_0 − ζ_1) with ζ_1 = −3
    _, cmd = remote.step(state, t_s=0.0, control_dt_s=0.5, positions_m=y, remote_zeta_s=[np.nan, np.nan])
    assert cmd.zeta_accel[0] == 0.0


@settings(max_examples=100, deadline=None)
@given(st.integers(2, 8).flatmap(lambda n: st.tuples(
    st.lists(st.floats(-50, 50), min_size=n, max_size=n),
    st.lists(st.booleans(), min_size=n * n, max_size=n * n),
    st.lists(st.booleans(), min_size=n, max_size=n),
)))
def test_consensus_moves_no_mean_virtual_time(case):
    # With a symmetric N_i the terms −a Σ (ζ_i − ζ_η) cancel in pairs: consensus shifts delays between
    # neighbours but never advances or delays the fleet as a whole.
    zeta, links, active = case
    n = len(zeta)
    adj = np.array(links).reshape(n, n)
    adj = (adj | adj.T) & ~np.eye(n, dtype=bool)
    t = terms(zeta_s=zeta, rate=np.ones(n), dp_dzeta_m_s=np.zeros((n, 2)), position_error_m=np.zeros((n, 2)),
              adjacency=adj, active=active)
    assert abs(t.consensus.sum()) <= 1e-9 * (1 + np.abs(zeta).sum())
    assert np.all(t.consensus[~np.array(active)] == 0)
