"""Zones, capacity (1), demand (2)-(3) and congestion (4), as array operations over Ω.

The :class:`Airspace` holds the ANSP's state of Algorithm 1: zone map, capacity ``q`` and demand
``d`` over the whole grid; an operation is added (report) or subtracted (abort/release), and κ
follows from ``d`` and ``q``.
"""

from __future__ import annotations

import enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mission.errors import GridError
from mission.grid import Grid

__all__ = ["Zone", "Airspace", "capacity", "congestion", "demand", "plan_indices"]


class Zone(enum.IntEnum):
    """Zone classes of Section III-B-2; stored as uint8 in zone arrays."""

    GREEN = 0
    YELLOW = 1
    RED = 2


def capacity(zones: ArrayLike, rho: ArrayLike, q_max: int) -> NDArray[np.int16]:
    """Capacity q of (1): 0 in red, ρ in yellow, q_max in green.

    Parameters
    ----------
    zones : (n_steps, nx, ny) uint8 array-like
        :class:`Zone` codes.
    rho : int or array-like broadcastable to ``zones``
        ρ(t, x), integers in ``[0, q_max]``.
    q_max : int
        Maximum capacity, ``>= 0``.

    Returns
    -------
    (n_steps, nx, ny) int16 ndarray

    Examples
    --------
    >>> capacity([[[0, 1, 2]]], 1, 2).tolist()
    [[[2, 1, 0]]]
    """
    z = np.asarray(zones)
    r = np.asarray(rho)
    # Validate the values given, not their broadcast to Ω: a scalar ρ broadcast to 2000 × 256²
    # would otherwise cost a float temporary of the whole grid per check.
    r_small = _unbroadcast(r)
    if np.any(r_small < 0) or np.any(r_small > q_max) or np.any(r_small != np.round(r_small)):
        raise GridError(f"rho must be integers in [0, q_max={q_max}]")
    if np.issubdtype(z.dtype, np.unsignedinteger) and z.dtype.itemsize == 1:
        bad_zone = z.size > 0 and int(z.max()) > Zone.RED
    else:
        bad_zone = not np.all(np.isin(z, (Zone.GREEN, Zone.YELLOW, Zone.RED)))
    if bad_zone:
        raise GridError("zones must hold only Zone codes 0 (green), 1 (yellow), 2 (red)")
    shape = np.broadcast_shapes(z.shape, r.shape)
    zb, rb = np.broadcast_to(z, shape), np.broadcast_to(r, shape)
    q = np.empty(shape, dtype=np.int16)
    if q.ndim == 0:
        q[...] = q_max if zb == Zone.GREEN else (rb if zb == Zone.YELLOW else 0)
        return q
    # In slabs along the first axis, in int16: np.where over the whole grid built int64
    # temporaries of 8 bytes a cell (1 GB at 2000 × 256²) where q itself needs 2.
    step = max(1, (1 << 22) // max(1, int(np.prod(shape[1:]))))
    for a in range(0, shape[0], step):
        zs, rs = zb[a:a + step], rb[a:a + step]
        out = q[a:a + step]
        out[...] = 0
        np.copyto(out, rs, where=zs == Zone.YELLOW, casting="unsafe")
        out[zs == Zone.GREEN] = q_max
    return q


def _unbroadcast(a: NDArray) -> NDArray:
    """The distinct data of a broadcast view (its zero-stride axes cut to length 1)."""
    if a.ndim == 0:
        return a
    return a[tuple(slice(0, 1) if st == 0 else slice(None) for st in a.strides)]


def congestion(d: ArrayLike, q: ArrayLike, eps1: float = 0.1, eps2: float = 1e-6) -> NDArray[np.float64]:
    """Congestion κ of (4): ``tanh((d + ε1) / (q + ε2))``, elementwise.

    Examples
    --------
    >>> float(congestion(0, 2))  # an empty green cell of fig1, tanh(0.1 / 2.000001)
    0.049958...
    >>> float(congestion(0, 0))  # any red cell is exactly 1.0 in float64
    1.0
    """
    return np.tanh((np.asarray(d, dtype=np.float64) + eps1) / (np.asarray(q, dtype=np.float64) + eps2))


def plan_indices(grid: Grid, cells: ArrayLike) -> NDArray[np.intp]:
    """Flat indices into ``(n_steps, nx, ny)`` arrays of a plan's ``[step, i, j]`` rows.

    Raises :class:`GridError` naming the first row outside the grid.
    """
    c = np.asarray(cells)
    if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] == 0:
        raise GridError(f"plan cells must have shape (n, 3) with n >= 1, got {c.shape}")
    if not np.issubdtype(c.dtype, np.integer):
        if not np.all(c == np.round(c)):
            raise GridError("plan cells must be integers [step, i, j]")
        c = c.astype(np.int64)
    lo, hi = c.min(axis=0), c.max(axis=0)
    if lo.min() >= 0 and hi[0] < grid.n_steps and hi[1] < grid.nx and hi[2] < grid.ny:
        return np.ravel_multi_index((c[:, 0], c[:, 1], c[:, 2]), grid.shape)
    bad = ~(grid.contains_step(c[:, 0]) & grid.contains_cell(c[:, 1], c[:, 2]))
    if bad.any():
        row = int(np.argmax(bad))
        raise GridError(f"plan row {row} {c[row].tolist()} lies outside the grid {grid.shape}")
    return np.ravel_multi_index((c[:, 0], c[:, 1], c[:, 2]), grid.shape)


