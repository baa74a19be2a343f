"""UAS geographical zones from EUROCAE ED-269 and ED-318 files, rasterised onto the grid.

Formats read (both are JSON; the real files shipped in ``mission/data/geozones/`` are the test set):

* **ED-269** — either wrapper seen in published data: ``{title, description, features: [...]}``
  or ``{formatVersion, createdAt, UASZoneList: [...]}``. Each zone has ``identifier``,
  ``restriction`` and ``geometry``, a list of volumes with ``uomDimensions`` (``M``/``FT``),
  ``lowerLimit``/``upperLimit`` with ``lower``/``upperVerticalReference`` (``AGL``/``AMSL``) and a
  ``horizontalProjection`` that is a ``Polygon`` (GeoJSON rings) or a ``Circle`` (``center``
  [lon, lat], ``radius`` in metres).
* **ED-318** — a GeoJSON ``FeatureCollection``; ``properties`` carry ``identifier``, ``type`` (the
  restriction) and ``name`` (a string or a list of ``{text, lang}``). Geometries are ``Polygon``,
  ``MultiPolygon``, ``GeometryCollection`` of those, or ``Point`` with ``extent`` ``{subType:
  "Circle", radius}`` (metres); each carries its own ``layer`` ``{lower, lowerReference, upper,
  upperReference, uom}`` (``m``/``ft``; references ``AGL``/``AMSL``/``WGS84``).

Rules (each a decision; README repeats them):

* **Restriction → zone class.** ``PROHIBITED`` → red; ``REQ_AUTHORISATION`` (ED-269 spelling),
  ``REQ_AUTHORIZATION`` (ED-318 spelling; both accepted in both formats) and ``CONDITIONAL`` →
  yellow; ``NO_RESTRICTION`` → green, drawn as a zone (its cells are green even where the
  map's default is another class, unless a more restrictive zone also covers them). Any other
  value is an error.
* **Vertical limits.** The flight layer is ``alt_m`` above the grid origin. We assume flat
  ground at the origin's altitude ``Grid.origin_alt_m``, which is taken as the ground elevation
  in the zone file's datum: the flight is at ``alt_m`` AGL and at ``origin_alt_m + alt_m``
  AMSL; ``WGS84`` (ellipsoidal) limits are compared with the same number, since we carry no
  geoid model (the geoid–ellipsoid separation, ~50 m in Switzerland, is the caller's to fold
  into ``origin_alt_m``). A volume applies when ``lower <= altitude <= upper`` (closed: a flight
  exactly on a limit is inside). ``FT`` is 0.3048 m. A null ``lowerLimit`` is the surface, a null
  ``upperLimit`` is unlimited; numeric strings (``"0"`` in InterUSS data) are read as numbers.
  An ED-318 geometry without ``layer`` applies at every altitude (the conservative reading).
* **Circles are rasterised exactly**, not as polygons: a sample point is inside when its
  distance to the centre in the grid's local ENU plane is at most the radius (the plane
  distance differs from the geodesic one by far less than a millimetre over a few kilometres).
* **Partly covered cells**: as every importer in :mod:`mission.zonemaps`, each cell is sampled
  on a 4 × 4 lattice and the most restrictive applicable zone covering any sample wins.
* **Zones outside the grid** are skipped silently, since a national file covers far more than
  one grid; a file none of whose zones reaches the grid (at any altitude) is an error, because
  that is almost always a wrong grid origin.
* **Time applicability** is parsed into :class:`Applicability` (start and end, weekly schedule
  in UTC) and used in one of three ways: ``at=None`` applies every zone whatever its schedule
  (conservative, the default); ``at`` applies the zones active at one UTC instant; ``utc_epoch``
  anchors the plan clock (step k at ``utc_epoch + epoch_s + k·dt_s``) and gives a
  ``(n_steps, nx, ny)`` map in which each zone holds only at the steps it is active.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from datetime import time as daytime, UTC
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.airspace import Zone
from mission.errors import ScenarioError
from mission.grid import Grid
from mission.zonemaps import cell_samples, check_lonlat, combine_covers, grid_span, polygon_cover

__all__ = ["GeoZone", "Volume", "VerticalLimits", "Applicability", "DailyPeriod", "RESTRICTION_ZONES",
           "read_ed269", "read_ed318", "rasterise_geozones", "rasterise_geozones_over_time", "utc_instant",
           "zones_from_ed269", "zones_from_ed318"]

RESTRICTION_ZONES = {"PROHIBITED": Zone.RED, "REQ_AUTHORISATION": Zone.YELLOW, "REQ_AUTHORIZATION": Zone.YELLOW,
                     "CONDITIONAL": Zone.YELLOW, "NO_RESTRICTION": Zone.GREEN}
_UNITS_M = {"m": 1.0, "ft": 0.3048}
_REFERENCES = ("AGL", "AMSL", "WGS84")
_DAYS = ("MON", "TUE", "WED", "THU", "FRI", "SAT", "SUN")


@dataclass(frozen=True)
class VerticalLimits:
    """A volume's vertical extent in metres; ``lower_ref``/``upper_ref`` are AGL, AMSL or WGS84."""

    lower_m: float
    lower_ref: str
    upper_m: float
    upper_ref: str

    def contains(self, alt_agl_m: float, ground_m: float) -> bool:
        """True when a flight ``alt_agl_m`` above flat ground at ``ground_m`` lies within the limits."""
        def height(ref: str) -> float:
            return alt_agl_m if ref == "AGL" else ground_m + alt_agl_m

        return self.lower_m <= height(self.lower_ref) and height(self.upper_ref) <= self.upper_m


