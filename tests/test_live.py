"""The live fleet view: what a user watching `utm-gcs fly` / `utm-gcs demo` reads off the table."""

from __future__ import annotations

import io
from types import SimpleNamespace

import numpy as np
from rich.console import Console

from mission.scenario import load_scenario
from utm_gcs.io.executor import FlightReport
from utm_gcs.live import FleetProgress, FleetView, _render


def _text(progress: FleetProgress) -> str:
    console = Console(file=io.StringIO(), width=140, record=True)
    console.print(_render(progress))
    return console.export_text()


def test_the_table_shows_each_vehicle_and_the_fleet_counts() -> None:
    a = FlightReport("a", 1, status="flying", steps_total=4, steps_in_cell=4, speed_cmd_m_s=2.04, speed_commands=7)
    a.zeta = [(10.0, 11.5), (110.0, 108.8)]
    b = FlightReport("b", 2, status="aborted", reason="abort rule (9): |ζ − t| > θ", steps_total=3, steps_in_cell=2)
    sc = load_scenario("fig1")
    airspace = sc.airspace()
    progress = FleetProgress(phase="flying", total=3, planned=2, rejected=1,
                             executor=SimpleNamespace(reports=[a, b]), airspace=airspace)
    text = _text(progress)
    assert "planned 2/3" in text and "rejected 1" in text and "airborne 1" in text and "aborted 1" in text
    assert "plan time   110.0 s" in text  # the latest ζ sample's plan time
    row_a = next(line for line in text.splitlines() if line.startswith("a "))
    assert "-1.2" in row_a and "2.0 (7 sent)" in row_a and "4/4" in row_a
    row_b = next(line for line in text.splitlines() if line.startswith("b "))
    assert "aborted" in row_b and "2/3" in row_b and "abort rule (9)" in row_b
    # the empty fig1 airspace at 110 s (step 11): the highest κ(0, q) = tanh(ε1 / q) is at the smallest free q
    q_min = int(airspace.q[11][~airspace.red[11]].min())
    assert f"max κ now {np.tanh(0.1 / q_min):.3f}" in text


def test_off_a_terminal_the_view_prints_plain_lines() -> None:
    err = io.StringIO()
    with FleetView(FleetProgress(), err, live=False) as view:
        view.phase("planning")
        view.say("a: started")
    assert err.getvalue() == "== planning\na: started\n"


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_on_a_terminal_each_line_is_shown_once_above_the_live_view() -> None:
    """stdout and stderr on one terminal (as a user runs `utm-gcs fly`): an event line printed to stdout behind
    rich's back appeared twice and left the status line glued to it; through the view it is written once."""
    term = _Terminal()
    with FleetView(FleetProgress(phase="flying fig1", total=2), term, live=True) as view:
        view.emit("flying 2 operation(s) of fig1 on systems [1, 2] over udpout:127.0.0.1:14550", term)
        view.emit("t=    20.0 s  a: started", term)
    text = term.getvalue()
    assert text.count("a: started") == 1 and text.count("flying 2 operation(s)") == 1
    # a file or pipe on stdout still gets every line, and the terminal shows it above the view
    piped, term = io.StringIO(), _Terminal()
    with FleetView(FleetProgress(), term, live=True) as view:
        view.emit("t=    20.0 s  a: started", piped)
    assert piped.getvalue() == "t=    20.0 s  a: started\n" and term.getvalue().count("a: started") == 1