def demand(grid: Grid, plans: list[ArrayLike]) -> NDArray[np.int32]:
    """Demand d of (2)-(3): the number of plans that hold each (t, x)."""
    d = np.zeros(grid.size, dtype=np.int32)
    for cells in plans:
        np.add.at(d, plan_indices(grid, cells), 1)
    return d.reshape(grid.shape)


class Airspace:
    """The ANSP state: zones, capacity q and demand d over Ω.

    Parameters
    ----------
    grid : Grid
    zones : (nx, ny) or (n_steps, nx, ny) uint8 array-like
        :class:`Zone` codes; a 2-D map is the same at every step.
    rho : int or array-like broadcastable to (n_steps, nx, ny)
    q_max : int
    eps1, eps2 : float
        Of (4).
    """

    def __init__(self, grid: Grid, zones: ArrayLike, *, rho: ArrayLike, q_max: int,
                 eps1: float = 0.1, eps2: float = 1e-6) -> None:
        self.grid = grid
        self.q_max = int(q_max)
        if self.q_max < 0 or self.q_max != q_max:
            raise GridError(f"q_max must be a non-negative integer, got {q_max!r}")
        self.eps1 = float(eps1)
        self.eps2 = float(eps2)
        self.rho = np.broadcast_to(np.asarray(rho), grid.shape)  # a view: ρ is often one number
        self.zones = self._full_zones(zones)
        self.q = capacity(self.zones, self.rho, self.q_max)
        # int16 holds up to 32767 operations in one (t, x): far beyond any capacity; adding past
        # it raises instead of wrapping (the ANSP's max_demand refuses such plans long before).
        self.d = np.zeros(grid.shape, dtype=np.int16)
        self.static_zones = bool(np.all(self.zones == self.zones[:1]))

    def _full_zones(self, zones: ArrayLike) -> NDArray[np.uint8]:
        z = np.asarray(zones)
        if z.shape == self.grid.shape[1:]:
            z = np.broadcast_to(z, self.grid.shape)
        if z.shape != self.grid.shape:
            raise GridError(f"zones must have shape {self.grid.shape[1:]} or {self.grid.shape}, got {z.shape}")
        return np.ascontiguousarray(z, dtype=np.uint8)

    @property
    def red(self) -> NDArray[np.bool_]:
        """(n_steps, nx, ny) bool: the prohibited set R."""
        return self.zones == Zone.RED

    def kappa(self) -> NDArray[np.float64]:
        """κ(Ω) of (4) for the current d and q."""
        return congestion(self.d, self.q, self.eps1, self.eps2)

    def kappa_empty(self) -> NDArray[np.float64]:
        """κ(0, q): the congestion of the empty airspace."""
        return congestion(0, self.q, self.eps1, self.eps2)

    def add_plan(self, cells: ArrayLike, sign: int = 1) -> NDArray[np.intp]:
        """Add (``sign=+1``, Algorithm 1 line 12) or subtract (``-1``, line 10) a plan's indicator.

        Returns the flat indices whose demand changed. Subtracting a plan that is not there
        raises :class:`GridError` and leaves d unchanged.
        """
        if sign not in (1, -1):
            raise ValueError("sign must be +1 or -1")
        idx = plan_indices(self.grid, cells)
        steps = np.asarray(cells)[:, 0]
        # strictly increasing steps cannot repeat a (step, cell); otherwise check for repeats
        if not np.all(steps[1:] > steps[:-1]) and np.unique(idx).size != idx.size:
            raise GridError("a plan holds the same (step, cell) twice")
        return self._add_indices(idx, sign)

    def _add_indices(self, idx: NDArray[np.intp], sign: int) -> NDArray[np.intp]:
        flat = self.d.reshape(-1)
        if sign < 0 and np.any(flat[idx] < 1):
            raise GridError("cannot subtract a plan whose cells have no demand")
        if sign > 0 and np.any(flat[idx] >= np.iinfo(flat.dtype).max):
            raise GridError(f"demand of a (t, x) would exceed {np.iinfo(flat.dtype).max}, what {flat.dtype} d holds")
        flat[idx] += sign
        return idx

    def set_zones(self, zones: ArrayLike) -> NDArray[np.intp]:
        """Replace the zone map (an SDSP update, Algorithm 1 lines 4-6); returns changed flat indices."""
        new = self._full_zones(zones)
        changed = np.flatnonzero(new.reshape(-1) != self.zones.reshape(-1))
        self.zones = new.copy() if not new.flags.writeable else new
        self.q = capacity(self.zones, self.rho, self.q_max)
        self.static_zones = bool(np.all(self.zones == self.zones[:1]))
        return changed
