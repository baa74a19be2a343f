"""de Casteljau against the Bernstein form, hodographs, splitting, the convex-hull property."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose

from mission.bezier import bernstein, de_casteljau, derivative, hodograph, split
from mission.errors import BezierError

finite = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)
controls = st.integers(1, 8).flatmap(
    lambda n: st.integers(1, 3).flatmap(lambda d: arrays(np.float64, (n, d), elements=finite))
)
params = st.floats(0.0, 1.0)


@settings(max_examples=200, deadline=None)
@given(controls, st.lists(params, min_size=1, max_size=5))
def test_de_casteljau_matches_bernstein_form(ctrl, ts):
    assert_allclose(de_casteljau(ctrl, ts), bernstein(ctrl, ts), atol=1e-9 * (1 + np.abs(ctrl).max()))


@given(controls)
def test_curve_interpolates_its_end_control_points(ctrl):
    ends = de_casteljau(ctrl, [0.0, 1.0])
    assert_allclose(ends, ctrl[[0, -1]], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(controls, st.lists(params, min_size=1, max_size=5))
def test_convex_hull_property_bounding_box(ctrl, ts):
    pts = de_casteljau(ctrl, ts)
    tol = 1e-9 * (1 + np.abs(ctrl).max())
    assert np.all(pts >= ctrl.min(axis=0) - tol) and np.all(pts <= ctrl.max(axis=0) + tol)


def test_cubic_derivatives_by_hand():
    # x(s) = s^3 has Bernstein control points 0, 0, 0, 1: x' = 3 s^2, x'' = 6 s, x''' = 6.
    ctrl = [[0.0], [0.0], [0.0], [1.0]]
    s = np.array([0.0, 0.5, 1.0])
    assert_allclose(de_casteljau(ctrl, s)[:, 0], s**3)
    assert_allclose(derivative(ctrl, s)[:, 0], 3 * s**2)
    assert_allclose(derivative(ctrl, s, order=2)[:, 0], 6 * s)
    assert_allclose(derivative(ctrl, s, order=3)[:, 0], [6.0, 6.0, 6.0])
    assert_allclose(derivative(ctrl, s, order=4)[:, 0], 0.0)
    assert_allclose(derivative(ctrl, s, order=0), de_casteljau(ctrl, s))


@settings(max_examples=100, deadline=None)
@given(controls, params)
def test_derivative_matches_central_difference(ctrl, t):
    t = float(np.clip(t, 1e-3, 1 - 1e-3))
    h = 1e-6
    fd = (bernstein(ctrl, t + h) - bernstein(ctrl, t - h)) / (2 * h)
    assert_allclose(derivative(ctrl, t), fd, atol=1e-4 * (1 + np.abs(ctrl).max()) * len(ctrl) ** 2)


def test_hodograph_of_a_line_is_constant():
    assert_allclose(hodograph([[0.0, 0.0], [3.0, 6.0]]), [[3.0, 6.0]])
    assert_allclose(hodograph([[1.0, 1.0]]), [[0.0, 0.0]])


@settings(max_examples=100, deadline=None)
@given(controls, st.floats(0.01, 0.99), params)
def test_split_halves_reparameterise_the_curve(ctrl, t, u):
    left, right = split(ctrl, t)
    assert left.shape == right.shape == ctrl.shape
    tol = 1e-8 * (1 + np.abs(ctrl).max())
    assert_allclose(de_casteljau(left, u), de_casteljau(ctrl, t * u), atol=tol)
    assert_allclose(de_casteljau(right, u), de_casteljau(ctrl, t + (1 - t) * u), atol=tol)


@pytest.mark.parametrize("batch", [(), (3,), (2, 4)])
@pytest.mark.parametrize("n_points", [1, 2, 5])
def test_batch_shapes(batch, n_points):
    rng = np.random.default_rng(1)
    ctrl = rng.normal(size=batch + (4, 2))
    t = rng.uniform(size=batch)
    assert de_casteljau(ctrl, t).shape == batch + (2,)
    single = rng.normal(size=(4, 2))
    assert de_casteljau(single, np.linspace(0, 1, n_points)).shape == (n_points, 2)
    left, right = split(ctrl, t)
    assert left.shape == right.shape == batch + (4, 2)
    # batched evaluation equals curve-by-curve evaluation
    flat, tf = ctrl.reshape(-1, 4, 2), t.reshape(-1)
    one_by_one = np.array([de_casteljau(c, tt) for c, tt in zip(flat, tf)])
    assert_allclose(de_casteljau(ctrl, t).reshape(-1, 2), one_by_one)


def test_validation_names_the_shape():
    with pytest.raises(BezierError, match=r"\(\.\.\., n\+1, d\).*\(3,\)"):
        de_casteljau([1.0, 2.0, 3.0], 0.5)
    with pytest.raises(ValueError, match="does not broadcast"):
        de_casteljau(np.zeros((3, 4, 2)), [0.1, 0.2])
    with pytest.raises(BezierError, match="non-finite"):
        bernstein([[0.0], [np.nan]], 0.5)
    with pytest.raises(BezierError, match="order"):
        derivative([[0.0], [1.0]], 0.5, order=-1)
