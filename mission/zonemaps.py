"""Zone maps from real-world formats, rasterised onto the grid.

Sources:

* text rows: one string per row of cells, **north row first**, characters ``G``, ``Y``, ``R``
  (``.`` is accepted for green);
* a colour-coded image (PNG): red, yellow and green pixels as in the paper's Fig. 3, north up;
  the image must be ``(k·ny) × (k·nx)`` pixels for an integer k ≥ 1;
* GeoJSON polygons (WGS84 lon/lat) with a ``zone`` property (``red``/``yellow``/``green`` or
  ``R``/``Y``/``G``);
* MovingAI street maps (``type octile`` grids, ``@`` buildings, ``.`` free): buildings are red,
  free cells within ``street_radius`` cells (Chebyshev) of a building are yellow (streets next
  to buildings), other free cells green (squares, parks, open space). Map row 0 is north.

Rule for partly covered cells (image blocks and polygons alike): the **most restrictive class
present wins** — a cell is red if any of its pixels (or any of its 4 × 4 sample points) is red,
else yellow if any is yellow, else green, else the map's default. This never makes a prohibited
area smaller than the source drew it.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.airspace import Zone
from mission.errors import ScenarioError
from mission.grid import Grid

__all__ = ["zones_from_rows", "zones_from_image", "zones_from_geojson", "zones_to_rows", "rasterise_polygons",
           "zones_from_movingai", "ZONE_NAMES"]

ZONE_NAMES = {"g": Zone.GREEN, "green": Zone.GREEN, ".": Zone.GREEN, "y": Zone.YELLOW, "yellow": Zone.YELLOW,
              "r": Zone.RED, "red": Zone.RED}
_PALETTE = np.array([[0, 200, 0], [255, 220, 0], [220, 0, 0]], dtype=np.float64)  # G, Y, R
_PALETTE_TOL = 90.0  # RGB distance to the nearest zone colour


def zones_from_rows(rows: Sequence[str], nx: int, ny: int, *, where: str = "zones.rows") -> NDArray[np.uint8]:
    """(nx, ny) zone codes from text rows, north row first.

    Examples
    --------
    >>> zones_from_rows(["GR", "YG"], 2, 2).tolist()  # row "YG" is the south row j = 0
    [[1, 0], [0, 2]]
    """
    if len(rows) != ny:
        raise ScenarioError(f"has {len(rows)} rows, the grid has ny = {ny}", where=where)
    out = np.empty((nx, ny), dtype=np.uint8)
    for r, row in enumerate(rows):
        if not isinstance(row, str) or len(row) != nx:
            raise ScenarioError(f"row {r} has {len(row) if isinstance(row, str) else 'no'} characters, "
                                f"the grid has nx = {nx}", where=where)
        for i, ch in enumerate(row):
            code = ZONE_NAMES.get(ch.lower())
            if code is None:
                raise ScenarioError(f"row {r} column {i}: {ch!r} is not a zone (G, Y, R)", where=where)
            out[i, ny - 1 - r] = code
    return out


def zones_to_rows(zones: NDArray[np.integer]) -> list[str]:
    """Inverse of :func:`zones_from_rows` for an (nx, ny) map."""
    chars = np.array(["G", "Y", "R"])
    return ["".join(chars[zones[:, j]]) for j in range(zones.shape[1] - 1, -1, -1)]


def zones_from_image(path: str | Path, nx: int, ny: int) -> NDArray[np.uint8]:
    """(nx, ny) zone codes from a colour-coded image (north up)."""
    from matplotlib import image as mpimg  # only image decoding; no figures

    path = Path(path)
    try:
        img = mpimg.imread(path)
    except (OSError, ValueError, SyntaxError) as exc:
        raise ScenarioError(f"cannot read image: {exc}", where=str(path)) from exc
    img = np.asarray(img, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ScenarioError(f"expected an RGB or RGBA image, got shape {img.shape}", where=str(path))
    if img.max() <= 1.0:
        img = img * 255.0
    if img.shape[2] == 4:
        transparent = img[..., 3] < 250
        if transparent.any():
            r, c = np.argwhere(transparent)[0]
            raise ScenarioError(f"{int(transparent.sum())} pixels are transparent (first at row {r}, column {c}); "
                                "every pixel must be a zone colour", where=str(path))
        img = img[..., :3]
    h, w = img.shape[:2]
    if h % ny or w % nx or h // ny != w // nx:
        raise ScenarioError(f"image is {w}×{h} pixels; it must be k·nx × k·ny = k·{nx} × k·{ny}", where=str(path))
    k = h // ny
    dist = np.linalg.norm(img[:, :, None, :] - _PALETTE[None, None, :, :], axis=-1)
    cls = np.argmin(dist, axis=-1)
    bad = dist.min(axis=-1) > _PALETTE_TOL
    if bad.any():
        rows, cols = np.nonzero(bad)
        sample = img[rows[0], cols[0]].astype(int).tolist()
        raise ScenarioError(f"{int(bad.sum())} pixels are not a zone colour (red, yellow, green), in rows "
                            f"{rows.min()}-{rows.max()}, columns {cols.min()}-{cols.max()} (e.g. RGB {sample})",
                            where=str(path))
    # most restrictive class per k×k block; image row 0 is north
    blocks = cls.reshape(ny, k, nx, k).max(axis=(1, 3))
    return np.ascontiguousarray(blocks[::-1, :].T.astype(np.uint8))


def _ring_path(ring: Any, where: str):
    """A matplotlib path of one ``[[lon, lat], …]`` ring; bad positions raise :class:`ScenarioError`."""
    from matplotlib.path import Path as MplPath

    if not isinstance(ring, list) or any(not isinstance(p, list) for p in ring):
        raise ScenarioError("a polygon ring must be a list of [lon, lat] positions", where=where)
    if len(ring) < 4:
        raise ScenarioError(f"a polygon ring needs at least 4 [lon, lat] positions, got {len(ring)}", where=where)
    for n, p in enumerate(ring):
        if len(p) < 2 or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in p[:2]):
            raise ScenarioError(f"position {n} must be [lon, lat] numbers, got {p!r}", where=where)
    pts = np.asarray([p[:2] for p in ring], dtype=np.float64)
    check_lonlat(pts, where)
    return MplPath(pts)


def check_lonlat(pts: NDArray[np.float64], where: str) -> None:
    """Raise :class:`ScenarioError` unless every ``(lon, lat)`` row of ``pts`` (n, 2) is finite and in range."""
    bad = ~np.isfinite(pts).all(axis=1) | (np.abs(pts[:, 0]) > 180.0) | (np.abs(pts[:, 1]) > 90.0)
    if bad.any():
        n = int(np.argmax(bad))
        raise ScenarioError(f"position {n} {pts[n].tolist()} is not a [lon, lat] in degrees "
                            "(lon within ±180, lat within ±90)", where=where)


def grid_span(grid: Grid) -> str:
    """``"the grid spans lat a…b, lon c…d"``, for messages about shapes that miss the grid."""
    b = grid.bounds_geodetic()
    return (f"the grid spans lat {b[:, 0].min():.5f}…{b[:, 0].max():.5f}, "
            f"lon {b[:, 1].min():.5f}…{b[:, 1].max():.5f}")


def cell_samples(grid: Grid, samples: int = 4) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The ``samples × samples`` lattice of every cell, as ENU metres and WGS84 lon/lat.

    Returns
    -------
    enu : (nx * ny * samples², 2) float ndarray
        East, north in metres from the grid origin, cell-major in ``(i, j)`` C order.
    lonlat : (nx * ny * samples², 2) float ndarray
        The same points as longitude, latitude in degrees.
    """
    s = (np.arange(samples) + 0.5) / samples
    ii, jj, si, sj = np.meshgrid(np.arange(grid.nx), np.arange(grid.ny), s, s, indexing="ij")
    enu = np.stack([(ii + si) * grid.cell_m, (jj + sj) * grid.cell_m], axis=-1).reshape(-1, 2)
    lla = grid.enu_to_geodetic(enu)
    return enu, lla[:, [1, 0]]