@dataclass(frozen=True, eq=False)
class Volume:
    """One horizontal shape with its vertical limits: ``rings`` (lon/lat polygon) or ``circle``."""

    limits: VerticalLimits
    rings: list | None = None
    circle: tuple[float, float, float] | None = None  # lon_deg, lat_deg, radius_m


@dataclass(frozen=True)
class DailyPeriod:
    """A weekly schedule entry: ``days`` (MON…SUN, or ANY) from ``start`` to ``end`` (UTC times of day)."""

    days: frozenset[str]
    start: daytime | None = None
    end: daytime | None = None

    def contains(self, when: datetime) -> bool:
        """True when ``when`` (timezone-aware) is on one of the days, between start and end inclusive.

        ``days`` are matched against the UTC date of ``when``; a period whose end is before its
        start runs overnight (22:00–06:00 on FRI holds Friday 00:00–06:00 and 22:00–24:00).
        """
        w = when.astimezone(UTC)
        if self.days and "ANY" not in self.days and _DAYS[w.weekday()] not in self.days:
            return False
        t = w.timetz()
        lo = self.start or daytime(0, 0, tzinfo=UTC)
        hi = self.end or daytime(23, 59, 59, 999999, tzinfo=UTC)
        return lo <= t <= hi if lo <= hi else (t >= lo or t <= hi)


@dataclass(frozen=True)
class Applicability:
    """When a zone applies: ``start``–``end`` (None = unbounded) and, if any, a weekly schedule."""

    permanent: bool = True
    start: datetime | None = None
    end: datetime | None = None
    schedule: tuple[DailyPeriod, ...] = ()

    def contains(self, when: datetime) -> bool:
        if self.start is not None and when < self.start:
            return False
        if self.end is not None and when > self.end:
            return False
        return not self.schedule or any(p.contains(when) for p in self.schedule)


