"""Bézier curves: vectorised de Casteljau evaluation, hodographs, splitting, Bernstein form.

A Bézier curve of degree ``n`` in ``d`` dimensions is given by its control points
``P_0 .. P_n`` (shape ``(n+1, d)``), and ``B(s) = Σ_k C(n,k) s^k (1-s)^(n-k) P_k`` for
``s ∈ [0, 1]``. Batches of curves carry leading axes: ``(..., n+1, d)``.

Properties this project relies on (Section III-D of the paper, reference [24]):

- **Convex hull**: ``B(s)`` lies in the convex hull of ``P_0 .. P_n`` for every ``s ∈ [0, 1]``,
  hence in their axis-aligned bounding box, so ``max_k ‖P_k‖`` bounds ``‖B(s)‖``.
- **Hodograph**: ``B'(s)`` is the degree ``n-1`` Bézier curve with control points
  ``n (P_{k+1} - P_k)``; applied to the hodograph it bounds speed, applied twice acceleration.
- **Subdivision**: de Casteljau at ``s`` also yields the control points of the two halves
  ``[0, s]`` and ``[s, 1]``; their hulls are tighter, which lets callers certify a curve
  against a region to any precision.

All functions broadcast over the leading batch axes and loop only over the degree.
"""

from __future__ import annotations

from math import comb

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mission.errors import BezierError

__all__ = ["bernstein", "de_casteljau", "derivative", "hodograph", "split"]


