"""The demo report: flown demand, summary.json, GeoJSON, figures and the HTML page.

Runs are real fig1 / city plans (mission.planners.plan_sequence) "flown" along their cell centres
(tests/report_runs.py), so the flown cells equal the planned ones until a test moves a sample.
"""

from __future__ import annotations

import doctest
import json
import re

import numpy as np
import pytest

import utm_gcs.report
from mission.airspace import Zone, congestion, demand
from mission.grid import Grid
from mission.metrics import congestion_metrics
from mission.scenario import load_scenario
from utm_gcs.report import flown_cells, flown_metrics, plan_metrics, write_report, zone_rectangles

from report_runs import demo_run  # tests/ is on sys.path (pytest's rootdir-relative import)

REASON = "stale: conflicts with <seq 3> & was not replanned"


def _metrics_of(run, plans):
    a = run.scenario.airspace()
    return congestion_metrics(demand(run.scenario.grid, plans), a.q, a.zones, eps1=a.eps1, eps2=a.eps2)


@pytest.fixture(scope="module")
def fig1_report(tmp_path_factory):
    run = demo_run("fig1", abort={"c": 8}, reject={"d": REASON})
    out = tmp_path_factory.mktemp("fig1")
    (out / "plans.json").write_text("{}")
    (out / "tlogs").mkdir()
    (out / "tlogs" / "a.tlog").write_bytes(b"\xfd")
    return run, out, write_report(run, out)


# -- flown_cells ----------------------------------------------------------------------------------
GRID = Grid(nx=4, ny=3, n_steps=10, cell_m=10.0, dt_s=2.0, epoch_s=100.0)


def test_flown_cells_reads_the_first_sample_at_or_after_each_step() -> None:
    track = [[99.0, 35.0, 25.0],    # before step 0: never read
             [100.0, 5.0, 5.0],     # exactly at step 0 (t = 100 s) -> (0, 0)
             [101.9, 15.0, 5.0],    # just before step 1
             [102.5, 15.0, 15.0],   # first at or after step 1 (t = 102 s) -> (1, 1)
             [106.0, 39.9, 29.9]]   # steps 2 and 3 (104 s, 106 s) both read it -> (3, 2)
    assert flown_cells(track, GRID, [0, 1, 2, 3]).tolist() == [[0, 0, 0], [1, 1, 1], [2, 3, 2], [3, 3, 2]]


def test_flown_cells_drops_steps_after_the_track_and_samples_outside_the_grid() -> None:
    track = [[100.0, 5.0, 5.0], [102.0, 45.0, 5.0], [104.0, 25.0, -0.1]]
    # step 1 is east of the grid, step 2 south of it, steps 3 and 4 come after the last sample
    assert flown_cells(track, GRID, [0, 1, 2, 3, 4]).tolist() == [[0, 0, 0]]
    assert flown_cells(np.zeros((0, 3)), GRID, [0, 1]).shape == (0, 3)


def test_flown_cells_tolerates_a_sample_a_hair_before_the_step_like_the_executor() -> None:
    assert flown_cells([[102.0 - 1e-12, 25.0, 5.0]], GRID, [1]).tolist() == [[1, 2, 0]]


@pytest.mark.parametrize("track, match", [(np.zeros((3, 2)), r"shape \(n, 3\).*\(3, 2\)"),
                                          ([[1.0, 0, 0], [0.5, 0, 0]], "non-decreasing")])
def test_flown_cells_refuses_bad_tracks(track, match) -> None:
    with pytest.raises(ValueError, match=match):
        flown_cells(track, GRID, [0])


# -- flown demand against the plans ----------------------------------------------------------------
def test_tracks_through_the_cell_centres_fly_exactly_the_planned_cells() -> None:
    run = demo_run("fig1", baselines=False)
    g = run.scenario.grid
    assert len(run.flown) == 4
    for op in run.flown:
        assert np.array_equal(flown_cells(op.track, g, op.cells[:, 0]), op.cells)
    planned, flown = plan_metrics(run), flown_metrics(run)
    assert planned.scalars() == flown.scalars()
    assert np.array_equal(planned.cumulative_per_step, flown.cumulative_per_step)
    assert np.array_equal(planned.maximum_per_step, flown.maximum_per_step)
    assert planned.scalars() == _metrics_of(run, [o.cells for o in run.ops]).scalars()