@dataclass(frozen=True, eq=False)
class GeoZone:
    """One zone of an ED-269/ED-318 file, normalised.

    ``index`` is its position in the file, ``zone`` the class from :data:`RESTRICTION_ZONES`.
    """

    index: int
    identifier: str
    name: str
    restriction: str
    zone: Zone
    volumes: tuple[Volume, ...]
    applicability: tuple[Applicability, ...] = ()

    def active_at(self, when: datetime) -> bool:
        """True when ``when`` (timezone-aware) falls in any applicability entry (or there is none)."""
        return not self.applicability or any(a.contains(when) for a in self.applicability)


# -- reading ----------------------------------------------------------------------------------------
def _load(source: str | Path | dict) -> tuple[Any, str]:
    if isinstance(source, dict):
        return source, "geozones"
    try:
        return json.loads(Path(source).read_text()), str(source)
    except OSError as exc:
        raise ScenarioError(f"cannot read zone file: {exc.strerror or exc}", where=str(source)) from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"not valid JSON: {exc}", where=str(source)) from exc


def _get(doc: dict, key: str, where: str, types: type | tuple[type, ...], *, required: bool = True) -> Any:
    """``doc[key]`` checked against ``types``; missing (when required) or mistyped raises, naming the key."""
    if key not in doc:
        if required:
            raise ScenarioError(f"missing required key {key!r}", where=where)
        return None
    v = doc[key]
    if not isinstance(v, types):
        names = " or ".join(t.__name__ for t in (types if isinstance(types, tuple) else (types,)))
        raise ScenarioError(f"key {key!r} must be {names}, got {type(v).__name__} {v!r}", where=where)
    return v


def _number(v: Any, where: str, key: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, str):
        try:
            v = float(v)
        except ValueError:
            raise ScenarioError(f"key {key!r} must be a number, got {v!r}", where=where) from None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"key {key!r} must be a finite number, got {v!r}", where=where)
    return float(v)


def _restriction(v: Any, where: str, key: str) -> tuple[str, Zone]:
    code = RESTRICTION_ZONES.get(v.upper()) if isinstance(v, str) else None
    if code is None:
        raise ScenarioError(f"key {key!r}: unknown restriction {v!r} (expected one of "
                            f"{', '.join(RESTRICTION_ZONES)})", where=where)
    return v.upper(), code


def _limits(doc: dict, where: str, keys: tuple[str, str, str, str, str]) -> VerticalLimits:
    """Vertical limits from ``doc``; ``keys`` name its lower, lower reference, upper, upper reference, unit."""
    lower, lower_ref, upper, upper_ref, uom = (_get(doc, k, where, object) for k in keys)
    scale = _UNITS_M.get(uom.lower()) if isinstance(uom, str) else None
    if scale is None:
        raise ScenarioError(f"key {keys[4]!r} must be M or FT, got {uom!r}", where=where)
    refs = []
    for ref, key in ((lower_ref, keys[1]), (upper_ref, keys[3])):
        if not isinstance(ref, str) or ref.upper() not in _REFERENCES:
            raise ScenarioError(f"key {key!r} must be one of {', '.join(_REFERENCES)}, got {ref!r}", where=where)
        refs.append(ref.upper())
    lo, hi = _number(lower, where, keys[0]), _number(upper, where, keys[2])
    if lo is not None and hi is not None and refs[0] == refs[1] and lo > hi:
        raise ScenarioError(f"key {keys[0]!r} = {lo:g} is above {keys[2]!r} = {hi:g} ({refs[0]})", where=where)
    return VerticalLimits(lower_m=-math.inf if lo is None else lo * scale, lower_ref=refs[0],
                          upper_m=math.inf if hi is None else hi * scale, upper_ref=refs[1])


def _rings(coords: Any, where: str) -> list:
    if not isinstance(coords, list) or not coords:
        raise ScenarioError("key 'coordinates' must be a non-empty list of rings", where=where)
    polygon_cover(coords, np.zeros((0, 2)), where)  # validates every ring and position
    return coords


