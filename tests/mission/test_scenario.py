"""Scenario files: every source of zones, the Section IV generator, and every bad-input branch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mission.airspace import Zone
from mission.datasets import DATA_DIR, data_file, data_files
from mission.errors import ScenarioError
from mission.grid import Grid
from mission.scenario import builtin_scenarios, load_scenario, parse_scenario
from mission.vehicle import VehicleLimits
from mission.zonemaps import zones_from_geojson, zones_from_image, zones_from_rows, zones_to_rows

BASE = {
    "grid": {"nx": 4, "ny": 3, "n_steps": 20, "cell_m": 10.0, "dt_s": 5.0},
    "zones": {"rows": ["GGRY", "GYYG", "GGGG"]},
    "capacity": {"rho": 1, "q_max": 2},
    "operations": [{"id": "a", "t0": 0, "start": [0, 0], "goal": [3, 0]}],
}


def _doc(**changes):
    doc = json.loads(json.dumps(BASE))
    for key, value in changes.items():
        section, _, name = key.partition("__")
        if name:
            doc[section][name] = value
        elif value is None:
            doc.pop(section)
        else:
            doc[section] = value
    return doc


def test_builtin_scenarios_load_with_paper_settings() -> None:
    assert {"fig1", "fig2", "fig2-dense"} <= set(builtin_scenarios())
    fig1, fig2, dense = (load_scenario(n) for n in ("fig1", "fig2", "fig2-dense"))
    assert fig1.grid.shape == fig2.grid.shape == (500, 30, 30)
    assert (len(fig1.operations), fig1.rho, fig1.q_max) == (4, 1, 2)
    assert (len(fig2.operations), fig2.rho, fig2.q_max) == (100, 5, 10)
    assert (len(dense.operations), dense.rho, dense.q_max) == (600, 2, 4)
    assert fig2.cost.k_att == 2.5 and fig2.cost.k_rep == 2 and fig2.cost.lam == 10 and fig2.cost.gamma == 0.8
    assert fig2.planner.l == 2
    for sc in (fig1, fig2, dense):
        assert {Zone.RED, Zone.YELLOW, Zone.GREEN} <= set(np.unique(sc.zones).tolist())


def test_random_operations_follow_section_iv() -> None:
    sc = load_scenario("fig2")
    ops = sc.operations
    assert ops == load_scenario("fig2").operations  # reproducible
    assert ops != sc.with_seed(1).operations
    t0 = np.array([o.t0 for o in ops])
    assert t0.min() >= 0 and t0.max() <= 50 and len(np.unique(t0)) > 20
    for o in ops:
        assert sc.zones[o.t0][o.start] != Zone.RED and sc.zones[o.t0][o.goal] != Zone.RED
        assert o.start != o.goal


def test_rows_are_north_first() -> None:
    z = zones_from_rows(["GGRY", "GYYG", "GGGG"], 4, 3)
    assert z[2, 2] == Zone.RED and z[3, 2] == Zone.YELLOW  # top row is j = ny - 1
    assert z[1, 1] == Zone.YELLOW and z[0, 0] == Zone.GREEN
    assert zones_to_rows(z) == ["GGRY", "GYYG", "GGGG"]


def test_png_zone_map_most_restrictive_pixel_wins(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    img = np.zeros((6, 8, 3), dtype=np.uint8)  # ny = 3, nx = 4, 2×2 pixels a cell
    img[...] = (0, 200, 0)
    img[0:2, 4:6] = (230, 20, 20)  # cell (2, 2) red
    img[2:4, 2:4] = (255, 230, 0)  # cell (1, 1) yellow
    img[5, 7] = (230, 20, 20)  # one red pixel in cell (3, 0) makes it red
    path = tmp_path / "zones.png"
    mpimg.imsave(path, img)
    z = zones_from_image(path, 4, 3)
    assert z[2, 2] == Zone.RED and z[1, 1] == Zone.YELLOW and z[3, 0] == Zone.RED and z[0, 0] == Zone.GREEN


def test_png_with_foreign_colours_names_the_region(tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    img = np.full((3, 4, 3), (0, 200, 0), dtype=np.uint8)
    img[1, 2] = (0, 0, 255)
    path = tmp_path / "bad.png"
    mpimg.imsave(path, img)
    with pytest.raises(ScenarioError, match=r"1 pixels are not a zone colour.*rows 1-1, columns 2-2"):
        zones_from_image(path, 4, 3)
    with pytest.raises(ScenarioError, match="k·nx"):
        zones_from_image(path, 5, 3)


def test_geojson_polygons_rasterise_onto_the_grid() -> None:
    g = Grid(10, 10, 5, cell_m=10.0)
    corners = g.enu_to_geodetic(np.array([[20.0, 20.0], [50.0, 20.0], [50.0, 45.0], [20.0, 45.0], [20.0, 20.0]]))
    ring = corners[:, [1, 0]].tolist()
    doc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"zone": "red", "name": "hospital"},
         "geometry": {"type": "Polygon", "coordinates": [ring]}}]}
    z = zones_from_geojson(doc, g, default=Zone.YELLOW)
    red = np.argwhere(z == Zone.RED)
    assert red[:, 0].min() == 2 and red[:, 0].max() == 4 and red[:, 1].min() == 2 and red[:, 1].max() == 4
    assert z[0, 0] == Zone.YELLOW
    far = g.enu_to_geodetic(np.array([[5e3, 5e3], [5.1e3, 5e3], [5.1e3, 5.1e3], [5e3, 5e3]]))
    doc["features"][0]["geometry"]["coordinates"] = [far[:, [1, 0]].tolist()]
    with pytest.raises(ScenarioError, match=r"feature 0 \(hospital\).*covers no cell"):
        zones_from_geojson(doc, g)
    doc["features"][0]["properties"]["zone"] = "purple"
    with pytest.raises(ScenarioError, match="red, yellow or green"):
        zones_from_geojson(doc, g)


def test_zone_changes_make_time_varying_red() -> None:
    sc = parse_scenario(_doc(zones={"rows": BASE["zones"]["rows"],
                                    "changes": [{"steps": [5, 10], "zone": "R", "cells": [[1, 0], [2, 0]]}]}))
    assert sc.zones[4, 1, 0] == Zone.GREEN and sc.zones[5, 1, 0] == Zone.RED and sc.zones[10, 2, 0] == Zone.GREEN


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"colour": "x"}, "scenario: unknown key 'colour'"),
        ({"grid__nz": 3}, "grid: unknown key 'nz'"),
        ({"capacity": None}, "missing key 'capacity'"),
        ({"zones__rows": ["GGG", "GYYG", "GGGG"]}, "zones.rows: row 0 has 3 characters"),
        ({"zones__rows": ["GGGG", "GGGG"]}, "zones.rows: has 2 rows"),
        ({"zones__rows": ["GGXG", "GGGG", "GGGG"]}, "'X' is not a zone"),
        (
            {"operations": [{"t0": 0, "start": [2, 2], "goal": [0, 0]}]},
            "operation op0: start \\[2, 2\\] is in a red zone",
        ),
        ({"operations": [{"t0": 0, "start": [0, 0], "goal": [9, 0]}]}, "goal \\[9, 0\\] lies outside the 4×3 grid"),
        ({"operations": [{"t0": 0, "start": [0, 0], "goal": [1, 0], "speed": 3}]}, "unknown key 'speed'"),
        ({"planner": {"l": 5}}, "planner.l: l·cell_m/dt_s = 5·10/5 = 10.00 m/s exceeds"),
        ({"planner": {"l": 0.5}}, "planner.l: l must be a number >= 1"),
        ({"vehicle": {"speed_m_s": 4.0}},
         r"planner.l: .* 3.20 m/s of the scenario's \[vehicle\] \(0.8 × speed_m_s 4 m/s\)"),
        ({"vehicle": {"wpnav_speed_m_s": 10.0}}, "vehicle: unknown key 'wpnav_speed_m_s'"),
        ({"vehicle": {"accel_m_s2": 0}}, "vehicle.accel_m_s2: must be positive"),
        ({"params": {"gamma": 1.5}}, "params.gamma"),
        ({"params": {"k_attt": 1}}, "params: unknown key 'k_attt'"),
        ({"capacity__rho": 3}, "capacity.rho: ρ must lie in"),
        ({"capacity__rho": [[1, 1], [1, 1]]}, "capacity.rho: must be an integer or 3 rows of 4 integers"),
        ({"grid__nx": 0}, "grid.nx: must be >= 1"),
        ({"zones": {"rows": BASE["zones"]["rows"], "image": "a.png"}}, "exactly one of rows, image, geojson"),
        ({"operations": None}, "has no operations"),
    ],
)
def test_bad_scenarios_say_what_and_where(changes, message) -> None:
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(_doc(**changes))


def test_the_grid_is_checked_against_each_real_vehicle() -> None:
    """The scenario's l·cell_m/dt_s check runs against a vehicle's own limits, named as it names them;
    the scenario's [vehicle] table (all four limits) round-trips through to_dict."""
    sc = parse_scenario(_doc(vehicle={"speed_m_s": 7.0, "accel_m_s2": 1.5, "jerk_m_s3": 2.0, "radius_m": 1.0}))
    assert sc.to_dict()["vehicle"] == {"speed_m_s": 7.0, "accel_m_s2": 1.5, "jerk_m_s3": 2.0, "radius_m": 1.0}
    assert sc.planner.l * sc.grid.cell_m / sc.grid.dt_s == 4.0  # BASE: l = 2, 10 m cells, 5 s steps
    sc.check_vehicle(VehicleLimits(speed_m_s=5.0), who="vehicle 3")  # 0.8 × 5 = 4: just enough
    with pytest.raises(ScenarioError, match=r"4.00 m/s exceeds the design speed 3.92 m/s of vehicle 3 "
                                            r"\(0.8 × WP_SPD 4.9 m/s\)"):
        sc.check_vehicle(VehicleLimits(speed_m_s=4.9), who="vehicle 3", speed_text="WP_SPD 4.9 m/s")


