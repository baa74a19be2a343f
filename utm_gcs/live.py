"""The live view of a fleet in flight (``utm-gcs demo`` and ``utm-gcs fly``).

A rich ``Live`` on a terminal, redrawn four times a second from the executor's reports: the phase,
the counts of operations planned / airborne / completed / aborted, the plan time, the current
maximum congestion of the airspace, and one row per vehicle (state, ζ − t, steps in cell, speed
command, reason). Off a terminal, the same events as plain lines.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, TextIO

import numpy as np

from mission.airspace import Zone, congestion
from utm_gcs.io.executor import ExecutorEvent, FleetExecutor, FlightReport

__all__ = ["FleetProgress", "FleetView", "event_line"]


def event_line(e: ExecutorEvent) -> str:
    """One executor event as the console shows it: ``t=   20.0 s  a: started``."""
    return f"t={e.t_s:8.1f} s  {e.op_id}: {e.kind.value}{' — ' + e.reason if e.reason else ''}"


@dataclass
class FleetProgress:
    phase: str = "starting"
    total: int = 0
    planned: int = 0
    rejected: int = 0
    executor: FleetExecutor | None = None
    airspace: Any = None           # the ANSP replica's Airspace (for the current max congestion)
    lines: list[str] = field(default_factory=list)
    plans: dict[str, Any] = field(default_factory=dict)         # op id -> accepted plan cells (the web page's)
    events: list[dict[str, Any]] = field(default_factory=list)  # the event log (the web page's and replay's)

    def log(self, kind: str, op_id: str, t_s: float | None = None, reason: str = "") -> None:
        """One event of the log: accepted, rejected, stale, started, completed, aborted, released."""
        self.events.append({"kind": kind, "op": op_id, "t_s": t_s, "reason": reason})

    def counts(self) -> dict[str, int]:
        reps = self.executor.reports if self.executor else []
        return {"airborne": sum(r.status == "flying" for r in reps),
                "completed": sum(r.status == "completed" for r in reps),
                "aborted": sum(r.status == "aborted" for r in reps)}

    def plan_time(self) -> float | None:
        reps = self.executor.reports if self.executor else []
        ts = [r.zeta[-1][0] for r in reps if r.zeta]
        return max(ts) if ts else None

    def max_kappa_now(self) -> float | None:
        t = self.plan_time()
        a = self.airspace
        if t is None or a is None:
            return None
        s = int(np.clip(np.floor(a.grid.time_to_step(t)), 0, a.grid.n_steps - 1))
        k = congestion(a.d[s], a.q[s], a.eps1, a.eps2)
        free = a.zones[s] != Zone.RED
        return float(k[free].max()) if free.any() else 0.0


def _row(r: FlightReport) -> tuple[str, ...]:
    lag = f"{r.zeta[-1][1] - r.zeta[-1][0]:+.1f}" if r.zeta else "–"
    conf = f"{r.steps_in_cell}/{r.steps_total}" if r.steps_total else "–"
    speed = "–" if np.isnan(r.speed_cmd_m_s) else f"{r.speed_cmd_m_s:.1f}"
    sent = f" ({r.speed_commands} sent)" if r.speed_commands else ""
    return (r.op_id, str(r.system_id), r.status, lag, speed + sent, conf, r.reason[:40])


def _render(p: FleetProgress) -> Any:
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    c = p.counts()
    t = p.plan_time()
    k = p.max_kappa_now()
    head = Text.assemble((f"{p.phase}", "bold"), f"   planned {p.planned}/{p.total}  rejected {p.rejected}  "
                         f"airborne {c['airborne']}  completed {c['completed']}  aborted {c['aborted']}",
                         f"   plan time {t:7.1f} s" if t is not None else "",
                         f"   max κ now {k:.3f}" if k is not None else "")
    if p.executor is None:
        return head
    table = Table(box=None, pad_edge=False)
    for col in ("op", "sysid", "state", "ζ − t (s)", "speed cmd (m/s)", "steps in cell", "reason"):
        table.add_column(col)
    for r in p.executor.reports:
        table.add_row(*_row(r), style={"completed": "green", "aborted": "red"}.get(r.status))
    return Group(head, table)


class FleetView:
    """Rich live view on a terminal; plain lines otherwise."""

    def __init__(self, progress: FleetProgress, err: TextIO, *, live: bool) -> None:
        self.p = progress
        self.err = err
        self.live = None
        if live:
            from rich.console import Console
            from rich.live import Live

            self.live = Live(console=Console(file=err), refresh_per_second=4, get_renderable=lambda: _render(self.p))

    def __enter__(self) -> FleetView:
        if self.live is not None:
            self.live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.live is not None:
            self.live.__exit__(None, None, None)

    def say(self, text: str) -> None:
        if self.live is not None:
            self.live.console.print(text, highlight=False)
        else:
            print(text, file=self.err, flush=True)

    def emit(self, text: str, out: TextIO) -> None:
        """A line for ``out`` (e.g. stdout) that a live view on the same terminal shows once.

        Written to a terminal behind rich's back, a line lands on top of the live area, which rich
        then redraws below it: the status line glued to the text, or left behind as a copy. So while
        the view is live, lines for a terminal go above the live area instead; lines for a file or
        a pipe go there as they are (and are also shown above the live area).
        """
        if self.live is None:
            print(text, file=out, flush=True)
            return
        self.say(text)
        if not getattr(out, "isatty", lambda: False)():
            print(text, file=out, flush=True)

    def phase(self, text: str) -> None:
        self.p.phase = text
        self.say(f"== {text}")
