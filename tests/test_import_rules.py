"""The import direction of design.md: mission/ and utm_gcs/protocol/ stay free of I/O."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = {
    "mission": {"asyncio", "socket", "pymavlink", "aiomqtt", "paho", "time", "random", "utm_gcs", "vehicle_sim"},
    "utm_gcs/protocol": {"asyncio", "socket", "aiomqtt", "paho", "utm_gcs.io"},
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


def _violations(package: str, forbidden: set[str]) -> list[str]:
    found = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for name in _imports(path):
            if any(name == f or name.startswith(f + ".") for f in forbidden):
                found.append(f"{path.relative_to(ROOT)} imports {name}")
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_follow_design(package: str) -> None:
    assert (ROOT / package).is_dir()
    assert _violations(package, FORBIDDEN[package]) == []


def test_checker_detects_a_forbidden_import(tmp_path: Path) -> None:
    bad = tmp_path / "pkg"
    bad.mkdir()
    (bad / "m.py").write_text("import asyncio\nfrom socket import socket\nfrom .x import y\n")
    assert _imports(bad / "m.py") == {"asyncio", "socket"}