def test_scenario_files_toml_and_json(tmp_path: Path) -> None:
    (tmp_path / "s.json").write_text(json.dumps(BASE))
    assert load_scenario(tmp_path / "s.json").operations[0].goal == (3, 0)
    (tmp_path / "bad.toml").write_text("[grid\nnx = 3")
    with pytest.raises(ScenarioError, match="bad.toml: not valid TOML"):
        load_scenario(tmp_path / "bad.toml")
    with pytest.raises(ScenarioError, match="not a shipped scenario"):
        load_scenario("no-such-scenario")
    with pytest.raises(ScenarioError, match="cannot read scenario"):
        load_scenario(tmp_path / "missing.toml")


MAPF = DATA_DIR / "mapf"


@pytest.mark.parametrize(("name", "obstacles"), [("Berlin_1_256.map", 17996), ("Boston_0_256.map", 17768),
                                                 ("Paris_1_256.map", 18296)])
def test_movingai_city_maps_become_zones(name: str, obstacles: int) -> None:
    from mission.zonemaps import zones_from_movingai

    z = zones_from_movingai(MAPF / name)
    assert z.shape == (256, 256)
    assert int((z == Zone.RED).sum()) == obstacles  # the data README's obstacle count
    # streets next to buildings are yellow, open space away from them green
    from scipy.ndimage import binary_dilation

    near = binary_dilation(z == Zone.RED, structure=np.ones((3, 3), bool))
    assert np.all(z[near & (z != Zone.RED)] == Zone.YELLOW)
    assert np.all(z[~near] == Zone.GREEN)
    # map row 0 is north: the first text row is the top row j = 255
    rows = (MAPF / name).read_text().splitlines()[4:]
    assert [z[i, 255] == Zone.RED for i in range(256)] == [c == "@" for c in rows[0]]