def polygon_cover(rings: list, lonlat: NDArray[np.float64], where: str) -> NDArray[np.bool_]:
    """True for the points of ``lonlat`` (n, 2) inside the polygon ``[outer_ring, hole, …]``."""
    if not isinstance(rings, list) or not rings:
        raise ScenarioError("polygon has no rings", where=where)
    inside = _ring_path(rings[0], where).contains_points(lonlat)
    for hole in rings[1:]:
        inside &= ~_ring_path(hole, where).contains_points(lonlat)
    return inside


def combine_covers(grid: Grid, covers: Sequence[tuple[int, NDArray[np.bool_]]], *, default: int,
                   samples: int = 4) -> NDArray[np.uint8]:
    """(nx, ny) zone codes from ``(zone_code, sample_mask)`` pairs: most restrictive sample wins, else ``default``."""
    out = np.full(grid.nx * grid.ny * samples * samples, -1, dtype=np.int16)
    for code, inside in covers:
        out[inside] = np.maximum(out[inside], int(code))
    per_cell = out.reshape(grid.nx, grid.ny, samples * samples).max(axis=-1)
    return np.where(per_cell < 0, int(default), per_cell).astype(np.uint8)


def rasterise_polygons(grid: Grid, polygons: Sequence[tuple[int, list]], *, default: int = Zone.GREEN,
                       names: Sequence[str] | None = None, samples: int = 4) -> NDArray[np.uint8]:
    """(nx, ny) zone codes from polygons given as ``(zone_code, [outer_ring, hole, ...])`` in lon/lat.

    Each cell is sampled on a ``samples × samples`` lattice; the most restrictive zone that
    covers any sample wins (module notes). A polygon that covers no sample raises
    :class:`ScenarioError` naming it (it lies outside the grid or is smaller than a cell).
    """
    names = names or [f"polygon {n}" for n in range(len(polygons))]
    _, lonlat = cell_samples(grid, samples)
    covers = []
    for (code, rings), name in zip(polygons, names):
        inside = polygon_cover(rings, lonlat, name)
        if not inside.any():
            raise ScenarioError(f"covers no cell of the grid (outside it, or smaller than a cell); {grid_span(grid)}",
                                where=name)
        covers.append((int(code), inside))
    return combine_covers(grid, covers, default=default, samples=samples)


