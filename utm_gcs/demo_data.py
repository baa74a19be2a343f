"""What one ``utm-gcs demo`` run produced, handed from the run (``utm_gcs.demo``) to the report
(``utm_gcs.report``): plain data, no I/O.

Cells are ``[step, i, j]`` int arrays as everywhere in ``mission``; tracks are ``(plan time s,
east m, north m)`` rows in the scenario grid's ENU frame; ζ samples are ``(plan time s, ζ s)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.scenario import Scenario

__all__ = ["DemoOp", "DemoRun"]


@dataclass
class DemoOp:
    """One operation of the demo, from request to landing.

    ``status``: ``"completed"`` or ``"aborted"`` (flown), or ``"rejected"`` (never planned or
    refused by the ANSP; then ``cells`` is None and nothing was flown). ``reason`` says why for
    anything but ``"completed"``.
    """

    op_id: str
    operator: str
    status: str
    reason: str = ""
    cells: np.ndarray | None = None            # the plan the ANSP accepted
    cost: float | None = None                  # its cost (6) on the operator's replica map
    system_id: int | None = None               # the vehicle that flew it
    steps_total: int = 0                       # plan steps checked by the conformance monitor
    steps_in_cell: int = 0                     # ... with the vehicle in its reserved cell
    max_schedule_error_s: float = 0.0          # max |ζ − t| while active
    track: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (plan t, east, north)
    zeta: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # (plan t, ζ)
    tlog: Path | None = None

    @property
    def conformance(self) -> float:
        return self.steps_in_cell / self.steps_total if self.steps_total else 1.0


@dataclass
class DemoRun:
    """A whole demo run.

    ``baseline`` holds, per RFTT-off reading (``"zones-only"``, ``"time-collapsed"``), the plans the
    same operations get when planned sequentially offline on that cost map (for the RFTT on vs off
    congestion curves); ``settings`` are the command-line parameters; ``stats`` free-form figures of
    the run (wall time, ANSP seq, stale rejections, ...).
    """

    scenario: Scenario
    ops: list[DemoOp]
    settings: dict[str, Any] = field(default_factory=dict)
    baseline: dict[str, list[np.ndarray]] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def flown(self) -> list[DemoOp]:
        return [o for o in self.ops if o.status in ("completed", "aborted")]
