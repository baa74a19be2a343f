"""Step conformance: was the vehicle in its reserved cell at each plan step?

One rule, shared by the flight monitor (:mod:`utm_gcs.monitor`, while flying), the demo report
(from the recorded track) and the robustness experiment (from its simulated fleet):

    at plan step ``t_j`` of an operation, the vehicle's cell is the cell of its first position
    sample at or after ``t_j`` (times compared with a tolerance of 1e-9 s); a step with no such
    sample (after an abort, or a lost link) is not checked.

:class:`StepChecker` applies it to a stream of samples, :func:`flown_cells` to a whole track.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mission.grid import Grid

__all__ = ["STEP_TOLERANCE_S", "StepCheck", "StepChecker", "flown_cells"]

STEP_TOLERANCE_S = 1e-9  # "at or after t_j" tolerates this much float error in the plan clock


@dataclass(frozen=True, slots=True)
class StepCheck:
    """One checked plan step: ``row`` of the plan and its ``step``, the ``cell`` the vehicle was in,
    ``in_cell`` (the reserved one or not), and ``margin_m``, its distance inside the reserved cell's
    edge in metres (negative: outside)."""

    row: int
    step: int
    cell: tuple[int, int]
    in_cell: bool
    margin_m: float


class StepChecker:
    """The rule of the module notes for one operation, fed sample by sample.

    Parameters
    ----------
    grid : Grid
    cells : (g+1, 3) int array-like
        The plan's rows ``[step, i, j]``.

    Examples
    --------
    >>> g = Grid(nx=4, ny=4, n_steps=10, cell_m=10.0, dt_s=2.0)
    >>> c = StepChecker(g, [[0, 0, 0], [1, 1, 0], [2, 2, 1]])
    >>> [(s.step, s.in_cell) for s in c.feed(0.0, [5.0, 5.0])]
    [(0, True)]
    >>> c.feed(1.0, [9.0, 5.0])  # between steps: nothing to check
    []
    >>> [(s.step, s.cell, s.in_cell) for s in c.feed(4.5, [25.0, 5.0])]  # late: steps 1 and 2 at once
    [(1, (2, 0), False), (2, (2, 0), False)]
    >>> c.done, c.checked, c.inside
    (True, 3, 1)
    """

    def __init__(self, grid: Grid, cells: ArrayLike) -> None:
        self.grid = grid
        self.cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
        self.times = np.asarray(grid.step_time_s(self.cells[:, 0]), dtype=np.float64).reshape(-1)
        self.next_row = 0
        self.checked = 0
        self.inside = 0
        self.min_margin_m = math.inf

    @property
    def done(self) -> bool:
        """Every step has been checked."""
        return self.next_row >= len(self.times)

    @property
    def next_time_s(self) -> float:
        """Plan time of the next step to check (inf when done)."""
        return float(self.times[self.next_row]) if not self.done else math.inf

    def feed(self, t_s: float, enu_m: ArrayLike) -> list[StepCheck]:
        """Check every step due at plan time ``t_s`` against the position ``enu_m`` (east, north m)."""
        j = self.next_row
        if j >= len(self.times) or t_s < self.times[j] - STEP_TOLERANCE_S:
            return []
        p = np.asarray(enu_m, dtype=np.float64)[:2]
        cell = self.grid.enu_to_cell(p)
        ci, cj = int(cell[0]), int(cell[1])
        half = self.grid.cell_m / 2
        out = []
        while j < len(self.times) and t_s >= self.times[j] - STEP_TOLERANCE_S:
            k, i, jj = (int(x) for x in self.cells[j])
            inside = ci == i and cj == jj
            off = np.abs(p - self.grid.cell_center_enu([i, jj])[:2])
            margin = float(half - off.max())
            out.append(StepCheck(j, k, (ci, cj), inside, margin))
            self.checked += 1
            self.inside += int(inside)
            self.min_margin_m = min(self.min_margin_m, margin)
            j += 1
        self.next_row = j
        return out


def flown_cells(track: ArrayLike, grid: Grid, steps: ArrayLike) -> NDArray[np.int64]:
    """The cells a vehicle occupied at plan steps ``steps``, read from its track by the module's rule.

    Parameters
    ----------
    track : (n, 3) float array-like
        Rows (plan time s, east m, north m) in the grid's ENU frame, time non-decreasing.
    grid : Grid
    steps : (m,) int array-like
        The plan's steps t_j.

    Returns
    -------
    (k, 3) int64 ndarray
        Rows ``[step, i, j]``, k <= m: for each step, the cell of the first sample at or after
        ``grid.step_time_s(step)``; a step with no such sample, or whose sample lies outside the
        grid, has no row.

    Examples
    --------
    >>> g = Grid(nx=4, ny=4, n_steps=10, cell_m=10.0, dt_s=2.0)
    >>> flown_cells([[0.0, 5, 5], [1.0, 12, 5], [2.5, 25, 18]], g, [0, 1, 2]).tolist()
    [[0, 0, 0], [1, 2, 1]]
    """
    t = np.asarray(track, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"track must have shape (n, 3) of (t s, east m, north m), got {t.shape}")
    k = np.asarray(steps, dtype=np.int64).reshape(-1)
    if t.size and np.any(np.diff(t[:, 0]) < 0):
        raise ValueError("track times must be non-decreasing")
    at = np.searchsorted(t[:, 0], grid.step_time_s(k) - STEP_TOLERANCE_S, side="left")
    seen = at < len(t)
    cell = grid.enu_to_cell(t[at[seen], 1:3])
    rows = np.column_stack([k[seen], cell]).astype(np.int64).reshape(-1, 3)
    return rows[grid.contains_cell(rows[:, 1], rows[:, 2])]
