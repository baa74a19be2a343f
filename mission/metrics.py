"""Congestion metrics of the experiments (docs/architecture.md), over the non-red part of Ω.

- cumulative = Σ_{(t,x) ∉ R} κ(d, q) − κ(0, q)
- maximum    = max_{(t,x) ∉ R} κ(d, q)
- overload   = #{(t,x) ∉ R : d > q}
- per-step curves of the first two (the paper's Fig. 2), and of the overload count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mission.airspace import Airspace, Zone, congestion

__all__ = ["CongestionMetrics", "airspace_metrics", "congestion_metrics"]


@dataclass(frozen=True, eq=False)
class CongestionMetrics:
    """Scalars and (n_steps,) per-step curves of congestion."""

    cumulative: float
    maximum: float
    overload: int
    cumulative_per_step: NDArray[np.float64]
    maximum_per_step: NDArray[np.float64]
    overload_per_step: NDArray[np.int64]

    def scalars(self) -> dict[str, float | int]:
        return {"cumulative": self.cumulative, "maximum": self.maximum, "overload": self.overload}


def congestion_metrics(d: NDArray[np.integer], q: NDArray[np.integer], zones: NDArray[np.integer], *,
                       eps1: float = 0.1, eps2: float = 1e-6) -> CongestionMetrics:
    """Metrics of demand ``d`` against capacity ``q`` (all (n_steps, nx, ny)), red cells excluded.

    Examples
    --------
    >>> d = np.array([[[0, 3]], [[1, 0]]]); q = np.array([[[2, 2]], [[2, 0]]]); z = np.array([[[0, 0]], [[0, 2]]])
    >>> m = congestion_metrics(d, q, z)
    >>> m.overload, round(m.maximum, 6), m.overload_per_step.tolist()
    (1, 0.913785, [1, 0])
    """
    d = np.asarray(d)
    q = np.asarray(q)
    if d.shape != q.shape or d.shape != np.shape(zones) or d.ndim != 3:
        raise ValueError(f"d, q and zones must share one (n_steps, nx, ny) shape, got {d.shape}, {q.shape}, "
                         f"{np.shape(zones)}")
    free = np.asarray(zones) != Zone.RED
    k = congestion(d, q, eps1, eps2)
    excess = np.where(free, k - congestion(0, q, eps1, eps2), 0.0)
    kmax = np.where(free, k, -np.inf).max(axis=(1, 2))
    over = (free & (d > q)).sum(axis=(1, 2))
    return CongestionMetrics(cumulative=float(excess.sum()), maximum=float(kmax.max()) if free.any() else 0.0,
                             overload=int(over.sum()), cumulative_per_step=excess.sum(axis=(1, 2)),
                             maximum_per_step=np.where(np.isfinite(kmax), kmax, 0.0), overload_per_step=over)


def airspace_metrics(airspace: Airspace) -> CongestionMetrics:
    """:func:`congestion_metrics` of an :class:`Airspace`'s current state."""
    return congestion_metrics(airspace.d, airspace.q, airspace.zones, eps1=airspace.eps1, eps2=airspace.eps2)


