"""The shipped `city` scenario: our own GeoJSON town near San Carlos, CA (the paper's Fig. 3 / Fig. 4)."""

from __future__ import annotations

import json
from importlib import resources

import numpy as np

from mission.airspace import Zone
from mission.planners import Plan, plan_sequence
from mission.scenario import builtin_scenarios, load_scenario
from mission.zonemaps import ZONE_NAMES, zones_from_geojson


def _features() -> list[dict]:
    return json.loads((resources.files("mission") / "scenarios" / "city.geojson").read_text())["features"]


def test_city_has_the_section_iv_settings_near_san_carlos() -> None:
    assert "city" in builtin_scenarios()
    sc = load_scenario("city")
    assert (sc.rho, sc.q_max, len(sc.operations)) == (1, 2, 10)
    g = sc.grid
    lat, lon, _ = g.cell_center_geodetic([g.nx / 2 - 0.5, g.ny / 2 - 0.5])
    assert abs(lat - 37.507) < 0.002 and abs(lon + 122.260) < 0.002  # within ~200 m of the paper's place
    assert sc.planner.l * g.cell_m / g.dt_s <= sc.vehicle.design_speed_m_s
    assert sc.zones.shape == g.shape and np.all(sc.zones == sc.zones[0])  # no time-bounded changes
    for code in (Zone.GREEN, Zone.YELLOW, Zone.RED):
        assert 0.1 < float(np.mean(sc.zones[0] == code)) < 0.6  # all three classes, none dominating


def test_city_features_are_the_fig3_classes_and_rasterise_as_drawn() -> None:
    feats = _features()
    names = {f["properties"]["name"]: ZONE_NAMES[f["properties"]["zone"].lower()] for f in feats}
    assert names["hospital (L-shaped)"] == Zone.RED and names["central park"] == Zone.GREEN
    assert names["avenue (east-west, 4 lanes)"] == Zone.YELLOW
    sc = load_scenario("city")
    z = sc.zones[0]
    # The town was drawn in local metres. The hospital is an L of x 300–385 m × y 30–100 m plus
    # x 345–385 m × y 100–170 m (9100 m², 91 cells of area); its east edge at 385 m halves cell
    # column 38, which counts as red (most restrictive wins): 9 × 7 + 5 × 7 = 98 cells.
    hospital = [f for f in feats if f["properties"]["name"] == "hospital (L-shaped)"]
    alone = zones_from_geojson({"type": "FeatureCollection", "features": hospital}, sc.grid)
    assert int((alone == Zone.RED).sum()) == 98
    assert np.all(z[30:38, 3:10] == Zone.RED) and np.all(z[34:38, 10:17] == Zone.RED)
    assert np.all(z[:, 19:21] == Zone.YELLOW)  # the avenue, y 190–215 m, crosses the town
    assert z[17, 28] == Zone.GREEN and z[19, 28] == Zone.YELLOW  # park, and the path through it
    assert np.all(z[5:10, 10:15] == Zone.GREEN)  # the apartment courtyard is open space, not boxed in


def test_every_city_operation_plans_exactly() -> None:
    sc = load_scenario("city")
    results = plan_sequence(sc.costmap(), sc.operations, planner="exact", pp=sc.planner)
    assert all(isinstance(r, Plan) for r in results), [r for r in results if not isinstance(r, Plan)]
    for r in results:
        k, i, j = np.asarray(r.cells).T
        assert not np.any(sc.zones[k, i, j] == Zone.RED)