def test_one_sample_in_the_neighbouring_cell_moves_one_unit_of_demand_and_one_step_of_conformance(tmp_path) -> None:
    run = demo_run("fig1", baselines=False)
    g, sc = run.scenario.grid, run.scenario
    op = run.ops[0]
    row = 5
    k, i, j = (int(v) for v in op.cells[row])
    ni = i + 1 if i + 1 < g.nx and sc.zones[k, i + 1, j] != Zone.RED else i - 1
    assert sc.zones[k, ni, j] != Zone.RED and not any((c[1:] == [ni, j]).all() and c[0] == k for c in op.cells)
    at = np.flatnonzero(np.isclose(op.track[:, 0], g.step_time_s(k)))
    assert at.size == 1
    op.track[at[0], 1] += (ni - i) * g.cell_m

    fc = flown_cells(op.track, g, op.cells[:, 0])
    assert (fc != op.cells).any(axis=1).sum() == 1 and fc[row].tolist() == [k, ni, j]

    before = demand(g, [o.cells for o in run.ops])
    after = demand(g, [o.cells for o in run.ops[1:]] + [fc])
    diff = after - before
    assert diff[k, i, j] == -1 and diff[k, ni, j] == 1 and np.abs(diff).sum() == 2

    q = sc.airspace().q
    expected = (plan_metrics(run).cumulative
                + congestion(before[k, i, j] - 1, q[k, i, j]) - congestion(before[k, i, j], q[k, i, j])
                + congestion(before[k, ni, j] + 1, q[k, ni, j]) - congestion(before[k, ni, j], q[k, ni, j]))
    s = write_report(run, tmp_path)
    assert s["congestion"]["flown"]["cumulative"] == pytest.approx(float(expected), abs=1e-12)
    assert s["congestion"]["planned"] == plan_metrics(run).scalars()
    r = s["operations"][0]
    assert (r["track_steps"], r["track_steps_in_cell"]) == (len(op.cells), len(op.cells) - 1)


def test_an_aborted_operation_counts_only_the_steps_it_flew(fig1_report) -> None:
    run, _, s = fig1_report
    c = next(o for o in run.ops if o.op_id == "c")
    assert c.status == "aborted" and len(c.cells) > 8
    assert np.array_equal(flown_cells(c.track, run.scenario.grid, c.cells[:, 0]), c.cells[:8])
    row = next(r for r in s["operations"] if r["id"] == "c")
    assert (row["status"], row["track_steps"], row["steps"]) == ("aborted", 8, 8)
    flown_plans = [o.cells if o.op_id != "c" else o.cells[:8] for o in run.flown]
    assert s["congestion"]["flown"] == _metrics_of(run, flown_plans).scalars()
    assert s["congestion"]["flown"]["cumulative"] < s["congestion"]["planned"]["cumulative"]


# -- summary.json ---------------------------------------------------------------------------------
def test_summary_json_holds_rows_totals_congestion_and_is_what_was_returned(fig1_report) -> None:
    run, out, s = fig1_report
    assert json.loads((out / "summary.json").read_text()) == s
    assert s["settings"] == run.settings and s["stats"] == run.stats
    assert s["scenario"]["name"] == "fig1" and s["scenario"]["grid"]["dt_s"] == 10.0
    assert [r["id"] for r in s["operations"]] == ["a", "b", "c", "d"]
    assert {k: s["totals"][k] for k in (
        "operations", "planned", "completed", "aborted", "rejected")} == {
        "operations": 4, "planned": 3, "completed": 2, "aborted": 1, "rejected": 1}
    steps = sum(o.steps_total for o in run.flown)
    assert s["totals"]["conformance"] == sum(o.steps_in_cell for o in run.flown) / steps
    a = s["operations"][0]
    cells = run.ops[0].cells
    assert a["planned_path_m"] == pytest.approx(10.0 * np.hypot(*np.diff(cells[:, 1:], axis=0).T).sum())
    assert a["system_id"] == 1 and a["operator"] == "operator-0" and a["conformance"] == 1.0
    for mode, plans in run.baseline.items():
        assert s["congestion"]["baselines"][mode] == _metrics_of(run, plans).scalars()


def test_a_rejected_operation_is_in_the_table_with_its_reason_and_in_no_figure(fig1_report) -> None:
    run, out, s = fig1_report
    d = next(r for r in s["operations"] if r["id"] == "d")
    assert (d["status"], d["reason"], d["planned_steps"], d["conformance"]) == ("rejected", REASON, None, None)
    assert set(s["figures"]) == {"map.png", "congestion.png", "schedule.png", "conformance.png"}
    for name, meta in s["figures"].items():
        assert "d" not in meta["ops"], name
    assert "a" in s["figures"]["map.png"]["ops"]
    for name in ("plans.geojson", "tracks.geojson"):
        assert "d" not in [f["properties"]["id"] for f in json.loads((out / name).read_text())["features"]]