def _circle(center: Any, radius: Any, where: str) -> tuple[float, float, float]:
    if not (isinstance(center, list) and len(center) >= 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in center[:2])):
        raise ScenarioError(f"circle centre must be [lon, lat] numbers, got {center!r}", where=where)
    check_lonlat(np.asarray([center[:2]], dtype=np.float64), where)
    r = _number(radius, where, "radius")
    if r is None or r <= 0:
        raise ScenarioError(f"key 'radius' must be a positive number of metres, got {radius!r}", where=where)
    return (float(center[0]), float(center[1]), r)


def _iso(v: Any, where: str, key: str, kind: type = datetime) -> Any:
    """An ISO 8601 date-time (``kind=datetime``) or time of day (``kind=daytime``), UTC unless stated; None stays."""
    if v is None:
        return None
    try:
        t = kind.fromisoformat(v) if isinstance(v, str) else None
    except ValueError:
        t = None
    if t is None:
        what = "an ISO 8601 date-time" if kind is datetime else "a time of day HH:MM:SS"
        raise ScenarioError(f"key {key!r} must be {what}, got {v!r}", where=where)
    return t if t.tzinfo else t.replace(tzinfo=UTC)


def utc_instant(v: Any, where: str, key: str) -> datetime:
    """``v`` as a timezone-aware datetime (ISO 8601, UTC when no offset is given); raises :class:`ScenarioError`."""
    if isinstance(v, datetime):  # TOML parses an unquoted date-time itself
        return v if v.tzinfo else v.replace(tzinfo=UTC)
    if not isinstance(v, str):
        raise ScenarioError(f"key {key!r} must be an ISO 8601 date-time, got {v!r}", where=where)
    return _iso(v, where, key)


def _applicability(items: Any, where: str, key: str) -> tuple[Applicability, ...]:
    if items is None:
        return ()
    if not isinstance(items, list):
        raise ScenarioError(f"key {key!r} must be a list", where=where)
    out = []
    for n, a in enumerate(items):
        w = f"{where}.{key}[{n}]"
        if not isinstance(a, dict):
            raise ScenarioError("must be an object", where=w)
        periods = []
        sched = a.get("schedule", a.get("dailyPeriod")) or []
        if not isinstance(sched, list):
            raise ScenarioError("key 'schedule' must be a list", where=w)
        for m, p in enumerate(sched):
            wp = f"{w}.schedule[{m}]"
            if not isinstance(p, dict):
                raise ScenarioError("must be an object", where=wp)
            days = p.get("day") or []
            if not isinstance(days, list) or any(d not in _DAYS + ("ANY",) for d in days):
                raise ScenarioError(f"key 'day' must list MON…SUN or ANY, got {days!r}", where=wp)
            start, end = (_iso(p.get(k), wp, k, daytime) for k in ("startTime", "endTime"))
            if days or start or end:  # InterUSS data carries an all-empty placeholder period
                periods.append(DailyPeriod(frozenset(days), start, end))
        out.append(Applicability(permanent=str(a.get("permanent", "YES")).upper() == "YES",
                                 start=_iso(a.get("startDateTime"), w, "startDateTime"),
                                 end=_iso(a.get("endDateTime"), w, "endDateTime"), schedule=tuple(periods)))
    return tuple(out)


def _label(where: str, n: int, identifier: str, name: str) -> str:
    return f"{where}: feature {n} ({identifier}{': ' + name if name and name != identifier else ''})"


