"""Missions as QGroundControl files: the JSON ``.plan`` format and the ``QGC WPL 110`` text format.

Both are read back into the same :class:`MissionItem` list, so a mission can be inspected or
flown from QGroundControl or MAVProxy (``wp load``) and compared after a round trip.

* ``.plan``: ``mission.items`` are ``SimpleItem`` objects with ``command``, ``frame``,
  ``params`` (7 numbers; QGC writes ``null`` for NaN), ``autoContinue`` and ``doJumpId``;
  ``plannedHomePosition`` is ``[lat, lon, alt]``; ``firmwareType`` 3 (ArduPilot), ``vehicleType``
  2 (quadrotor).
* WPL 110: a header line ``QGC WPL 110``, then one tab-separated line per item: index, current,
  frame, command, param1-4, x/lat, y/lon, z/alt, autocontinue. Line 0 is home, as ArduPilot and
  MAVProxy write it.

Positional items (a global frame) carry latitude/longitude in degrees in these files; the
MISSION_ITEM_INT integers are recovered exactly (× 1e7, rounded).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from utm_gcs.protocol.errors import MissionFileError
from utm_gcs.protocol.mission_items import GLOBAL_FRAMES, MissionItem
from utm_gcs.protocol.names import deg_e7

__all__ = ["MissionFileError", "to_qgc_plan", "from_qgc_plan", "to_wpl", "from_wpl"]


def _xy_out(item: MissionItem) -> tuple[float, float]:
    if item.frame in GLOBAL_FRAMES:
        return item.x / 1e7, item.y / 1e7
    return float(item.x), float(item.y)


def _xy_in(frame: int, x: float, y: float) -> tuple[int, int]:
    if frame in GLOBAL_FRAMES:
        return deg_e7(x), deg_e7(y)
    return int(round(x)), int(round(y))


def _json_number(v: float) -> float | None:
    return None if isinstance(v, float) and math.isnan(v) else v


def to_qgc_plan(items: Sequence[MissionItem], home: MissionItem, *, cruise_speed_m_s: float = 10.0,
                hover_speed_m_s: float = 5.0) -> dict[str, Any]:
    """A QGroundControl ``.plan`` document (a dict to ``json.dump``) for ``items`` after ``home``."""
    out = []
    for n, item in enumerate(items, start=1):
        x, y = _xy_out(item)
        out.append({"type": "SimpleItem", "command": item.command, "frame": item.frame, "doJumpId": n,
                    "autoContinue": bool(item.autocontinue),
                    "params": [_json_number(v) for v in (item.param1, item.param2, item.param3, item.param4, x, y,
                                                         item.z)]})
    return {"fileType": "Plan", "version": 1, "groundStation": "utm-gcs",
            "mission": {"version": 2, "firmwareType": 3, "vehicleType": 2, "cruiseSpeed": cruise_speed_m_s,
                        "hoverSpeed": hover_speed_m_s, "plannedHomePosition": [home.lat_deg, home.lon_deg, home.z],
                        "items": out},
            "geoFence": {"version": 2, "circles": [], "polygons": []},
            "rallyPoints": {"version": 2, "points": []}}


def from_qgc_plan(doc: dict[str, Any] | str) -> tuple[MissionItem, list[MissionItem]]:
    """Read a ``.plan`` document (dict or JSON text): ``(home, items)``."""
    if isinstance(doc, str):
        try:
            doc = json.loads(doc)
        except json.JSONDecodeError as exc:
            raise MissionFileError(f".plan: not JSON: {exc}") from exc
    try:
        if doc["fileType"] != "Plan":
            raise MissionFileError(f".plan: fileType is {doc['fileType']!r}, not 'Plan'")
        mission = doc["mission"]
        lat, lon, alt = (float(v) for v in mission["plannedHomePosition"])
        raw_items = mission["items"]
    except (KeyError, TypeError, ValueError) as exc:
        raise MissionFileError(f".plan: missing or malformed mission/plannedHomePosition ({exc})") from None
    home = MissionItem.at(16, lat, lon, alt, frame=0)
    items = []
    for n, it in enumerate(raw_items):
        try:
            if it.get("type") != "SimpleItem":
                raise MissionFileError(f".plan: item {n} is a {it.get('type')!r}; only SimpleItem is supported")
            p = [math.nan if v is None else float(v) for v in it["params"]]
            if len(p) != 7:
                raise MissionFileError(f".plan: item {n} has {len(p)} params, not 7")
            frame = int(it["frame"])
            x, y = _xy_in(frame, p[4], p[5])
            items.append(MissionItem(int(it["command"]), frame, p[0], p[1], p[2], p[3], x, y, p[6],
                                     int(bool(it.get("autoContinue", True)))))
        except (KeyError, TypeError, ValueError) as exc:
            raise MissionFileError(f".plan: item {n}: {exc}") from None
    return home, items


def to_wpl(items: Sequence[MissionItem], home: MissionItem) -> str:
    """The mission as ``QGC WPL 110`` text, home first."""
    lines = ["QGC WPL 110"]
    for n, item in enumerate([home, *items]):
        x, y = _xy_out(item)
        fields = [n, 1 if n == 0 else 0, item.frame, item.command, item.param1, item.param2, item.param3,
                  item.param4, x, y, item.z, item.autocontinue]
        lines.append("\t".join(_fmt(v) for v in fields))
    return "\n".join(lines) + "\n"


def _fmt(v: float | int) -> str:
    if isinstance(v, int):
        return str(v)
    return repr(float(v)) if not float(v).is_integer() else f"{v:.1f}"


def from_wpl(text: str) -> tuple[MissionItem, list[MissionItem]]:
    """Read ``QGC WPL 110`` text: ``(home, items)``."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or lines[0].strip() != "QGC WPL 110":
        raise MissionFileError("WPL: the first line must be 'QGC WPL 110'")
    parsed = []
    for n, line in enumerate(lines[1:], start=2):
        f = line.split("\t") if "\t" in line else line.split()
        if len(f) != 12:
            raise MissionFileError(f"WPL line {n}: {len(f)} fields, expected 12")
        try:
            index, frame, command = int(f[0]), int(f[2]), int(f[3])
            p = [float(v) for v in f[4:11]]
            auto = int(f[11])
        except ValueError as exc:
            raise MissionFileError(f"WPL line {n}: {exc}") from None
        if index != len(parsed):
            raise MissionFileError(f"WPL line {n}: index {index}, expected {len(parsed)}")
        x, y = _xy_in(frame, p[4], p[5])
        parsed.append(MissionItem(command, frame, p[0], p[1], p[2], p[3], x, y, p[6], auto))
    if not parsed:
        raise MissionFileError("WPL: no home line")
    return parsed[0], parsed[1:]