# -- GeoJSON --------------------------------------------------------------------------------------
def _positions(geom):
    c = np.asarray(geom["coordinates"], dtype=np.float64)
    return c.reshape(-1, c.shape[-1])


@pytest.mark.parametrize("name", ["zones.geojson", "plans.geojson", "tracks.geojson"])
def test_geojson_files_are_lon_lat_inside_the_grid(fig1_report, name) -> None:
    run, out, _ = fig1_report
    doc = json.loads((out / name).read_text())
    assert doc["type"] == "FeatureCollection" and doc["features"]
    b = run.scenario.grid.bounds_geodetic()  # (lat, lon) corners
    tol = 1e-7  # the files round to 1e-7°: a corner of the grid may round just outside it
    for f in doc["features"]:
        assert f["type"] == "Feature"
        p = _positions(f["geometry"])
        assert p.shape[1] == 2
        assert np.all((p[:, 0] >= b[:, 1].min() - tol) & (p[:, 0] <= b[:, 1].max() + tol)), "lon"
        assert np.all((p[:, 1] >= b[:, 0].min() - tol) & (p[:, 1] <= b[:, 0].max() + tol)), "lat"


def test_geojson_counts_and_properties_match_the_run(fig1_report) -> None:
    run, out, _ = fig1_report
    g = run.scenario.grid
    plans = json.loads((out / "plans.geojson").read_text())["features"]
    assert [f["properties"]["id"] for f in plans] == ["a", "b", "c"]
    a = plans[0]
    assert a["geometry"]["type"] == "LineString" and len(a["geometry"]["coordinates"]) == len(run.ops[0].cells)
    assert a["properties"]["step_times_s"] == g.step_time_s(run.ops[0].cells[:, 0]).tolist()
    first = g.cell_center_geodetic(run.ops[0].cells[0, 1:])
    assert a["geometry"]["coordinates"][0] == pytest.approx([first[1], first[0]], abs=1e-7)
    tracks = json.loads((out / "tracks.geojson").read_text())["features"]
    assert [(f["properties"]["id"], f["properties"]["status"]) for f in tracks] == [
        ("a", "completed"), ("b", "completed"), ("c", "aborted")]
    assert len(tracks[2]["geometry"]["coordinates"]) == len(run.ops[2].track)
    zones = json.loads((out / "zones.geojson").read_text())["features"]
    z0 = run.scenario.zones[0]
    for cls, name in ((Zone.YELLOW, "yellow"), (Zone.RED, "red")):
        assert sum(f["properties"]["cells"] for f in zones if f["properties"]["zone"] == name) == (z0 == cls).sum()
    assert len(zones) < 30  # merged: fig1 has 226 yellow and red cells
    for f in zones:
        ring = f["geometry"]["coordinates"][0]
        assert len(ring) == 5 and ring[0] == ring[-1]
        en = g.geodetic_to_enu(np.asarray(ring)[:, ::-1])[:, :2]
        (ax, ay), (bx, by) = en[1] - en[0], en[2] - en[1]
        assert ax * by - ay * bx > 0  # counter-clockwise exterior ring
        i, j = g.enu_to_cell(en[:4].mean(axis=0))
        assert z0[i, j] == {"yellow": Zone.YELLOW, "red": Zone.RED}[f["properties"]["zone"]]


@pytest.mark.parametrize("name", ["fig1", "city"])
def test_zone_rectangles_cover_the_yellow_and_red_cells_exactly_once(name) -> None:
    z0 = load_scenario(name).zones[0]
    painted = np.zeros(z0.shape, dtype=np.int64)
    seen = np.zeros(z0.shape, dtype=np.int64)
    rects = zone_rectangles(z0)
    for zone, i0, j0, i1, j1 in rects:
        painted[i0:i1 + 1, j0:j1 + 1] = zone
        seen[i0:i1 + 1, j0:j1 + 1] += 1
    assert np.array_equal(painted, np.where(z0 == Zone.GREEN, 0, z0))
    assert seen.max() == 1
    assert len(rects) < (z0 != Zone.GREEN).sum() / 3