def read_ed269(source: str | Path | dict) -> tuple[GeoZone, ...]:
    """The zones of an ED-269 file (either wrapper; module notes); schema errors raise :class:`ScenarioError`.

    The error's ``where`` names the file, the feature (index, identifier and name) and the key.
    """
    doc, where = _load(source)
    if isinstance(doc, dict) and isinstance(doc.get("features"), list):
        items = doc["features"]
    elif isinstance(doc, dict) and isinstance(doc.get("UASZoneList"), list):
        items = doc["UASZoneList"]
    else:
        raise ScenarioError("not an ED-269 document: expected {title, description, features: [...]} or "
                            "{formatVersion, createdAt, UASZoneList: [...]}", where=where)
    zones = []
    for n, feat in enumerate(items):
        if not isinstance(feat, dict):
            raise ScenarioError("must be an object", where=f"{where}: feature {n}")
        ident = _get(feat, "identifier", f"{where}: feature {n}", str)
        name = _get(feat, "name", f"{where}: feature {n} ({ident})", (str, type(None)), required=False) or ""
        label = _label(where, n, ident, name)
        restriction, code = _restriction(_get(feat, "restriction", label, str), label, "restriction")
        geoms = _get(feat, "geometry", label, list)
        if not geoms:
            raise ScenarioError("key 'geometry' has no volumes", where=label)
        volumes = []
        for m, g in enumerate(geoms):
            wg = f"{label}.geometry[{m}]"
            if not isinstance(g, dict):
                raise ScenarioError("must be an object", where=wg)
            limits = _limits(g, wg, ("lowerLimit", "lowerVerticalReference", "upperLimit", "upperVerticalReference",
                                     "uomDimensions"))
            hp = _get(g, "horizontalProjection", wg, dict)
            wh = f"{wg}.horizontalProjection"
            kind = _get(hp, "type", wh, str)
            if kind == "Polygon":
                volumes.append(Volume(limits, rings=_rings(_get(hp, "coordinates", wh, list), wh)))
            elif kind == "Circle":
                centre, radius = _get(hp, "center", wh, list), _get(hp, "radius", wh, object)
                volumes.append(Volume(limits, circle=_circle(centre, radius, wh)))
            else:
                raise ScenarioError(f"key 'type' must be Polygon or Circle, got {kind!r}", where=wh)
        zones.append(GeoZone(n, ident, name, restriction, code, tuple(volumes),
                             _applicability(feat.get("applicability"), label, "applicability")))
    return tuple(zones)


def _text(v: Any, where: str, key: str) -> str:
    """An ED-318 text: a string, or a list of ``{text, lang}`` (English preferred)."""
    if v is None or isinstance(v, str):
        return v or ""
    if isinstance(v, list) and all(isinstance(t, dict) and isinstance(t.get("text"), str) for t in v):
        english = [t["text"] for t in v if str(t.get("lang", "")).startswith("en")]
        return (english or [t["text"] for t in v] or [""])[0]
    raise ScenarioError(f"key {key!r} must be a string or a list of {{text, lang}}, got {v!r}", where=where)


def _ed318_volumes(geom: Any, where: str, inherited: Any = None) -> list[Volume]:
    if not isinstance(geom, dict):
        raise ScenarioError("key 'geometry' must be a GeoJSON geometry object", where=where)
    kind = _get(geom, "type", where, str)
    layer = geom.get("layer", inherited)
    if kind == "GeometryCollection":
        parts = _get(geom, "geometries", where, list)
        return [v for m, g in enumerate(parts) for v in _ed318_volumes(g, f"{where}.geometries[{m}]", layer)]
    if layer is None:
        limits = VerticalLimits(-math.inf, "AGL", math.inf, "AGL")
    else:
        if not isinstance(layer, dict):
            raise ScenarioError("key 'layer' must be an object", where=where)
        limits = _limits(layer, f"{where}.layer", ("lower", "lowerReference", "upper", "upperReference", "uom"))
    if kind == "Polygon":
        return [Volume(limits, rings=_rings(_get(geom, "coordinates", where, list), where))]
    if kind == "MultiPolygon":
        polys = _get(geom, "coordinates", where, list)
        return [Volume(limits, rings=_rings(p, f"{where}.coordinates[{m}]")) for m, p in enumerate(polys)]
    if kind == "Point":
        extent = _get(geom, "extent", where, dict)
        if extent.get("subType") != "Circle":
            raise ScenarioError(f"key 'extent.subType' must be Circle, got {extent.get('subType')!r}", where=where)
        return [Volume(limits, circle=_circle(_get(geom, "coordinates", where, list),
                                              _get(extent, "radius", f"{where}.extent", object), where))]
    raise ScenarioError(f"geometry type must be Polygon, MultiPolygon, GeometryCollection or Point with a "
                        f"circle extent, got {kind!r}", where=where)


