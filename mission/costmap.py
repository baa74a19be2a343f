"""The RFTT cost map (5): C(t, x) = C_att(x) + C_rep(t, x).

    C_rep(t, x) = Σ_{τ ∈ B_t} Σ_{χ ∈ B_x} γ^{|t−τ|/dt} · k_rep / (|x − χ|² + δ) · κ(τ, χ) / (1 − κ(τ, χ))

Theory of operation
-------------------
* (5) is a correlation of the source ``f = κ / (1 − κ)`` with a kernel that separates into a
  temporal part ``γ^|τ|`` (|τ| ≤ m) and a spatial part ``k_rep / (|χ|² + δ)`` (|χ|² ≤ λ), with
  B_t and B_x cut to Ω (steps outside T and cells outside X contribute nothing). A full
  recompute is therefore two ``scipy.ndimage`` correlations.
* Because C_rep is *linear in f*, an operation that changes the demand of a few (t, x) changes
  C_rep by the kernel stamped at those cells, scaled by their change of f. The incremental
  update touches only that influence region (at most |π|·(2m+1)·|B_x| elements) and equals a
  full recompute up to float rounding.
* Red cells (the design decision of design.md). With ε2 = 1e-6, κ = tanh((d + ε1)/ε2) is exactly
  1.0 in float64 in a zero-capacity cell, so f would be infinite and every cell within √λ of red
  would cost ∞. Red cells are instead a *hard constraint* of the planners (never entered, nor
  touched by a move's segment), and in (5) a zero-capacity cell is a source of finite strength
  ``red_repulsion`` (default 0.5, the f of a yellow fig2-dense cell at d ≈ 0.4 q): its neighbours
  are dearer, not forbidden. We measured why it must stay small: with f = 199 (κ clipped at
  0.995) the greedy rule (7) stalled for 93 of the 100 fig2 operations next to buildings, with
  f = 3 for 71, with f = 0.5 for 9 of 100. Cells with capacity keep κ/(1 − κ), with κ clipped
  at ``kappa_clip`` = 1 − 1e-9 only so that d >> q (where tanh rounds to 1.0) stays finite.
* Modes (the paper's "RFTT off" has two readings; design.md):
  ``rftt`` is (5) as written; ``zones-only`` uses f of the empty airspace (repulsion from zones
  only, no demand awareness); ``time-collapsed`` uses the demand summed over all steps,
  D(x) = Σ_t d(t, x), at every step.
"""

from __future__ import annotations

import enum

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from mission.airspace import Airspace, congestion, plan_indices
from mission.errors import GridError
from mission.params import CostParams

__all__ = ["Mode", "CostMap", "kernel", "repulsion_source", "full_repulsion", "brute_force_repulsion", "attraction"]


class Mode(str, enum.Enum):
    """How the cost map sees demand."""

    RFTT = "rftt"
    ZONES_ONLY = "zones-only"
    TIME_COLLAPSED = "time-collapsed"


