"""ED-269 / ED-318 geozones: the four real files shipped in mission/data/geozones, and every schema error branch.

Coverage counts are checked against an independent computation: the polygon's area from the
shoelace formula on its vertices in local metres (or πr² for a circle) divided by the cell
area. The importer marks a cell when any of its 4 × 4 samples is inside, so the count may
exceed area / cell² by the boundary cells only: ``A ≤ n·c² ≤ A + P·c`` for perimeter P.
"""

from __future__ import annotations

import copy
import json
import math
from datetime import datetime, UTC
from pathlib import Path

import numpy as np
import pytest

from mission.airspace import Zone
from mission.datasets import DATA_DIR
from mission.errors import ScenarioError
from mission.geozones import (rasterise_geozones, rasterise_geozones_over_time, read_ed269, read_ed318,
                              zones_from_ed269, zones_from_ed318)
from mission.grid import Grid
from mission.scenario import parse_scenario

DATA = DATA_DIR / "geozones"
CHE1 = DATA / "ed269_interuss_geo-awareness-che-1.json"
CIS269 = DATA / "ed269_interuss_cis_source_sample.json"
CIS318 = DATA / "ed318_interuss_cis_source_sample_che.json"
EXAMPLE318 = DATA / "ed318_uasgeozones_Example_Collection.json"


def _grid(lat: float, lon: float, half_m: float, cell_m: float, *, alt0_m: float = 0.0) -> Grid:
    """A square grid of side 2·half_m centred on (lat, lon)."""
    n = int(round(2 * half_m / cell_m))
    sw = Grid(1, 1, 1, origin_lat_deg=lat, origin_lon_deg=lon).enu_to_geodetic([-half_m, -half_m])
    return Grid(n, n, 1, cell_m=cell_m, origin_lat_deg=float(sw[0]), origin_lon_deg=float(sw[1]), origin_alt_m=alt0_m)


def _grid_over(ring: list, cell_m: float, margin_m: float = 300.0) -> Grid:
    """A square grid over the ring's bounding box plus ``margin_m`` on every side."""
    lon, lat = np.asarray(ring).T
    probe = Grid(1, 1, 1, origin_lat_deg=float(lat.mean()), origin_lon_deg=float(lon.mean()))
    xy = probe.geodetic_to_enu(np.stack([lat, lon], axis=-1))[:, :2]
    half = float(np.abs(xy).max()) + margin_m
    return _grid(float(lat.mean()), float(lon.mean()), half, cell_m)


def _area_perimeter(grid: Grid, ring: list) -> tuple[float, float]:
    """Shoelace area (m²) and perimeter (m) of a lon/lat ring in the grid's local metres."""
    xy = grid.geodetic_to_enu(np.asarray(ring)[:, [1, 0]])[:, :2]
    assert np.all(xy > 0) and np.all(xy < [grid.nx * grid.cell_m, grid.ny * grid.cell_m])  # wholly on the grid
    x, y = xy[:, 0], xy[:, 1]
    area = 0.5 * abs(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1]))
    return float(area), float(np.hypot(np.diff(x), np.diff(y)).sum())


def _assert_cover_matches_area(n_cells: int, grid: Grid, area: float, perimeter: float) -> None:
    c2 = grid.cell_m**2
    assert area - 1e-6 <= n_cells * c2 <= area + perimeter * grid.cell_m, (n_cells, area / c2, perimeter / grid.cell_m)