def zones_from_geojson(path_or_obj: str | Path | dict, grid: Grid, *, default: int = Zone.GREEN,
                       property_name: str = "zone") -> NDArray[np.uint8]:
    """(nx, ny) zone codes from a GeoJSON FeatureCollection of Polygon/MultiPolygon features."""
    where = str(path_or_obj) if not isinstance(path_or_obj, dict) else "geojson"
    if isinstance(path_or_obj, dict):
        doc = path_or_obj
    else:
        try:
            doc = json.loads(Path(path_or_obj).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ScenarioError(f"cannot read GeoJSON: {exc}", where=where) from exc
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection" or not isinstance(doc.get("features"), list):
        raise ScenarioError("expected a GeoJSON FeatureCollection", where=where)
    polygons: list[tuple[int, list]] = []
    names: list[str] = []
    for n, feat in enumerate(doc["features"]):
        if not isinstance(feat, dict) or not isinstance(feat.get("properties") or {}, dict):
            raise ScenarioError("must be a GeoJSON Feature with a 'properties' object", where=f"{where}: feature {n}")
        props = feat.get("properties") or {}
        name = f"{where}: feature {n}" + (f" ({props['name']})" if "name" in props else "")
        zone = ZONE_NAMES.get(str(props.get(property_name, "")).lower())
        if zone is None:
            raise ScenarioError(f"property {property_name!r} must be red, yellow or green, got "
                                f"{props.get(property_name)!r}", where=name)
        geom = feat.get("geometry") if isinstance(feat.get("geometry"), dict) else {}
        if geom.get("type") == "Polygon":
            parts = [geom.get("coordinates")]
        elif geom.get("type") == "MultiPolygon":
            parts = geom.get("coordinates")
        else:
            raise ScenarioError(f"geometry must be Polygon or MultiPolygon, got {geom.get('type')!r}", where=name)
        if not isinstance(parts, list) or not parts:
            raise ScenarioError("geometry has no coordinates", where=name)
        for rings in parts:
            if not isinstance(rings, list) or not rings:
                raise ScenarioError("polygon has no rings", where=name)
            polygons.append((int(zone), rings))
            names.append(name)
    return rasterise_polygons(grid, polygons, default=default, names=names)


def zones_from_movingai(path: str | Path, *, street_radius: int = 1,
                        window: tuple[int, int, int, int] | None = None) -> NDArray[np.uint8]:
    """(nx, ny) zone codes from a MovingAI ``.map`` file (module notes give the rule).

    ``window = (i0, j0, nx, ny)`` cuts a part of the map (in zone-map cells, south-west origin).
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise ScenarioError(f"cannot read map: {exc.strerror or exc}", where=str(path)) from exc
    try:
        if lines[0].strip() != "type octile" or lines[3].strip() != "map":
            raise ValueError
        height = int(lines[1].split()[1])
        width = int(lines[2].split()[1])
    except (IndexError, ValueError):
        raise ScenarioError("not a MovingAI map (header type octile / height / width / map)", where=str(path)) from None
    rows = lines[4:4 + height]
    if len(rows) != height or any(len(r) != width for r in rows):
        raise ScenarioError(f"expected {height} rows of {width} characters", where=str(path))
    grid = np.array([list(r) for r in rows])
    bad = ~np.isin(grid, list(".@GSTOW"))
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ScenarioError(f"unknown map character {str(grid[r, c])!r} at row {r}, column {c}", where=str(path))
    blocked = np.isin(grid, list("@OTW"))[::-1, :].T  # (x = column, y = north)
    from scipy.ndimage import maximum_filter

    near = maximum_filter(blocked, size=2 * street_radius + 1, mode="constant", cval=False)
    zones = np.where(blocked, Zone.RED, np.where(near, Zone.YELLOW, Zone.GREEN)).astype(np.uint8)
    if window is not None:
        i0, j0, nx, ny = window
        if not (0 <= i0 and 0 <= j0 and i0 + nx <= zones.shape[0] and j0 + ny <= zones.shape[1]):
            raise ScenarioError(f"window {window} does not fit the {zones.shape[0]}×{zones.shape[1]} map",
                                where=str(path))
        zones = zones[i0:i0 + nx, j0:j0 + ny]
    return np.ascontiguousarray(zones)