def read_ed318(source: str | Path | dict) -> tuple[GeoZone, ...]:
    """The zones of an ED-318 GeoJSON FeatureCollection (module notes); schema errors raise :class:`ScenarioError`."""
    doc, where = _load(source)
    if not (isinstance(doc, dict) and doc.get("type") == "FeatureCollection"
            and isinstance(doc.get("features"), list)):
        raise ScenarioError("not an ED-318 document: expected a GeoJSON FeatureCollection with 'features'",
                            where=where)
    zones = []
    for n, feat in enumerate(doc["features"]):
        wf = f"{where}: feature {n}"
        if not isinstance(feat, dict) or feat.get("type") != "Feature":
            raise ScenarioError("must be a GeoJSON Feature", where=wf)
        props = _get(feat, "properties", wf, dict)
        ident = _get(props, "identifier", wf, str)
        label = _label(where, n, ident, _text(props.get("name"), f"{wf} ({ident})", "name"))
        restriction, code = _restriction(_get(props, "type", label, str), label, "type")
        volumes = _ed318_volumes(_get(feat, "geometry", label, dict), f"{label}.geometry")
        zones.append(GeoZone(n, ident, _text(props.get("name"), label, "name"), restriction, code, tuple(volumes),
                             _applicability(props.get("limitedApplicability"), label, "limitedApplicability")))
    return tuple(zones)


# -- rasterising ------------------------------------------------------------------------------------
def _applicable_covers(zones: Sequence[GeoZone], grid: Grid, alt_m: float, samples: int,
                       where: str) -> list[tuple[GeoZone, NDArray[np.bool_]]]:
    """Per zone volume that applies at ``alt_m``, its sample mask; raises if no zone reaches the grid."""
    alt = float(alt_m)
    if not math.isfinite(alt):
        raise ValueError(f"alt_m must be finite, got {alt_m!r}")
    enu, lonlat = cell_samples(grid, samples)
    covers = []
    reached = False
    for z in zones:
        for v in z.volumes:
            if v.circle is not None:
                lon, lat, r = v.circle
                c = grid.geodetic_to_enu([lat, lon, grid.origin_alt_m])[:2]
                inside = np.hypot(enu[:, 0] - c[0], enu[:, 1] - c[1]) <= r
            else:
                inside = polygon_cover(v.rings, lonlat, where)
            if inside.any():
                reached = True
                if v.limits.contains(alt, grid.origin_alt_m):
                    covers.append((z, inside))
    if zones and not reached:
        raise ScenarioError(f"none of its {len(zones)} zones reaches the grid ({grid_span(grid)}; check grid.origin)",
                            where=where)
    return covers


def rasterise_geozones(zones: Sequence[GeoZone], grid: Grid, *, alt_m: float, default: int = Zone.GREEN,
                       at: datetime | None = None, samples: int = 4, where: str = "geozones") -> NDArray[np.uint8]:
    """(nx, ny) zone codes of the zones that apply to the flight layer ``alt_m`` above the grid origin.

    Parameters
    ----------
    zones : sequence of GeoZone
        From :func:`read_ed269` or :func:`read_ed318`.
    grid : Grid
        Its ``origin_alt_m`` is the (flat) ground elevation for AMSL/WGS84 limits.
    alt_m : float
        Flight layer, metres above the grid origin (AGL).
    default : int
        Zone code of cells no applicable zone covers.
    at : datetime or None
        Timezone-aware UTC instant: only zones active then apply; None applies every zone.

    Returns
    -------
    (nx, ny) uint8 ndarray
        Zone codes (module notes give the rules).

    Raises
    ------
    ScenarioError
        When no zone of the file reaches the grid at any altitude (``where`` names the file).
    """
    if at is not None and at.tzinfo is None:
        raise ValueError("at must be timezone-aware")
    covers = _applicable_covers(zones, grid, alt_m, samples, where)
    return combine_covers(grid, [(int(z.zone), m) for z, m in covers if at is None or z.active_at(at)],
                          default=default, samples=samples)