def _haversine_m(lat1, lon1, lat2, lon2):
    """Great-circle distance on a sphere of the local mean radius (independent of the grid's ENU)."""
    p1, p2, dl = np.radians(lat1), np.radians(lat2), np.radians(lon2 - lon1)
    h = np.sin((p2 - p1) / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * 6371000.0 * np.arcsin(np.sqrt(h))


def _cell_centres(grid: Grid) -> np.ndarray:
    ii, jj = np.meshgrid(np.arange(grid.nx), np.arange(grid.ny), indexing="ij")
    return grid.cell_center_geodetic(np.stack([ii, jj], axis=-1))  # (nx, ny, 3)


def _check_disc(z: np.ndarray, grid: Grid, lat: float, lon: float, radius_m: float, code: int) -> None:
    """Cells clearly inside the circle have ``code``, cells clearly outside do not; count ≈ πr²."""
    c = _cell_centres(grid)
    d = _haversine_m(lat, lon, c[..., 0], c[..., 1])
    margin = grid.cell_m + 0.005 * radius_m  # half a diagonal, plus the sphere's error
    assert np.all(z[d < radius_m - margin] == code)
    assert not np.any(z[d > radius_m + margin] == code)
    _assert_cover_matches_area(int((z == code).sum()), grid, math.pi * radius_m**2, 2 * math.pi * radius_m)


# -- the real files ---------------------------------------------------------------------------------
def test_all_four_real_files_read_with_their_zones() -> None:
    che = read_ed269(CHE1)
    assert [z.identifier for z in che] == ["Montreux Concert Area", "Flugplatz Reichenbach", "Lausanne Airport",
                                           "MONTREUX Wildlife Preserve", "Gantrisch Nature Park",
                                           "Gantrisch Nature Park"]
    assert [z.zone for z in che] == [Zone.RED, Zone.RED, Zone.RED, Zone.YELLOW, Zone.GREEN, Zone.YELLOW]
    assert [len(z.volumes) for z in che] == [1, 3, 3, 1, 1, 1]
    assert che[4].volumes[0].limits.upper_m == pytest.approx(250 * 0.3048)  # FT
    assert che[0].volumes[0].limits.upper_ref == "AMSL"
    (lsxx,) = read_ed269(CIS269)
    assert lsxx.zone == Zone.YELLOW and lsxx.volumes[0].limits.upper_m == math.inf  # upperLimit null
    assert lsxx.volumes[0].limits.lower_m == 0.0  # lowerLimit "0" (a string in the real file)
    ch318 = read_ed318(CIS318)
    assert [z.name for z in ch318] == ["LSZB Bern-Belp 2", "Protected natural object Langmatt",
                                       "LSTB Bellechasse (Airport perimeter)"]
    assert all(z.zone == Zone.YELLOW for z in ch318)
    lfpg, circle = read_ed318(EXAMPLE318)
    assert lfpg.name == "LFPG-2" and [v.limits.lower_m for v in lfpg.volumes] == [50.0, 0.0]
    assert circle.zone == Zone.RED and circle.volumes[0].circle == (2.636866, 50.122901, 3500.0)


def test_lausanne_airport_polygons_by_flight_layer() -> None:
    che = read_ed269(CHE1)
    g = _grid(46.5456, 6.6177, 4000.0, 50.0)
    rect = che[2].volumes[0].rings[0]
    area, perim = _area_perimeter(g, rect)
    low = zones_from_ed269(CHE1, g, alt_m=20.0)  # only volume 0 (0–120 m AGL) applies at 20 m
    _assert_cover_matches_area(int((low == Zone.RED).sum()), g, area, perim)
    assert area / g.cell_m**2 > 400  # the rectangle is about 1.1 km × 2.9 km
    # at 40 m volume 1 (30–120 m, a triangle west of the rectangle) applies too
    high = zones_from_ed269(CHE1, g, alt_m=40.0)
    i, j = g.enu_to_cell(g.geodetic_to_enu([46.555, 6.600]))
    assert low[i, j] == Zone.GREEN and high[i, j] == Zone.RED
    assert np.all(high[low == Zone.RED] == Zone.RED)
    # above the 120 m ceiling nothing applies, but the file still reaches the grid: no error
    assert np.all(zones_from_ed269(CHE1, g, alt_m=121.0) == Zone.GREEN)


def test_circles_have_their_radius_and_stack_by_altitude() -> None:
    che = read_ed269(CHE1)
    lon, lat, _ = che[1].volumes[0].circle  # Flugplatz Reichenbach: 1000 m (0–120), 2500 (50–120), 3500 (100–120)
    g = _grid(lat, lon, 3800.0, 100.0)
    for alt, radius in ((30.0, 1000.0), (60.0, 2500.0), (110.0, 3500.0)):
        _check_disc(zones_from_ed269(CHE1, g, alt_m=alt), g, lat, lon, radius, Zone.RED)


def test_schedules_select_zones_at_a_utc_instant() -> None:
    che = read_ed269(CHE1)
    lon, lat, r = che[0].volumes[0].circle  # Montreux Concert Area: weekends 17:00–24:00 in 2022-06 … 2023-06
    g = _grid(lat, lon, 3500.0, 100.0)
    saturday = datetime(2022, 6, 18, 18, 0, tzinfo=UTC)
    _check_disc(rasterise_geozones(che[:1], g, alt_m=30.0), g, lat, lon, r, Zone.RED)  # at=None: applies
    _check_disc(rasterise_geozones(che[:1], g, alt_m=30.0, at=saturday), g, lat, lon, r, Zone.RED)
    for when in (datetime(2022, 6, 20, 18, 0, tzinfo=UTC),  # a Monday
                 datetime(2022, 6, 18, 16, 59, tzinfo=UTC),  # Saturday before 17:00
                 datetime(2024, 6, 15, 18, 0, tzinfo=UTC)):  # a Saturday after endDateTime
        assert not che[0].active_at(when)
        assert np.all(rasterise_geozones(che[:1], g, alt_m=30.0, at=when) == Zone.GREEN)
    # an instant given in another time zone is the same instant (18:00 UTC = 20:00 at +02:00)
    assert che[0].active_at(datetime.fromisoformat("2022-06-18T20:00:00+02:00"))
    assert not che[0].active_at(datetime.fromisoformat("2022-06-18T18:30:00+02:00"))  # 16:30 UTC
    # the AMSL ceiling of 6259 m is compared with ground (origin altitude) + flight layer
    high_ground = _grid(lat, lon, 3500.0, 100.0, alt0_m=6240.0)
    assert (rasterise_geozones(che[:1], high_ground, alt_m=19.0) == Zone.RED).any()
    assert not (rasterise_geozones(che[:1], high_ground, alt_m=20.0) == Zone.RED).any()


def test_schedules_become_time_bounded_zones_on_the_plan_clock() -> None:
    che = read_ed269(CHE1)
    lon, lat, r = che[0].volumes[0].circle  # active Saturdays and Sundays from 17:00:00 to 23:59:59 UTC
    g0 = _grid(lat, lon, 3500.0, 100.0)
    g = Grid(g0.nx, g0.ny, 120, cell_m=100.0, dt_s=60.0, epoch_s=30.0, origin_lat_deg=g0.origin_lat_deg,
             origin_lon_deg=g0.origin_lon_deg)
    # plan-clock 0 is Saturday 16:00:00 UTC; step k is at 16:00:30 + k minutes
    z = rasterise_geozones_over_time(che[:1], g, alt_m=30.0,
                                     utc_epoch=datetime(2022, 6, 18, 16, 0, tzinfo=UTC))
    red = (z == Zone.RED).any(axis=(1, 2))
    assert not red[:60].any() and red[60:].all()  # step 59 is 16:59:30, step 60 is 17:00:30
    _check_disc(z[60], g, lat, lon, r, Zone.RED)
    # Sunday 23:00 onwards: active until 23:59:59, then Monday is free
    z = rasterise_geozones_over_time(che[:1], g, alt_m=30.0,
                                     utc_epoch=datetime(2022, 6, 19, 23, 0, tzinfo=UTC))
    red = (z == Zone.RED).any(axis=(1, 2))
    assert red[:59].all() and not red[60:].any()  # step 59 is 23:59:30, step 60 is 00:00:30 on Monday
    # the permanent wildlife preserve next to it holds at every step
    z = rasterise_geozones_over_time(che[3:4], g, alt_m=30.0, utc_epoch=datetime(2022, 6, 18, 16, 0,
                                                                                tzinfo=UTC))
    assert z.shape == g.shape and (z[0] == Zone.YELLOW).any() and np.all(z == z[0])
    # above its 120 m ceiling no volume applies: all default, at every step
    z = rasterise_geozones_over_time(che[3:4], g, alt_m=130.0, default=Zone.YELLOW,
                                     utc_epoch=datetime(2022, 6, 18, 16, 0, tzinfo=UTC))
    assert np.all(z == Zone.YELLOW)


def test_gantrisch_feet_ceiling_and_most_restrictive_zone() -> None:
    che = read_ed269(CHE1)
    g = _grid(46.77, 7.40, 9000.0, 300.0)
    area, perim = _area_perimeter(g, che[5].volumes[0].rings[0])
    z = zones_from_ed269(CHE1, g, alt_m=76.0)  # just below 250 ft = 76.2 m
    _assert_cover_matches_area(int((z == Zone.YELLOW).sum()), g, area, perim)  # yellow beats NO_RESTRICTION
    assert np.all(zones_from_ed269(CHE1, g, alt_m=76.5, default=Zone.RED) == Zone.RED)  # above: default
    # NO_RESTRICTION alone is drawn green, even over a yellow default
    alone = rasterise_geozones(che[4:5], g, alt_m=30.0, default=Zone.YELLOW)
    assert int((alone == Zone.GREEN).sum()) == int((z == Zone.YELLOW).sum())


def test_geneva_city_sample_with_null_ceiling() -> None:
    (lsxx,) = read_ed269(CIS269)
    g = _grid_over(lsxx.volumes[0].rings[0], 10.0)
    area, perim = _area_perimeter(g, lsxx.volumes[0].rings[0])
    z = zones_from_ed269(CIS269, g, alt_m=500.0)  # no upper limit
    _assert_cover_matches_area(int((z == Zone.YELLOW).sum()), g, area, perim)


def test_bern_belp_ed318_lower_limit_and_area() -> None:
    zones = read_ed318(CIS318)
    ring = zones[0].volumes[0].rings[0]
    g = _grid_over(ring, 40.0)
    area, perim = _area_perimeter(g, ring)
    assert np.all(zones_from_ed318(CIS318, g, alt_m=30.0) == Zone.GREEN)  # lower limit 60 m AGL
    z = zones_from_ed318(CIS318, g, alt_m=80.0)
    _assert_cover_matches_area(int((z == Zone.YELLOW).sum()), g, area, perim)
    # Bellechasse airfield applies from the ground
    ring = zones[2].volumes[0].rings[0]
    g = _grid_over(ring, 10.0)
    area, perim = _area_perimeter(g, ring)
    _assert_cover_matches_area(int((zones_from_ed318(CIS318, g, alt_m=30.0) == Zone.YELLOW).sum()), g, area, perim)


def test_paris_cdg_layers_and_fictitious_circle() -> None:
    lfpg, circle = read_ed318(EXAMPLE318)
    g = _grid(49.014, 2.658, 6000.0, 100.0)
    quad, tri = (v.rings[0] for v in lfpg.volumes)
    for alt, ring in ((100.0, quad), (30.0, tri)):  # layer 50–150 m, layer 0–50 m
        area, perim = _area_perimeter(g, ring)
        _assert_cover_matches_area(int((zones_from_ed318(EXAMPLE318, g, alt_m=alt) == Zone.YELLOW).sum()), g,
                                   area, perim)
    lon, lat, r = circle.volumes[0].circle
    g = _grid(lat, lon, 4000.0, 100.0)
    _check_disc(zones_from_ed318(EXAMPLE318, g, alt_m=100.0), g, lat, lon, r, Zone.RED)
    assert np.all(zones_from_ed318(EXAMPLE318, g, alt_m=30.0) == Zone.GREEN)  # below its 50 m floor


def test_a_file_that_misses_the_grid_is_an_error() -> None:
    g = Grid(10, 10, 1, cell_m=10.0)  # San Carlos, California
    with pytest.raises(ScenarioError, match=r"che-1.json: none of its 6 zones reaches the grid.*lat 37.50"):
        zones_from_ed269(CHE1, g, alt_m=30.0)


def test_scenario_takes_ed269_and_ed318_sources(tmp_path: Path) -> None:
    g = _grid(49.014, 2.658, 6000.0, 200.0)
    doc = {"grid": {"nx": g.nx, "ny": g.ny, "n_steps": 10, "cell_m": 200.0, "dt_s": 50.0,
                    "origin": [g.origin_lat_deg, g.origin_lon_deg], "alt_m": 100.0},
           "zones": {"ed318": str(EXAMPLE318), "default": "G"}, "capacity": {"rho": 1, "q_max": 2},
           "operations": [{"t0": 0, "start": [0, 0], "goal": [1, 0]}]}
    sc = parse_scenario(doc)
    assert sc.zones.shape == (10, g.nx, g.ny) and (sc.zones == Zone.YELLOW).any()
    doc["zones"]["at"] = "2020-01-01T12:00:00Z"  # after LFPG-2's endDateTime
    assert not (parse_scenario(doc).zones == Zone.YELLOW).any()
    doc["zones"]["at"] = "2019-06-02T11:00:00Z"  # a Sunday, 10:00–12:00 window
    assert (parse_scenario(doc).zones == Zone.YELLOW).any()
    # on the plan clock: 10 steps of 50 s from Sunday 11:55:00, the window closes at 12:00:00;
    # a time-bounded change still applies on top
    del doc["zones"]["at"]
    doc["zones"]["utc_epoch"] = "2019-06-02T11:55:00Z"
    doc["zones"]["changes"] = [{"steps": [8, 10], "zone": "R", "cells": [[0, 0], [0, 0]]}]
    sc = parse_scenario(doc)
    yellow = (sc.zones == Zone.YELLOW).any(axis=(1, 2))
    assert yellow[:7].all() and not yellow[7:].any()  # step 6 is 12:00:00 (ends are inclusive), 7 is 12:00:50
    assert sc.zones[8, 0, 0] == Zone.RED and sc.zones[7, 0, 0] == Zone.GREEN
    doc["zones"]["at"] = "2019-06-02T11:00:00Z"
    with pytest.raises(ScenarioError, match="give at .* or utc_epoch .*, not both"):
        parse_scenario(doc)
    del doc["zones"]["changes"]
    for zones, message in (({"ed318": str(EXAMPLE318), "ed269": str(CHE1)}, "exactly one of .*got ed269, ed318"),
                           ({"rows": ["G" * g.nx] * g.ny, "at": "2020-01-01T00:00:00Z"}, "zones.at: applies only"),
                           ({"ed318": str(EXAMPLE318), "at": "soon"}, "zones: key 'at' must be an ISO 8601"),
                           ({"ed269": str(tmp_path / "none.json")}, "cannot read zone file")):
        doc["zones"] = zones
        with pytest.raises(ScenarioError, match=message):
            parse_scenario(doc)


# -- schema errors: each names the feature (index, identifier, name) and the key --------------------
def _edit(path: Path, fn):
    doc = json.loads(path.read_text())
    fn(doc)
    return doc


def _set(keys, value):
    def fn(doc):
        d = doc
        for k in keys[:-1]:
            d = d[k]
        if value is KeyError:
            del d[keys[-1]]
        else:
            d[keys[-1]] = value
    return fn


ED269_BAD = [
    (lambda d: d.pop("features"), "not an ED-269 document"),
    (_set(["features", 0, "identifier"], KeyError), r"feature 0: missing required key 'identifier'"),
    (_set(["features", 0, "identifier"], 7), r"feature 0: key 'identifier' must be str, got int 7"),
    (_set(["features", 2, "restriction"], "FORBIDDEN"),
     r"feature 2 \(Lausanne Airport\).*unknown restriction 'FORBIDDEN'"),
    (_set(["features", 2, "geometry"], {}), r"feature 2 \(Lausanne Airport\): key 'geometry' must be list"),
    (_set(["features", 2, "geometry"], []), r"feature 2 \(Lausanne Airport\): key 'geometry' has no volumes"),
    (_set(["features", 1, "geometry", 2, "uomDimensions"], KeyError),
     r"feature 1 \(Flugplatz Reichenbach\)\.geometry\[2\]: missing required key 'uomDimensions'"),
    (_set(["features", 1, "geometry", 0, "uomDimensions"], "KM"),
     r"geometry\[0\]: key 'uomDimensions' must be M or FT"),
    (_set(["features", 1, "geometry", 0, "upperVerticalReference"], "MSL"), r"'upperVerticalReference' must be one of"),
    (_set(["features", 1, "geometry", 0, "lowerLimit"], "low"), r"geometry\[0\]: key 'lowerLimit' must be a number"),
    (_set(["features", 1, "geometry", 1, "lowerLimit"], 130),
     r"geometry\[1\]: key 'lowerLimit' = 130 is above 'upperLimit' = 120 \(AGL\)"),
    (_set(["features", 1, "geometry", 0, "horizontalProjection", "radius"], -5),
     r"horizontalProjection: key 'radius' must be a positive number"),
    (_set(["features", 0, "geometry", 0, "horizontalProjection", "center"], [200.0, 46.4]),
     r"feature 0 \(Montreux Concert Area: Sample protected.*position 0 \[200.0, 46.4\] is not a \[lon, lat\]"),
    (_set(["features", 0, "geometry", 0, "horizontalProjection", "type"], "Ellipse"),
     r"key 'type' must be Polygon or Circle, got 'Ellipse'"),
    (_set(["features", 3, "geometry", 0, "horizontalProjection", "coordinates", 0, 2], [6.89, 95.0]),
     r"feature 3 \(MONTREUX Wildlife Preserve: Lake Geneva.*position 2 \[6.89, 95.0\] is not a \[lon, lat\]"),
    (_set(["features", 3, "geometry", 0, "horizontalProjection", "coordinates", 0, 1], ["a", "b"]),
     r"position 1 must be \[lon, lat\] numbers"),
    (_set(["features", 3, "geometry", 0, "horizontalProjection", "coordinates", 0], [[6.8, 46.4]] * 3),
     r"at least 4 \[lon, lat\] positions, got 3"),
    (_set(["features", 0, "applicability", 0, "startDateTime"], "yesterday"),
     r"applicability\[0\]: key 'startDateTime' must be an ISO 8601"),
    (_set(["features", 0, "applicability", 0, "schedule", 0, "day"], ["FUNDAY"]),
     r"applicability\[0\]\.schedule\[0\]: key 'day' must list MON…SUN"),
]


ED318_BAD = [
    (_set(["type"], "Feature"), "not an ED-318 document"),
    (_set(["features", 0, "type"], "Thing"), r"feature 0: must be a GeoJSON Feature"),
    (_set(["features", 0, "properties"], KeyError), r"feature 0: missing required key 'properties'"),
    (_set(["features", 1, "properties", "type"], "MAYBE"), r"feature 1 \(ABC1234: Fictitious circle\).*'MAYBE'"),
    (_set(["features", 1, "properties", "name"], 5), r"feature 1 \(ABC1234\): key 'name' must be a string"),
    (_set(["features", 1, "geometry", "extent"], KeyError),
     r"feature 1 \(ABC1234: Fictitious circle\)\.geometry: missing required key 'extent'"),
    (_set(["features", 1, "geometry", "extent", "subType"], "Ellipse"), r"'extent.subType' must be Circle"),
    (_set(["features", 0, "geometry", "geometries", 1, "layer", "uom"], KeyError),
     r"\(NFZ6547: LFPG-2\)\.geometry\.geometries\[1\]\.layer: missing required key 'uom'"),
    (_set(["features", 0, "geometry", "geometries", 0, "type"], "LineString"),
     r"geometries\[0\]: geometry type must be Polygon, MultiPolygon, GeometryCollection or Point"),
    (_set(["features", 0, "properties", "limitedApplicability", 0, "endDateTime"], 2019),
     r"limitedApplicability\[0\]: key 'endDateTime' must be an ISO 8601"),
]


@pytest.mark.parametrize(("reader", "path", "edit", "message"),
                         [(read_ed269, CHE1, *case) for case in ED269_BAD]
                         + [(read_ed318, EXAMPLE318, *case) for case in ED318_BAD])
def test_schema_errors_name_feature_and_key(reader, path, edit, message) -> None:
    with pytest.raises(ScenarioError, match=message):
        reader(_edit(path, edit))


def test_ed318_without_layer_applies_at_every_altitude() -> None:
    g = Grid(10, 10, 1, cell_m=10.0)
    ring = g.enu_to_geodetic([[20.0, 20.0], [60.0, 20.0], [60.0, 60.0], [20.0, 60.0], [20.0, 20.0]])[:, [1, 0]]
    doc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"identifier": "X1", "type": "PROHIBITED"},
         "geometry": {"type": "MultiPolygon", "coordinates": [[ring.tolist()]]}}]}
    for alt in (0.0, 5000.0):
        z = zones_from_ed318(copy.deepcopy(doc), g, alt_m=alt)
        assert int((z == Zone.RED).sum()) == 16  # cells 2..5 × 2..5, edges on cell boundaries


def test_overnight_schedule_and_toml_date_times(tmp_path: Path) -> None:
    from mission.geozones import DailyPeriod, utc_instant

    night = DailyPeriod(frozenset({"FRI"}), *(datetime.fromisoformat(f"2000-01-01T{t}+00:00").timetz()
                                              for t in ("22:00:00", "06:00:00")))
    assert night.contains(datetime(2022, 6, 17, 23, 0, tzinfo=UTC))  # Friday 23:00
    assert night.contains(datetime(2022, 6, 17, 5, 0, tzinfo=UTC))  # Friday 05:00
    assert not night.contains(datetime(2022, 6, 17, 12, 0, tzinfo=UTC))
    import tomllib

    at = tomllib.loads("at = 2019-06-02T11:00:00Z")["at"]  # TOML's own date-time type
    assert utc_instant(at, "zones", "at") == datetime(2019, 6, 2, 11, 0, tzinfo=UTC)
    with pytest.raises(ScenarioError, match="zones: key 'at' must be an ISO 8601 date-time, got 5"):
        utc_instant(5, "zones", "at")
