"""Tuning parameters of the paper, with Table I as defaults."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

from mission.errors import ScenarioError

__all__ = ["CostParams", "PlannerParams"]


@dataclass(frozen=True)
class CostParams:
    """Parameters of congestion (4) and of the RFTT cost map (5).

    Defaults are Table I of the paper. ``m`` is not given there: we take 1, which on the
    fig2 maps left the greedy rule (7) with the fewest stalls (m = 1: 0-1 of 600 operations of
    fig2-dense, m = 2: 7-14, m = 3: up to 67) while RFTT kept its effect. ``red_repulsion`` and
    ``kappa_clip`` are our decisions on red cells (see :mod:`mission.costmap`).

    Attributes
    ----------
    eps1, eps2 : float
        ε1, ε2 of (4), ``1 > eps1 >> eps2 > 0``.
    k_att, k_rep : float
        Attraction and repulsion gains of (5).
    lam : float
        λ: the spatial neighbourhood B_x is every χ with ``|x - χ|² <= lam`` (cells²).
    delta : float
        δ > 0 in ``k_rep / (|x - χ|² + δ)``.
    gamma : float
        Temporal discount γ in (0, 1).
    m : int
        Temporal half-width of B_t, in steps.
    red_repulsion : float
        The source strength f of a zero-capacity (red) cell in (5), in place of
        ``κ / (1 − κ) = ∞``; see :mod:`mission.costmap`.
    kappa_clip : float
        κ of cells with capacity is clipped to at most this value before ``κ / (1 − κ)`` is
        taken, so that even ``d >> q`` (where tanh rounds to 1.0) stays finite.
    """

    eps1: float = 0.1
    eps2: float = 1e-6
    k_att: float = 2.5
    k_rep: float = 2.0
    lam: float = 10.0
    delta: float = 1.0
    gamma: float = 0.8
    m: int = 1
    red_repulsion: float = 0.5
    kappa_clip: float = 1.0 - 1e-9

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ScenarioError(f"must be a finite number, got {v!r}", where=f"params.{f.name}")
        if not 0 < self.eps2 < self.eps1 < 1:
            raise ScenarioError("need 0 < eps2 < eps1 < 1", where="params.eps1/eps2")
        if self.k_att < 0 or self.k_rep < 0 or self.lam < 0:
            raise ScenarioError("k_att, k_rep and lam must be >= 0", where="params")
        if self.delta <= 0:
            raise ScenarioError("delta must be > 0 (delta = 0 makes the centre weight infinite)", where="params.delta")
        if not 0 < self.gamma < 1:
            raise ScenarioError("gamma must lie in (0, 1)", where="params.gamma")
        if int(self.m) != self.m or self.m < 0:
            raise ScenarioError("m must be a non-negative integer", where="params.m")
        if self.red_repulsion < 0:
            raise ScenarioError("red_repulsion must be >= 0", where="params.red_repulsion")
        if not 0 < self.kappa_clip < 1:
            raise ScenarioError("kappa_clip must lie in (0, 1)", where="params.kappa_clip")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class PlannerParams:
    """Constraints and knobs of the planners (6) and (7).

    Attributes
    ----------
    l : float
        Maximum move per step, in cells (Euclidean), ``l >= 1``.
    horizon : int or None
        Most steps a plan may take; ``None`` means up to the end of the grid.
    stall_steps : int
        Greedy (7): report a stall when the distance to the goal has not reached a new
        minimum for this many steps.
    no_corner_cut : bool
        Refuse moves whose straight segment passes through or touches a red cell (a jump
        over a red cell with l = 2, or a diagonal between two cells when one of the two
        side cells is red), so that the trajectory of issue 3 can stay clear of red.
    """

    l: float = 2.0
    horizon: int | None = None
    stall_steps: int = 12
    no_corner_cut: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.l, bool) or not isinstance(self.l, (int, float)) or not math.isfinite(self.l) or self.l < 1:
            raise ScenarioError(f"l must be a number >= 1, got {self.l!r}", where="planner.l")
        if self.horizon is not None and (int(self.horizon) != self.horizon or self.horizon < 1):
            raise ScenarioError(f"horizon must be a positive integer, got {self.horizon!r}", where="planner.horizon")
        if int(self.stall_steps) != self.stall_steps or self.stall_steps < 1:
            raise ScenarioError("stall_steps must be a positive integer", where="planner.stall_steps")