def kernel(params: CostParams) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The separable kernel of (5).

    Returns
    -------
    w_t : (2m + 1,) float ndarray
        ``γ^|τ|`` for τ = −m … m.
    w_s : (2r + 1, 2r + 1) float ndarray
        ``k_rep / (dx² + dy² + δ)`` where ``dx² + dy² <= λ``, else 0; ``r = floor(√λ)``;
        indexed ``[dx + r, dy + r]``.
    """
    m = int(params.m)
    w_t = params.gamma ** np.abs(np.arange(-m, m + 1, dtype=np.float64))
    r = int(np.floor(np.sqrt(params.lam) + 1e-12))
    dx, dy = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    d2 = (dx * dx + dy * dy).astype(np.float64)
    w_s = np.where(d2 <= params.lam, params.k_rep / (d2 + params.delta), 0.0)
    return w_t, w_s


def repulsion_source(d: ArrayLike, q: ArrayLike, params: CostParams) -> NDArray[np.float64]:
    """The source f of (5): κ / (1 − κ) where q > 0 (κ clipped at ``kappa_clip``), and
    ``red_repulsion`` where q = 0 (see the module notes)."""
    qa = np.asarray(q)
    k = np.minimum(congestion(d, qa, params.eps1, params.eps2), params.kappa_clip)
    return np.where(qa == 0, params.red_repulsion, k / (1.0 - k))


def full_repulsion(f: NDArray[np.float64], params: CostParams) -> NDArray[np.float64]:
    """C_rep of (5) for a whole source array ``f`` of shape (n_steps, nx, ny)."""
    w_t, w_s = kernel(params)
    tmp = ndimage.correlate1d(f, w_t, axis=0, mode="constant", cval=0.0)
    return ndimage.correlate(tmp, w_s[None, :, :], mode="constant", cval=0.0)


def brute_force_repulsion(f: NDArray[np.float64], params: CostParams) -> NDArray[np.float64]:
    """(5) as the literal triple sum over (t, x), B_t and B_x. For tests on small grids only."""
    n_steps, nx, ny = f.shape
    out = np.zeros_like(f, dtype=np.float64)
    m = int(params.m)
    for t in range(n_steps):
        for i in range(nx):
            for j in range(ny):
                total = 0.0
                for tau in range(max(0, t - m), min(n_steps, t + m + 1)):
                    for ci in range(nx):
                        for cj in range(ny):
                            dist2 = (i - ci) ** 2 + (j - cj) ** 2
                            if dist2 <= params.lam:
                                total += (
                                    (params.gamma ** abs(t - tau))
                                    * params.k_rep
                                    / (dist2 + params.delta)
                                    * f[tau, ci, cj]
                                )
                out[t, i, j] = total
    return out


def attraction(shape_xy: tuple[int, int], goal: tuple[int, int], k_att: float) -> NDArray[np.float64]:
    """C_att(x) = k_att · |x − x^g| over the (nx, ny) cells, Euclidean in cells."""
    i, j = np.meshgrid(np.arange(shape_xy[0]), np.arange(shape_xy[1]), indexing="ij")
    return k_att * np.hypot(i - goal[0], j - goal[1])


def _constant_in_time(a: NDArray) -> bool:
    """Whether an (n_steps, …) array is the same at every step (cheaply for a broadcast view)."""
    return a.strides[0] == 0 or bool(np.all(a == a[:1]))


class CostMap:
    """The repulsive part of (5) over an :class:`Airspace`, kept current as plans come and go.

    All demand changes must go through :meth:`add_plan` / :meth:`remove_plan` /
    :meth:`set_zones` so that C_rep follows. ``c_rep`` has shape (n_steps, nx, ny).

    Parameters
    ----------
    airspace : Airspace
    params : CostParams
    mode : Mode or str
    incremental : bool
        False recomputes C_rep in full after every change (the naive baseline).
    """

    #: Above this many stamped elements per change, a full recompute is cheaper.
    _STAMP_LIMIT_FRACTION = 0.25

    def __init__(self, airspace: Airspace, params: CostParams | None = None, *,
                 mode: Mode | str = Mode.RFTT, incremental: bool = True) -> None:
        self.airspace = airspace
        self.params = params or CostParams()
        if (self.params.eps1, self.params.eps2) != (airspace.eps1, airspace.eps2):
            raise GridError("cost parameters and airspace disagree on eps1/eps2")
        self.mode = Mode(mode)
        self.incremental = incremental
        self.w_t, self.w_s = kernel(self.params)
        m, r = int(self.params.m), self.w_s.shape[0] // 2
        self._m, self._r = m, r
        self._kernel3 = self.w_t[:, None, None] * self.w_s[None, :, :]  # (2m+1, 2r+1, 2r+1)
        self._kernel_size = int(np.count_nonzero(self._kernel3))
        # C_rep lives inside a buffer padded by the kernel's half-widths, so that stamping a cell
        # near an edge of Ω is one slice addition; what lands in the pad is outside Ω and unused.
        n_steps, nx, ny = airspace.grid.shape
        self._padded = np.zeros((n_steps + 2 * m, nx + 2 * r, ny + 2 * r))
        self.c_rep = self._padded[m:m + n_steps, r:r + nx, r:r + ny]
        #: The planners' per-map caches (move masks, reachability graph, neighbours), keyed by
        #: their parameters; they check the zone map themselves.
        self.planner_cache: dict = {}
        self._collapsed = airspace.d.sum(axis=0, dtype=np.int32) if self.mode is Mode.TIME_COLLAPSED else None
        self.recompute()

    # -- sources -------------------------------------------------------------------------------
    def _effective_demand(self) -> NDArray[np.integer]:
        a = self.airspace
        if self.mode is Mode.RFTT:
            return a.d
        if self.mode is Mode.ZONES_ONLY:
            return np.zeros((1, 1, 1), dtype=np.int16)
        assert self._collapsed is not None
        return self._collapsed[None, :, :]

    def _source(self) -> NDArray[np.float64]:
        return np.broadcast_to(repulsion_source(self._effective_demand(), self.airspace.q, self.params),
                               self.airspace.grid.shape)

    def _source_at(self, flat: NDArray[np.intp]) -> NDArray[np.float64]:
        a = self.airspace
        q = a.q.reshape(-1)[flat]
        if self.mode is Mode.RFTT:
            dv = a.d.reshape(-1)[flat]
        elif self.mode is Mode.ZONES_ONLY:
            dv = np.zeros(flat.shape, dtype=np.int16)
        else:
            assert self._collapsed is not None
            _, i, j = np.unravel_index(flat, a.grid.shape)
            dv = self._collapsed[i, j]
        return repulsion_source(dv, q, self.params)

    # -- the map -------------------------------------------------------------------------------
    def recompute(self) -> None:
        """Full recompute of C_rep from the current state."""
        a = self.airspace
        if a.static_zones and (self.mode is not Mode.RFTT or not a.d.any()) and _constant_in_time(a.rho):
            # The source is the same at every step: C_rep(t, x) = w_T(t) · S(f)(x), with S the
            # spatial correlation and w_T the temporal weights that fall inside T at step t.
            # f is computed on one step's (nx, ny) cells only, and the product is written into
            # C_rep in place: the whole-grid source and product were 2 GB of temporaries at 256².
            f2 = repulsion_source(self._effective_demand()[0], a.q[0], self.params)
            spatial = ndimage.correlate(f2, self.w_s, mode="constant", cval=0.0)
            w_T = ndimage.correlate1d(np.ones(a.grid.n_steps), self.w_t, mode="constant", cval=0.0)
            np.multiply(w_T[:, None, None], spatial[None, :, :], out=self.c_rep)
            # w_T > 0 and rounding is monotone, so min_x w_T · S(x) = w_T · min_x S(x) exactly
            self.floor = w_T * spatial.min()
            return
        self.c_rep[...] = full_repulsion(self._source(), self.params)
        self.floor = self.c_rep.min(axis=(1, 2))

    #: ``floor[k] <= min C_rep[k]`` at all times: adding demand only raises C_rep (f grows with
    #: d), so the floor is refreshed only for the steps where C_rep went down. Planners use it
    #: as the cheapest a cell can cost.
    floor: NDArray[np.float64]

    def cost_slice(self, k: int, goal: tuple[int, int]) -> NDArray[np.float64]:
        """C(t_k, ·) of (5) for a goal: an (nx, ny) array."""
        shape = self.airspace.grid.shape[1:]
        return attraction(shape, goal, self.params.k_att) + self.c_rep[k]

    def _stamp(self, flat: NDArray[np.intp], delta_f: NDArray[np.float64]) -> None:
        """C_rep += Σ_c Δf_c · K(· − c): the linear incremental update of (5)."""
        nz = delta_f != 0
        flat, delta_f = flat[nz], delta_f[nz]
        if flat.size == 0:
            return
        k, i, j = np.unravel_index(flat, self.airspace.grid.shape)
        pad, kern = self._padded, self._kernel3
        s0, s1, _ = (st // pad.itemsize for st in pad.strides)
        # flat index in the padded buffer of each source's block corner (pad offsets cancel the
        # kernel's half-widths), plus the spatial block's offsets
        corner = k * s0 + i * s1 + j
        w = 2 * self._r + 1
        block = (np.arange(w)[:, None] * s1 + np.arange(w)[None, :]).ravel()
        flat_pad = pad.reshape(-1)
        if np.all(k[1:] > k[:-1]):
            # A plan: one source per step, so for each temporal offset the targets never collide
            # and a fancy-index addition is exact (no np.add.at needed).
            for tau in range(2 * self._m + 1):
                idx = (corner + tau * s0)[:, None] + block[None, :]
                flat_pad[idx] += delta_f[:, None] * kern[tau].ravel()[None, :]
        else:
            for tau in range(2 * self._m + 1):
                idx = (corner + tau * s0)[:, None] + block[None, :]
                np.add.at(flat_pad, idx.ravel(), (delta_f[:, None] * kern[tau].ravel()[None, :]).ravel())
        if np.any(delta_f < 0):
            lowered = k[delta_f < 0]
            a, b = max(0, int(lowered.min()) - self._m), min(len(self.floor), int(lowered.max()) + self._m + 1)
            if b - a <= 2 * (len(lowered) + 2 * self._m):  # a plan's steps are one contiguous run
                self.floor[a:b] = self.c_rep[a:b].min(axis=(1, 2))
            else:
                steps = np.unique(np.clip(lowered[:, None] + np.arange(-self._m, self._m + 1), 0, len(self.floor) - 1))
                self.floor[steps] = self.c_rep[steps].min(axis=(1, 2))

    def _apply(self, changed: NDArray[np.intp], update_state) -> None:
        if changed.size == 0:
            update_state()
            return
        fast_full = self.mode is not Mode.RFTT and self.airspace.static_zones
        if (not self.incremental or fast_full
                or changed.size * self._kernel_size > self._STAMP_LIMIT_FRACTION * self.c_rep.size * 50):
            update_state()
            self.recompute()
            return
        before = self._source_at(changed)
        update_state()
        self._stamp(changed, self._source_at(changed) - before)

    def _changed_for_plan(self, idx: NDArray[np.intp]) -> NDArray[np.intp]:
        if self.mode is Mode.RFTT:
            return idx
        if self.mode is Mode.ZONES_ONLY:
            return idx[:0]
        shape = self.airspace.grid.shape
        _, i, j = np.unravel_index(idx, shape)
        cols = np.unique(np.ravel_multi_index((i, j), shape[1:]))
        ci, cj = np.unravel_index(cols, shape[1:])
        k = np.arange(shape[0])
        return np.ravel_multi_index((np.repeat(k, cols.size), np.tile(ci, shape[0]), np.tile(cj, shape[0])), shape)

    def _change_plan(self, cells: ArrayLike, sign: int) -> None:
        a = self.airspace
        cells = np.asarray(cells)
        idx = plan_indices(a.grid, cells)
        steps = cells[:, 0]
        if not np.all(steps[1:] > steps[:-1]) and np.unique(idx).size != idx.size:
            raise GridError("a plan holds the same (step, cell) twice")
        if sign < 0 and np.any(a.d.reshape(-1)[idx] < 1):
            raise GridError("cannot subtract a plan whose cells have no demand")

        def update_state() -> None:
            a._add_indices(idx, sign)
            if self._collapsed is not None:
                _, i, j = np.unravel_index(idx, a.grid.shape)
                np.add.at(self._collapsed, (i, j), sign)

        self._apply(self._changed_for_plan(idx), update_state)

    def add_plan(self, cells: ArrayLike) -> None:
        """Add a plan's demand (Algorithm 1 line 12) and update C_rep."""
        self._change_plan(cells, +1)

    def remove_plan(self, cells: ArrayLike) -> None:
        """Subtract a plan's demand (abort or release, Algorithm 1 line 10) and update C_rep."""
        self._change_plan(cells, -1)

    def set_zones(self, zones: ArrayLike) -> None:
        """Apply an SDSP zone update and update C_rep where capacity changed."""
        a = self.airspace
        new = a._full_zones(zones)
        # Every mode's source at (t, x) depends on q(t, x) alone, so the changed cells suffice.
        changed = np.flatnonzero(new.reshape(-1) != a.zones.reshape(-1))
        self._apply(changed, lambda: a.set_zones(new))
