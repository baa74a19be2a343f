"""The real-world data files shipped with the package (``mission/data/``; provenance and licences in
its README.md): three MovingAI street maps under ``mapf/`` and four ED-269 / ED-318 geozone files
under ``geozones/``.

>>> data_file("mapf/Berlin_1_256.map").name
'Berlin_1_256.map'
>>> sorted(p.name for p in data_files("geozones"))[0]
'ed269_interuss_cis_source_sample.json'
"""

from __future__ import annotations

from pathlib import Path

from mission.errors import ScenarioError

__all__ = ["DATA_DIR", "data_file", "data_files"]

DATA_DIR = Path(__file__).resolve().parent / "data"
_KINDS = {"mapf": "*.map", "geozones": "*.json"}


def data_files(kind: str) -> list[Path]:
    """Every shipped file of ``kind`` (``mapf`` or ``geozones``), sorted by name."""
    if kind not in _KINDS:
        raise ScenarioError(f"no shipped data set {kind!r} (there are: {', '.join(_KINDS)})")
    return sorted((DATA_DIR / kind).glob(_KINDS[kind]))


def data_file(relative: str) -> Path:
    """The path of one shipped file, ``relative`` to the data folder (e.g. ``"mapf/Berlin_1_256.map"``);
    an error names the files there are."""
    kind, _, name = relative.partition("/")
    files = data_files(kind)
    for path in files:
        if path.name == name:
            return path
    raise ScenarioError(f"no shipped data file {relative!r} (there are: {', '.join(p.name for p in files)})")
