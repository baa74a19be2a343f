"""Periodic tasks on simulated time, as AP_Scheduler runs them.

Simulated time advances in physics steps and is kept to whole nanoseconds
(:meth:`vehicle_sim.sim.Simulation.advance_to` rounds it), so a due time is kept on the same
grid: summed unrounded, 0.1 s steps drift by 1e-9 s in about 5,000 simulated seconds and a task
then runs one physics step late.
"""

from __future__ import annotations

__all__ = ["next_due"]


def next_due(due: float, now: float, period: float) -> float:
    """The next run of a task due at ``due`` and run at ``now``: on its own beat, unless it fell a
    whole period behind (AP_Scheduler does not run a task twice to catch up)."""
    return round(due + period if now - due < period else now + period, 9)