def _validate(control: ArrayLike, t: ArrayLike | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    c = np.asarray(control, dtype=np.float64)
    if c.ndim < 2 or c.shape[-2] < 1 or c.shape[-1] < 1:
        raise BezierError(f"control must have shape (..., n+1, d) with n+1 >= 1 and d >= 1, got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise BezierError("control contains non-finite values")
    s = np.asarray(0.0 if t is None else t, dtype=np.float64)
    if not np.all(np.isfinite(s)):
        raise BezierError("t contains non-finite values")
    try:
        np.broadcast_shapes(c.shape[:-2], s.shape)
    except ValueError:
        raise BezierError(
            f"batch shape {c.shape[:-2]} of control (shape {c.shape}) does not broadcast with t of shape {s.shape}"
        ) from None
    return c, s


def _de_casteljau(c: NDArray[np.float64], s: NDArray[np.float64]) -> NDArray[np.float64]:
    shape = np.broadcast_shapes(c.shape[:-2], s.shape)
    b = np.broadcast_to(c, shape + c.shape[-2:])
    w = s.reshape(s.shape + (1, 1))
    for _ in range(c.shape[-2] - 1):
        b = b[..., :-1, :] + w * (b[..., 1:, :] - b[..., :-1, :])
    return b[..., 0, :]


def de_casteljau(control: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
    """Evaluate Bézier curves at parameters ``t`` by de Casteljau's algorithm.

    Parameters
    ----------
    control : (..., n+1, d) float array-like
        Control points; leading axes index a batch of curves.
    t : float array-like, shape broadcastable with ``control.shape[:-2]``
        Curve parameters, normally in ``[0, 1]`` (values outside extrapolate).

    Returns
    -------
    (broadcast(batch, t.shape), d) float ndarray
        Points on the curves.

    Raises
    ------
    BezierError
        If shapes do not fit or values are not finite.

    Examples
    --------
    >>> ctrl = [[0.0, 0.0], [1.0, 2.0], [2.0, 0.0]]
    >>> de_casteljau(ctrl, [0.0, 0.5, 1.0]).tolist()
    [[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]]
    >>> de_casteljau([ctrl, ctrl], [0.5, 1.0]).shape
    (2, 2)
    """
    c, s = _validate(control, t)
    return _de_casteljau(c, s)


def _bernstein(c: NDArray[np.float64], s: NDArray[np.float64]) -> NDArray[np.float64]:
    n = c.shape[-2] - 1
    k = np.arange(n + 1, dtype=np.float64)
    binom = np.array([comb(n, int(j)) for j in k], dtype=np.float64)
    ss = s[..., None]
    basis = binom * ss**k * (1.0 - ss) ** (n - k)  # (..., n+1)
    return np.einsum("...k,...kd->...d", basis, c)


def bernstein(control: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
    """Evaluate Bézier curves in Bernstein form ``Σ_k C(n,k) t^k (1-t)^(n-k) P_k``.

    Kept as an independent reference (numerically less stable at high degree, which is why
    evaluation uses de Casteljau).

    Parameters
    ----------
    control : (..., n+1, d) float array-like
        Control points, as for :func:`de_casteljau`.
    t : float array-like broadcastable with the batch shape

    Returns
    -------
    (broadcast(batch, t.shape), d) float ndarray

    Examples
    --------
    >>> bernstein([[0.0], [3.0], [3.0], [0.0]], [0.5]).tolist()
    [[2.25]]
    """
    c, s = _validate(control, t)
    return _bernstein(c, s)


def hodograph(control: ArrayLike) -> NDArray[np.float64]:
    """Control points of the derivative curve ``dB/ds``: ``n (P_{k+1} - P_k)``.

    Parameters
    ----------
    control : (..., n+1, d) float array-like

    Returns
    -------
    (..., n, d) float ndarray
        For a degree-0 curve (one control point) a single zero point, shape ``(..., 1, d)``.

    Examples
    --------
    >>> hodograph([[0.0, 0.0], [1.0, 2.0], [2.0, 0.0]]).tolist()
    [[2.0, 4.0], [2.0, -4.0]]
    """
    c, _ = _validate(control)
    return _hodograph(c)


def _hodograph(c: NDArray[np.float64]) -> NDArray[np.float64]:
    n = c.shape[-2] - 1
    if n == 0:
        return np.zeros_like(c)
    return n * np.diff(c, axis=-2)


def derivative(control: ArrayLike, t: ArrayLike, order: int = 1) -> NDArray[np.float64]:
    """``order``-th derivative ``d^order B / ds^order`` at ``t`` (hodograph, then de Casteljau).

    Parameters
    ----------
    control : (..., n+1, d) float array-like
    t : float array-like broadcastable with the batch shape
    order : int, >= 0

    Returns
    -------
    (broadcast(batch, t.shape), d) float ndarray
        Derivatives with respect to the curve parameter (divide by the duration to the power
        ``order`` for a time-parameterised piece).

    Examples
    --------
    >>> derivative([[0.0], [1.0], [3.0]], [0.0, 1.0]).tolist()
    [[2.0], [4.0]]
    >>> derivative([[0.0], [1.0], [3.0]], [0.3], order=2).tolist()
    [[2.0]]
    """
    if not isinstance(order, (int, np.integer)) or isinstance(order, bool) or order < 0:
        raise BezierError(f"order must be a non-negative integer, got {order!r}")
    c, s = _validate(control, t)
    for _ in range(int(order)):
        c = _hodograph(c)
    return _de_casteljau(c, s)


def _split(c: NDArray[np.float64], s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    shape = np.broadcast_shapes(c.shape[:-2], s.shape)
    b = np.broadcast_to(c, shape + c.shape[-2:])
    w = s.reshape(s.shape + (1, 1))
    left = [b[..., 0, :]]
    right = [b[..., -1, :]]
    for _ in range(c.shape[-2] - 1):
        b = b[..., :-1, :] + w * (b[..., 1:, :] - b[..., :-1, :])
        left.append(b[..., 0, :])
        right.append(b[..., -1, :])
    return np.stack(left, axis=-2), np.stack(right[::-1], axis=-2)


def split(control: ArrayLike, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Split Bézier curves at ``t`` into the pieces over ``[0, t]`` and ``[t, 1]``.

    Parameters
    ----------
    control : (..., n+1, d) float array-like
    t : float array-like broadcastable with the batch shape, normally in ``(0, 1)``

    Returns
    -------
    left, right : (broadcast(batch, t.shape), n+1, d) float ndarrays
        ``left`` at ``u`` equals the original at ``t·u``; ``right`` at ``u`` equals it at
        ``t + (1-t)·u``.

    Examples
    --------
    >>> left, right = split([[0.0], [2.0]], 0.25)
    >>> left.tolist(), right.tolist()
    ([[0.0], [0.5]], [[0.5], [2.0]])
    """
    c, s = _validate(control, t)
    return _split(c, s)