def test_shipped_data_is_installed_with_its_licences_and_unchanged() -> None:
    import hashlib
    import re

    readme = (DATA_DIR / "README.md").read_text()
    listed = dict(re.findall(r"\| `([^`]+\.(?:map|json))`\s*\|[^\n]*`([0-9a-f]{64})` \|", readme))
    shipped = {p.name: p for kind in ("mapf", "geozones") for p in data_files(kind)}
    assert sorted(listed) == sorted(shipped) and len(shipped) == 7
    for name, digest in listed.items():
        assert hashlib.sha256(shipped[name].read_bytes()).hexdigest() == digest, name
    for licence in ("mapf/LICENCE-pibt2.txt", "geozones/LICENSE-interuss-monitoring.txt",
                    "geozones/LICENSE-UASGeoZones-ED-318.txt"):
        assert (DATA_DIR / licence).stat().st_size > 900
    assert data_file("mapf/Paris_1_256.map") == shipped["Paris_1_256.map"]
    with pytest.raises(ScenarioError, match="there are: Berlin_1_256.map, Boston_0_256.map, Paris_1_256.map"):
        data_file("mapf/Rome.map")
    with pytest.raises(ScenarioError, match="no shipped data set 'osm'"):
        data_files("osm")


def test_movingai_bad_file_is_named(tmp_path: Path) -> None:
    from mission.zonemaps import zones_from_movingai

    p = tmp_path / "x.map"
    p.write_text("type octile\nheight 2\nwidth 2\nmap\n..\n.#\n")
    with pytest.raises(ScenarioError, match=r"x.map: unknown map character '#' at row 1, column 1"):
        zones_from_movingai(p)
    p.write_text("hello")
    with pytest.raises(ScenarioError, match="not a MovingAI map"):
        zones_from_movingai(p)


@pytest.mark.parametrize(("feature", "message"), [
    ("not a feature", r"feature 0: must be a GeoJSON Feature"),
    ({"properties": {"zone": "red"}, "geometry": "square"}, "geometry must be Polygon or MultiPolygon"),
    ({"properties": {"zone": "red", "name": "park"},
      "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], ["x", 1], [0, 0]]]}},
     r"feature 0 \(park\): position 2 must be \[lon, lat\] numbers"),
    ({"properties": {"zone": "red"}, "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 91],
                                                                                      [0, 0]]]}},
     r"position 2 \[1.0, 91.0\] is not a \[lon, lat\]"),
])
def test_bad_geojson_names_the_feature(feature, message) -> None:
    doc = {"type": "FeatureCollection", "features": [feature]}
    with pytest.raises(ScenarioError, match=message):
        zones_from_geojson(doc, Grid(4, 4, 1))


def test_polygon_outside_the_grid_says_where_the_grid_is() -> None:
    g = Grid(4, 4, 1)  # origin 37.5072 N, -122.2605 E
    doc = {"type": "FeatureCollection", "features": [{"properties": {"zone": "Y", "name": "far"}, "geometry": {
        "type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 0]]]}}]}
    with pytest.raises(ScenarioError, match=r"\(far\): covers no cell .* lat 37.50720…37.50756, lon -122.26050"):
        zones_from_geojson(doc, g)