# -- figures and the page -------------------------------------------------------------------------
def test_figures_are_pngs_and_the_page_embeds_them(fig1_report) -> None:
    _, out, s = fig1_report
    page = (out / "report.html").read_text(encoding="utf-8")
    for name in s["figures"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert page.count('src="data:image/png;base64,') == len(s["figures"]) == 4
    assert not re.search(r'(src|href)="(https?:)?//', page)


def test_the_page_lists_every_op_escapes_text_and_links_the_files(fig1_report) -> None:
    run, out, _ = fig1_report
    page = (out / "report.html").read_text(encoding="utf-8")
    for op in run.ops:
        assert f"<td>{op.op_id}</td>" in page
    assert "stale: conflicts with &lt;seq 3&gt; &amp; was not replanned" in page and "<seq 3>" not in page
    assert '<tr class="rejected">' in page and '<tr class="aborted">' in page
    links = re.findall(r'<a href="([^"]+)"', page)
    assert {"plans.json", "tlogs/a.tlog", "zones.geojson", "plans.geojson", "tracks.geojson",
            "summary.json"} <= set(links)
    assert "report.html" not in links
    assert all((out / href).exists() for href in links)


def test_city_report_has_ten_operations_in_its_figures(tmp_path) -> None:
    run = demo_run("city", baselines=False)
    s = write_report(run, tmp_path)
    assert len(s["figures"]["map.png"]["ops"]) == len(run.ops) == 10
    assert s["congestion"]["baselines"] == {}
    assert s["congestion"]["planned"] == s["congestion"]["flown"]


def test_docstring_examples() -> None:
    result = doctest.testmod(utm_gcs.report)
    assert result.attempted >= 1 and result.failed == 0  # flown_cells' examples live in mission.conformance


def test_tracks_and_zeta_given_as_lists_of_tuples_like_the_executor_reports(tmp_path) -> None:
    run = demo_run("fig1", baselines=False)
    arrays = write_report(run, tmp_path / "arrays")
    for op in run.flown:
        op.track = [tuple(r) for r in op.track.tolist()]
        op.zeta = [tuple(r) for r in op.zeta.tolist()]
    lists = write_report(run, tmp_path / "lists")
    assert lists["congestion"] == arrays["congestion"] and lists["operations"] == arrays["operations"]
    assert (tmp_path / "lists" / "tracks.geojson").read_text() == (tmp_path / "arrays" / "tracks.geojson").read_text()


def test_an_accepted_operation_never_flown_is_planned_demand_but_not_flown(tmp_path) -> None:
    run = demo_run("fig1", baselines=False)
    b = run.ops[1]
    b.status, b.steps_total, b.steps_in_cell = "planned", 0, 0
    b.track, b.zeta = np.zeros((0, 3)), np.zeros((0, 2))
    s = write_report(run, tmp_path)
    row = s["operations"][1]
    assert (row["status"], row["conformance"], row["planned_steps"]) == ("planned", None, len(b.cells))
    assert s["totals"]["not_flown"] == 1 and s["totals"]["planned"] == 4 and s["totals"]["completed"] == 3
    assert "b" in s["figures"]["map.png"]["ops"]
    assert "b" not in s["figures"]["schedule.png"]["ops"] and "b" not in s["figures"]["conformance.png"]["ops"]
    others = [o.cells for o in run.ops if o is not b]
    assert s["congestion"]["planned"] == _metrics_of(run, [o.cells for o in run.ops]).scalars()
    assert s["congestion"]["flown"] == _metrics_of(run, others).scalars()
    assert '<tr class="planned">' in (tmp_path / "report.html").read_text(encoding="utf-8")


def test_the_page_reads_summary_and_map_first_and_parameters_last(fig1_report) -> None:
    _, out, _ = fig1_report
    page = (out / "report.html").read_text(encoding="utf-8")
    order = [page.index(s) for s in ("<h2>Summary</h2>", 'alt="map.png"', "<h2>Operations</h2>",
                                     "<h2>Parameters</h2>", "<h3>run statistics</h3>", "<h2>Files</h2>")]
    assert order == sorted(order)


def test_an_aborted_flight_is_not_drawn_as_a_perfect_one() -> None:
    """Checked until its abort, an operation with 1 of 1 steps in cell was a 100 % bar; it is its share of the plan."""
    from utm_gcs.figures import conformance_bars

    heights, labels = conformance_bars([1.0, 1.0, 0.5], ["aborted", "completed", "aborted"],
                                       [(1, 1), (24, 24), (3, 6)], [23, 24, 24])
    assert heights.tolist() == pytest.approx([100 / 23, 100.0, 12.5])
    assert labels == ["1/23\nof plan", "24/24\nsteps", "3/24\nof plan"]
    heights, _ = conformance_bars([1.0], ["aborted"], [(1, 1)], None)  # without plan lengths: as checked
    assert heights.tolist() == [100.0]
