"""The import direction of docs/architecture.md (mission < protocol < ansp, io < the commands; vehicle_sim beside
io): mission/, utm_gcs/protocol/ and utm_gcs/ansp/ stay free of
I/O and clocks, asyncio lives in utm_gcs/io/ (and the three entry points that run its event loop)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = {"utm_gcs.cli", "utm_gcs.demo", "utm_gcs.fly", "utm_gcs.live"}  # the top layer
FORBIDDEN = {
    "mission": {"asyncio", "socket", "pymavlink", "aiomqtt", "paho", "time", "random", "utm_gcs", "vehicle_sim"},
    "utm_gcs/protocol": {"asyncio", "socket", "aiomqtt", "paho", "time", "utm_gcs.io", "utm_gcs.ansp", "utm_gcs.web",
                         "utm_gcs.monitor", "vehicle_sim", *COMMANDS},
    "utm_gcs/ansp": {"asyncio", "socket", "aiomqtt", "paho", "time", "utm_gcs.io", "utm_gcs.web", "vehicle_sim",
                     *COMMANDS},
    "utm_gcs/io": {"vehicle_sim", *COMMANDS},
    "vehicle_sim": {"utm_gcs.io", "utm_gcs.ansp", "utm_gcs.web", *COMMANDS},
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


# ---------------------------------------------------------------- no import circles inside the house

PRODUCT = ("mission", "utm_gcs", "vehicle_sim")


def _module_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """module file -> the module files it imports (type-checking imports included), within ``packages``.
    ``from pkg import name`` counts as an import of ``pkg/name.py`` when that file exists; a package's
    ``__init__`` (its face, re-exporting its modules) has no outgoing arrows."""
    files = {p.relative_to(root).as_posix(): p for pkg in packages for p in (root / pkg).rglob("*.py")}

    def resolve(dotted: str) -> str | None:
        base = dotted.replace(".", "/")
        for candidate in (base + ".py", base + "/__init__.py"):
            if candidate in files:
                return candidate
        return None

    graph: dict[str, set[str]] = {}
    for rel, path in files.items():
        graph[rel] = set()
        if rel.endswith("__init__.py"):
            continue
        package = rel.rsplit("/", 1)[0].replace("/", ".")
        for node in ast.walk(ast.parse(path.read_text(), filename=rel)):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                module = node.module or ""
                if node.level:
                    parts = package.split(".")
                    module = ".".join(parts[:len(parts) - node.level + 1] + ([module] if module else []))
                targets = [f"{module}.{alias.name}" if resolve(f"{module}.{alias.name}") else module
                           for alias in node.names]
            for target in targets:
                found = resolve(target)
                if found is not None and found != rel:
                    graph[rel].add(found)
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_module_imports_itself_through_others() -> None:
    graph = _module_graph(ROOT, PRODUCT)
    assert "vehicle_sim/failsafe.py" in graph and graph["vehicle_sim/autopilot.py"]
    assert _circles(graph) == []


def test_circle_finder_sees_a_type_checking_circle(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from pkg.a import A\n")
    (pkg / "a.py").write_text("from pkg.b import B\nclass A(B): ...\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.a import A\n"
                              "class B: ...\n")
    (pkg / "c.py").write_text("from . import a\nfrom .b import B\n")
    graph = _module_graph(tmp_path, ("pkg",))
    assert graph["pkg/c.py"] == {"pkg/a.py", "pkg/b.py"}
    assert _circles(graph) == [["pkg/a.py", "pkg/b.py"]]
