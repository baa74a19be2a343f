"""The docstrings of the trajectory and control modules: their examples run, and they name every argument."""

from __future__ import annotations

import doctest
import enum
import importlib
import inspect
import re
from pathlib import Path

import pytest

MODULES = ["mission.bezier", "mission.trajectory", "mission.timecritical", "mission.fleet_model", "mission.datasets",
           "mission.conformance"]


ROOT = Path(__file__).resolve().parents[2]


def _product_modules() -> list[str]:
    """Every module of the product (mission, utm_gcs, vehicle_sim), by dotted name."""
    found = []
    for package in ("mission", "utm_gcs", "vehicle_sim"):
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return found


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0


def test_every_example_in_the_product_runs():
    """A stale example (mission.planners.moves showed its moves in another order) fails here."""
    names = _product_modules()
    assert {"mission.planners", "utm_gcs.protocol.codec", "vehicle_sim.geo"} <= set(names)
    failed, attempted = [], 0
    for name in names:
        if name.endswith("__main__"):
            continue
        flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
        result = doctest.testmod(importlib.import_module(name), optionflags=flags, report=False)
        attempted += result.attempted
        if result.failed:
            failed.append(name)
    assert attempted > 100 and failed == []


def _mentions(doc: str, name: str) -> bool:
    """Whether ``doc`` names the argument ``name`` as a word: anywhere for a name of three letters or more,
    inside a ``code`` span or as a numpydoc field (``name : type``) for a shorter one, which a bare
    substring test would find in any text."""
    word = rf"(?<![\w.]){re.escape(name)}(?!\w)"
    if len(name) > 2 and re.search(word, doc):
        return True
    spans = re.findall(r"`+([^`]+)`+", doc)
    fields = re.findall(r"^\s*((?:\*{0,2}\w+\s*,\s*)*\*{0,2}\w+)\s*:", doc, re.M)
    return any(re.search(word, text) for text in spans + fields)


def _undocumented(module) -> list[str]:
    missing = []
    for attr in module.__all__:
        obj = getattr(module, attr)
        if inspect.isclass(obj) and issubclass(obj, enum.Enum):
            continue
        targets = [(attr, obj)]
        if inspect.isclass(obj):
            targets += [(f"{attr}.{k}", v) for k, v in vars(obj).items() if callable(v) and not k.startswith("_")]
        for label, fn in targets:
            try:
                params = inspect.signature(fn).parameters
            except (TypeError, ValueError):
                continue
            doc = inspect.getdoc(fn) or ""
            missing += [f"{label}({p})" for p in params if p not in ("self", "cls") and not _mentions(doc, p)]
    return missing


ANSP_MODULES = ["utm_gcs.ansp.messages", "utm_gcs.ansp.ledger", "utm_gcs.ansp.machine", "utm_gcs.ansp.replica",
                "utm_gcs.ansp.service", "utm_gcs.ansp.store", "utm_gcs.ansp.audit", "utm_gcs.io.topics",
                "utm_gcs.io.bus", "utm_gcs.io.mqtt", "utm_gcs.io.broker", "utm_gcs.io.ansp_runner",
                "utm_gcs.io.operator", "utm_gcs.io.serve", "utm_gcs.ansp.pgstore", "utm_gcs.io.pgserver"]


@pytest.mark.parametrize("name", [*MODULES, "utm_gcs.experiments.robustness", *ANSP_MODULES])
def test_docstrings_mention_every_argument(name):
    assert _undocumented(importlib.import_module(name)) == []


def test_the_check_catches_an_undocumented_argument():
    import types

    def f(documented, forgotten):
        """Uses ``documented``."""

    fake = types.SimpleNamespace(__all__=["f"], f=f)
    assert _undocumented(fake) == ["f(forgotten)"]

    def g(a, xy, speed):
        """Takes a speed in m/s; ``xy`` is a point."""  # 'a' only as an article: too short to count

    def h(a, xy, speed):
        """Uses ``a``.

        Parameters
        ----------
        xy : tuple
        speed : float
        """

    fake = types.SimpleNamespace(__all__=["g", "h"], g=g, h=h)
    assert _undocumented(fake) == ["g(a)"]
