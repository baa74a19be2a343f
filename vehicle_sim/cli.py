"""The ``vehicle-sim`` command line (filled in by the simulator issue)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print("vehicle-sim: the simulator is not built yet", file=sys.stderr)
    return 2


def run() -> None:
    sys.exit(main())
