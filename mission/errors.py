"""One exception tree for the pure mission package.

Every class also inherits the matching builtin, so callers that only know
``ValueError`` still catch bad input, and carries structured fields.
"""

from __future__ import annotations

__all__ = [
    "MissionError",
    "GridError",
    "ScenarioError",
    "PlanningError",
    "InfeasiblePlan",
    "PlannerStalled",
    "BezierError",
    "TrajectoryError",
    "InfeasibleTrajectory",
    "ControlError",
]


class MissionError(Exception):
    """Base of every error raised by :mod:`mission`."""


class GridError(MissionError, ValueError):
    """A cell, time step or coordinate lies outside the space-time grid, or shapes disagree."""


class ScenarioError(MissionError, ValueError):
    """A scenario file or dictionary is unreadable or inconsistent.

    ``where`` names the key, file or region at fault (for the one-sentence CLI message).
    """

    def __init__(self, message: str, *, where: str | None = None) -> None:
        self.where = where
        super().__init__(f"{where}: {message}" if where else message)


class PlanningError(MissionError, RuntimeError):
    """A planner could not produce a plan."""


class InfeasiblePlan(PlanningError, ValueError):
    """No feasible path exists; ``cause`` is one of the documented causes.

    Causes: ``"start-outside"``, ``"goal-outside"``, ``"start-red"``, ``"goal-red"``,
    ``"start-time"``, ``"unreachable"`` (boxed in by red cells), ``"horizon"`` (the goal
    is reachable in space but not before the horizon or the end of the grid).
    """

    def __init__(self, message: str, *, cause: str) -> None:
        self.cause = cause
        super().__init__(message)


class PlannerStalled(PlanningError):
    """The greedy rule (7) made no progress towards the goal for ``steps`` steps."""

    def __init__(self, message: str, *, steps: int, cell: tuple[int, int], step: int) -> None:
        self.steps = steps
        self.cell = cell
        self.step = step
        super().__init__(message)


class BezierError(MissionError, ValueError):
    """Control points or parameters of a Bézier curve have the wrong shape or are not finite."""


class TrajectoryError(MissionError, ValueError):
    """A plan, limit or sampling request given to :mod:`mission.trajectory` is malformed."""


class InfeasibleTrajectory(TrajectoryError):
    """No trajectory through the plan respects the limits (8) and the red zones (Remark 3).

    ``segment`` is the index ``j`` of the plan segment from row ``j`` to row ``j + 1`` at fault,
    ``step`` its starting time step, ``cause`` one of ``"speed"``, ``"accel"``, ``"jerk"``,
    ``"red"``; ``value`` and ``limit`` are the certified bound and the design limit (SI units),
    ``None`` for ``"red"``.
    """

    def __init__(
        self,
        message: str,
        *,
        segment: int,
        step: int,
        cause: str,
        value: float | None = None,
        limit: float | None = None,
    ) -> None:
        self.segment = segment
        self.step = step
        self.cause = cause
        self.value = value
        self.limit = limit
        super().__init__(message)


class ControlError(MissionError, ValueError):
    """Bad input to the time-critical controller or the fleet model (shapes, gains, state)."""
