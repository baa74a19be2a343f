"""Write a benchmark's latest figures into its section of docs/benchmarks.md.

A section is the text between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``; a script run
with ``--write-docs`` replaces it with its new figures and the machine state, so the page is
regenerated rather than edited by hand.
"""

from __future__ import annotations

import os
import platform
import re
import sys
from datetime import datetime, UTC
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"


def machine_state() -> str:
    """One line: date, cores, load average, Python and platform (the figures depend on all of them)."""
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (f"Measured {now} on {os.cpu_count()} cores, load average {load} (1, 5, 15 min), "
            f"Python {platform.python_version()}, {sys.platform}.")


def replace_section(name: str, body: str, path: Path = DOC) -> None:
    """Put ``body`` between the markers of section ``name`` of ``path`` (which must have them)."""
    text = path.read_text()
    pattern = re.compile(rf"(<!-- bench:{re.escape(name)} -->\n).*?(\n<!-- /bench:{re.escape(name)} -->)", re.S)
    if not pattern.search(text):
        raise SystemExit(f"{path}: no section <!-- bench:{name} --> ... <!-- /bench:{name} -->")
    path.write_text(pattern.sub(lambda m: m.group(1) + body.strip() + m.group(2), text, count=1))
