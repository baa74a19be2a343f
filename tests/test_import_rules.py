"""The import direction of docs/architecture.md: mission/, utm_gcs/protocol/ and utm_gcs/ansp/ stay free of
I/O and clocks, asyncio lives in utm_gcs/io/ (and the three entry points that run its event loop)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = {
    "mission": {"asyncio", "socket", "pymavlink", "aiomqtt", "paho", "time", "random", "utm_gcs", "vehicle_sim"},
    "utm_gcs/protocol": {"asyncio", "socket", "aiomqtt", "paho", "time", "utm_gcs.io"},
    "utm_gcs/ansp": {"asyncio", "socket", "aiomqtt", "paho", "time", "utm_gcs.io"},
    "vehicle_sim": {"utm_gcs.io", "utm_gcs.ansp", "utm_gcs.cli"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


# utm_gcs's own modules outside io/ (top level and experiments/): no asyncio, except the entry points
# that start an event loop around io/ (asyncio.run) and drive it (demo, fly)
EVENT_LOOP_ENTRY_POINTS = {"utm_gcs/cli.py", "utm_gcs/demo.py", "utm_gcs/fly.py"}


def _outside_io() -> list[Path]:
    return sorted([*(ROOT / "utm_gcs").glob("*.py"), *(ROOT / "utm_gcs" / "experiments").rglob("*.py")])


def _violations(package: str, forbidden: set[str], paths: list[Path] | None = None) -> list[str]:
    found = []
    for path in paths if paths is not None else sorted((ROOT / package).rglob("*.py")):
        for name in _imports(path):
            if any(name == f or name.startswith(f + ".") for f in forbidden):
                found.append(f"{path.relative_to(ROOT)} imports {name}")
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_follow_design(package: str) -> None:
    assert (ROOT / package).is_dir()
    assert _violations(package, FORBIDDEN[package]) == []


def test_asyncio_stays_in_io_outside_the_entry_points() -> None:
    modules = _outside_io()
    assert {"utm_gcs/report.py", "utm_gcs/figures.py", "utm_gcs/experiments/sweep.py"} <= {
        p.relative_to(ROOT).as_posix() for p in modules}
    others = [p for p in modules if p.relative_to(ROOT).as_posix() not in EVENT_LOOP_ENTRY_POINTS]
    assert _violations("utm_gcs", {"asyncio", "aiomqtt", "socket"}, others) == []
    # the exceptions are real (each runs an event loop), so the list cannot quietly grow stale
    for entry in sorted(EVENT_LOOP_ENTRY_POINTS):
        assert "asyncio" in _imports(ROOT / entry), entry


def test_checker_detects_a_forbidden_import(tmp_path: Path) -> None:
    bad = tmp_path / "pkg"
    bad.mkdir()
    (bad / "m.py").write_text("import asyncio\nfrom socket import socket\nfrom .x import y\n")
    assert _imports(bad / "m.py") == {"asyncio", "socket"}
