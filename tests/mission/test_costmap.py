"""Capacity (1), demand (2)-(3), congestion (4) and the RFTT cost map (5) on hand-checkable grids."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.airspace import Airspace, Zone, capacity, congestion, demand
from mission.costmap import CostMap, Mode, brute_force_repulsion, full_repulsion, kernel, repulsion_source
from mission.errors import GridError, ScenarioError
from mission.grid import Grid
from mission.params import CostParams

G, Y, R = Zone.GREEN, Zone.YELLOW, Zone.RED


def test_capacity_follows_equation_1_with_rho_array() -> None:
    zones = np.array([[[G, Y, R], [Y, Y, G]]], dtype=np.uint8)
    rho = np.array([[[0, 1, 2], [2, 0, 1]]])
    assert capacity(zones, rho, 2).tolist() == [[[2, 1, 0], [2, 0, 2]]]


def test_capacity_rejects_rho_above_q_max() -> None:
    with pytest.raises(GridError, match="rho"):
        capacity(np.zeros((1, 1, 1), np.uint8), 3, 2)


def test_demand_counts_plans_per_cell_and_time() -> None:
    g = Grid(3, 3, 4)
    plans = [np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2]]), np.array([[1, 1, 1], [2, 1, 2]])]
    d = demand(g, plans)
    assert d[1, 1, 1] == 2 and d[0, 0, 0] == 1 and d[2, 2, 2] == 1 and d[2, 1, 2] == 1
    assert d.sum() == 5


def test_congestion_values_by_hand() -> None:
    # tanh((d + eps1) / (q + eps2)) with Table I epsilons
    assert congestion(1, 2) == pytest.approx(math.tanh(1.1 / 2.000001), rel=1e-15)
    assert congestion(0, 0) == 1.0  # red: exactly 1.0 in float64 (docs/architecture.md)
    k = congestion(np.arange(5), 2)
    assert np.all(np.diff(k) > 0)  # increasing in d
    assert np.all(np.diff(congestion(1, np.arange(1, 5))) < 0)  # decreasing in q


def test_airspace_add_and_abort_restore_demand() -> None:
    g = Grid(4, 4, 5)
    a = Airspace(g, np.zeros((4, 4), np.uint8), rho=1, q_max=2)
    plan = np.array([[0, 0, 0], [1, 1, 0], [2, 2, 0]])
    a.add_plan(plan)
    a.add_plan(plan)
    assert a.d[1, 1, 0] == 2
    a.add_plan(plan, -1)  # Algorithm 1 line 10 (abort)
    assert a.d.sum() == 3
    a.add_plan(plan, -1)
    with pytest.raises(GridError, match="no demand"):
        a.add_plan(plan, -1)
    assert a.d.sum() == 0


def test_kernel_shape_for_table_1() -> None:
    w_t, w_s = kernel(CostParams(m=3))
    assert w_t.tolist() == pytest.approx([0.512, 0.64, 0.8, 1.0, 0.8, 0.64, 0.512])
    assert kernel(CostParams())[0].tolist() == pytest.approx([0.8, 1.0, 0.8])  # our default m = 1
    assert w_s.shape == (7, 7)
    assert np.count_nonzero(w_s) == 37  # offsets with dx² + dy² <= 10
    assert w_s[3, 3] == 2.0 and w_s[4, 3] == 1.0 and w_s[6, 4] == pytest.approx(2 / 11)
    assert w_s[6, 5] == 0.0  # 9 + 4 > 10


def test_repulsion_single_source_by_hand() -> None:
    # One unit source at (t=2, x=(2,2)) in a 5x5x5 field: C_rep(t, x) = γ^|t-2| k_rep / (|x - χ|² + δ)
    p = CostParams(m=1, lam=2.0)
    f = np.zeros((5, 5, 5))
    f[2, 2, 2] = 1.0
    c = full_repulsion(f, p)
    assert c[2, 2, 2] == pytest.approx(2.0)
    assert c[3, 3, 2] == pytest.approx(0.8 * 2 / 2)
    assert c[1, 3, 3] == pytest.approx(0.8 * 2 / 3)
    assert c[0, 2, 2] == 0.0  # |t - τ| = 2 > m
    assert c[2, 4, 2] == 0.0  # |x - χ|² = 4 > λ


@pytest.mark.parametrize("seed", range(3))
def test_full_repulsion_equals_brute_force_triple_sum(seed: int) -> None:
    rng = np.random.default_rng(seed)
    g = Grid(6, 5, 7)
    a = Airspace(g, rng.integers(0, 3, (6, 5)), rho=1, q_max=2)
    for _ in range(6):
        k0 = int(rng.integers(0, 4))
        n = int(rng.integers(1, 4))
        a.add_plan(np.stack([np.arange(k0, k0 + n), rng.integers(0, 6, n), rng.integers(0, 5, n)], axis=1))
    p = CostParams()
    f = repulsion_source(a.d, a.q, p)
    bf = brute_force_repulsion(f, p)
    np.testing.assert_allclose(CostMap(a, p).c_rep, bf, rtol=1e-12)


def test_red_cell_repulsion_is_bounded() -> None:
    p = CostParams(red_repulsion=3.0)
    f = repulsion_source(np.zeros((1, 1, 2)), np.array([[[0, 2]]]), p)
    assert f[0, 0, 0] == 3.0  # red: the documented bound instead of κ/(1-κ) = ∞
    assert f[0, 0, 1] == pytest.approx(math.tanh(0.1 / 2.000001) / (1 - math.tanh(0.1 / 2.000001)))
    # a non-red cell whose κ rounds to 1.0 (d >> q) stays finite through kappa_clip
    big = repulsion_source(np.array([[[1000]]]), np.array([[[1]]]), p)
    assert np.isfinite(big).all() and big[0, 0, 0] == pytest.approx(p.kappa_clip / (1 - p.kappa_clip))
    g = Grid(9, 9, 3)
    zones = np.zeros((9, 9), np.uint8)
    zones[4, 4] = R
    c = CostMap(Airspace(g, zones, rho=1, q_max=2), p).c_rep
    c_green = CostMap(Airspace(g, np.zeros((9, 9), np.uint8), rho=1, q_max=2), p).c_rep
    assert np.isfinite(c).all()
    # by hand: the red cell adds (3 - f_green) · k_rep/(1 + δ) · (γ + 1 + γ) at its neighbour, mid-step
    f_green = math.tanh(0.1 / 2.000001) / (1 - math.tanh(0.1 / 2.000001))
    assert c[1, 4, 5] - c_green[1, 4, 5] == pytest.approx((3.0 - f_green) * 1.0 * 2.6, rel=1e-12)
    assert c[1, 0, 0] == c_green[1, 0, 0]  # out of reach (|x - χ|² = 32 > λ)
    # and with the literal κ (no clip) it would be infinite
    with np.errstate(divide="ignore"):
        k = congestion(0, 0)
        assert np.isinf(k / (1 - k))


def test_kappa_clip_must_be_below_one() -> None:
    with pytest.raises(ScenarioError, match="kappa_clip"):
        CostParams(kappa_clip=1.0)
    with pytest.raises(ScenarioError, match="red_repulsion"):
        CostParams(red_repulsion=-1.0)


@pytest.mark.parametrize("mode", list(Mode))
def test_incremental_update_equals_full_recompute(mode: Mode) -> None:
    rng = np.random.default_rng(7)
    g = Grid(12, 10, 40)
    zones = rng.choice([G, Y, R], size=(12, 10), p=[0.6, 0.3, 0.1])
    cm = CostMap(Airspace(g, zones, rho=1, q_max=2), mode=mode)
    plans = []
    for _ in range(40):
        k0 = int(rng.integers(0, 30))
        n = int(rng.integers(1, 10))
        cells = np.stack([np.arange(k0, k0 + n), rng.integers(0, 12, n), rng.integers(0, 10, n)], axis=1)
        cm.add_plan(cells)
        plans.append(cells)
    for cells in plans[::3]:
        cm.remove_plan(cells)
    incremental = cm.c_rep.copy()
    cm.recompute()
    np.testing.assert_allclose(incremental, cm.c_rep, rtol=1e-9, atol=0)


def test_incremental_stamp_touches_only_the_influence_region() -> None:
    g = Grid(20, 20, 50)
    cm = CostMap(Airspace(g, np.zeros((20, 20), np.uint8), rho=1, q_max=2))
    before = cm.c_rep.copy()
    cm.add_plan(np.array([[10, 5, 5], [11, 6, 6]]))
    changed = np.argwhere(cm.c_rep != before)
    assert changed[:, 0].min() == 10 - 1 and changed[:, 0].max() == 11 + 1  # m = 1
    assert changed[:, 1].min() == 5 - 3 and changed[:, 1].max() == 6 + 3  # r = floor(√10)


def test_modes_differ_as_documented() -> None:
    g = Grid(8, 8, 20)
    zones = np.zeros((8, 8), np.uint8)
    plan = np.array([[5, 4, 4], [6, 4, 4]])
    maps = {}
    for mode in Mode:
        cm = CostMap(Airspace(g, zones, rho=1, q_max=2), mode=mode)
        base = cm.c_rep.copy()
        cm.add_plan(plan)
        maps[mode] = cm.c_rep - base
    assert np.all(maps[Mode.ZONES_ONLY] == 0)  # no demand awareness
    assert maps[Mode.RFTT][5, 4, 4] > 0 and maps[Mode.RFTT][15, 4, 4] == 0  # local in time
    tc = maps[Mode.TIME_COLLAPSED]
    assert tc[15, 4, 4] > 0  # every step sees the demand, two cell-steps summed into D(x) = 2
    assert tc[15, 4, 4] == pytest.approx(tc[5, 4, 4], rel=1e-12)  # and sees it the same in time
    assert tc[5, 4, 4] > maps[Mode.RFTT][5, 4, 4]


def test_zone_update_makes_cells_red_and_updates_incrementally() -> None:
    g = Grid(10, 10, 30)
    zones = np.zeros((10, 10), np.uint8)
    cm = CostMap(Airspace(g, zones, rho=1, q_max=2))
    cm.add_plan(np.array([[3, 2, 2], [4, 3, 3]]))
    new = np.broadcast_to(zones, g.shape).copy()
    new[10:20, 5:7, 5:7] = R  # a temporary red zone
    cm.set_zones(new)
    assert cm.airspace.q[15, 5, 5] == 0 and cm.airspace.q[25, 5, 5] == 2
    assert not cm.airspace.static_zones
    inc = cm.c_rep.copy()
    cm.recompute()
    np.testing.assert_allclose(inc, cm.c_rep, rtol=1e-9)