def rasterise_geozones_over_time(zones: Sequence[GeoZone], grid: Grid, *, alt_m: float, utc_epoch: datetime,
                                 default: int = Zone.GREEN, samples: int = 4,
                                 where: str = "geozones") -> NDArray[np.uint8]:
    """(n_steps, nx, ny) zone codes with each zone applied only at the steps it is active.

    Step ``k`` is at UTC ``utc_epoch + grid.epoch_s + k · grid.dt_s`` seconds: ``utc_epoch`` anchors
    the plan clock to UTC. Other parameters and the rules are those of :func:`rasterise_geozones`.
    """
    if utc_epoch.tzinfo is None:
        raise ValueError("utc_epoch must be timezone-aware")
    covers = _applicable_covers(zones, grid, alt_m, samples, where)
    if not covers:
        return np.full(grid.shape, default, dtype=np.uint8)
    times = [utc_epoch + timedelta(seconds=float(t)) for t in grid.step_time_s(np.arange(grid.n_steps))]
    active = np.array([[z.active_at(t) for t in times] for z, _ in covers], dtype=bool)  # (n_covers, n_steps)
    out = np.empty(grid.shape, dtype=np.uint8)
    patterns, which = np.unique(active.T, axis=0, return_inverse=True)  # steps with the same active zones
    for n, pattern in enumerate(patterns):
        on = [(int(z.zone), m) for (z, m), active_now in zip(covers, pattern) if active_now]
        out[which.ravel() == n] = combine_covers(grid, on, default=default, samples=samples)
    return out


def _zones_from(zones: tuple[GeoZone, ...], source: str | Path | dict, grid: Grid, alt_m: float, default: int,
                at: datetime | None, utc_epoch: datetime | None) -> NDArray[np.uint8]:
    where = "geozones" if isinstance(source, dict) else str(source)
    if utc_epoch is not None:
        if at is not None:
            raise ValueError("give at or utc_epoch, not both")
        return rasterise_geozones_over_time(zones, grid, alt_m=alt_m, utc_epoch=utc_epoch, default=default,
                                            where=where)
    return rasterise_geozones(zones, grid, alt_m=alt_m, default=default, at=at, where=where)


def zones_from_ed269(source: str | Path | dict, grid: Grid, *, alt_m: float, default: int = Zone.GREEN,
                     at: datetime | None = None, utc_epoch: datetime | None = None) -> NDArray[np.uint8]:
    """Zone codes of an ED-269 file: (nx, ny), or (n_steps, nx, ny) on the plan clock when ``utc_epoch`` is given.

    :func:`read_ed269`, then :func:`rasterise_geozones` or :func:`rasterise_geozones_over_time`.
    """
    return _zones_from(read_ed269(source), source, grid, alt_m, default, at, utc_epoch)


def zones_from_ed318(source: str | Path | dict, grid: Grid, *, alt_m: float, default: int = Zone.GREEN,
                     at: datetime | None = None, utc_epoch: datetime | None = None) -> NDArray[np.uint8]:
    """Zone codes of an ED-318 file: (nx, ny), or (n_steps, nx, ny) on the plan clock when ``utc_epoch`` is given.

    :func:`read_ed318`, then :func:`rasterise_geozones` or :func:`rasterise_geozones_over_time`.
    """
    return _zones_from(read_ed318(source), source, grid, alt_m, default, at, utc_epoch)
