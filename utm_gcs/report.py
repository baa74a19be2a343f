"""The report of a ``utm-gcs demo`` run: summary.json, PNG figures, GeoJSON and one HTML page.

:func:`write_report` takes the :class:`~utm_gcs.demo_data.DemoRun` the demo hands over and writes
into ``out_dir``:

- ``summary.json``: settings, scenario parameters, one row per operation, totals, congestion
  metrics (docs/architecture.md) of the planned demand (RFTT, the accepted plans), of the *flown* demand and
  of each RFTT-off baseline, the run's stats, and which operations each figure shows;
- ``map.png`` (planned paths solid, flown tracks dashed, as the paper's Fig. 1 / Fig. 4),
  ``congestion.png`` (Fig. 2: per-step cumulative and maximum congestion), ``schedule.png``
  (ζ − t per vehicle), ``conformance.png`` (per-operation share of steps in the reserved cell);
- ``zones.geojson``, ``plans.geojson``, ``tracks.geojson`` (RFC 7946, WGS84 [lon, lat]);
- ``report.html``: one self-contained page (figures embedded), linking the other files of
  ``out_dir`` (plans.json, tlogs, .plan files, GeoJSON, ...) by relative links.

Flown demand: the cell a vehicle occupied at plan step t_j is the cell of its first track sample
at or after t_j (:func:`mission.conformance.flown_cells`, the rule the flight monitor applies); steps with no
sample at or after them (after an abort, or a link loss) are not counted, nor are samples outside the grid.
"""

from __future__ import annotations

import base64
import html
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mission.airspace import Zone
from mission.conformance import STEP_TOLERANCE_S, flown_cells
from mission.grid import Grid
from mission.metrics import CongestionMetrics, airspace_metrics
from mission.scenario import Scenario
from utm_gcs.demo_data import DemoOp, DemoRun
from utm_gcs.figures import (
    STATUS_COLORS,
    plot_conformance,
    plot_congestion_curves,
    plot_schedule_error,
    plot_zone_paths,
)

__all__ = ["write_report", "flown_cells", "flown_metrics", "plan_metrics", "zone_rectangles", "zones_geojson",
           "plans_geojson", "tracks_geojson"]

_ZONE_NAMES = {Zone.YELLOW: "yellow", Zone.RED: "red"}


# -- flown demand ---------------------------------------------------------------------------------
def _metrics(scenario: Scenario, plans: Sequence[ArrayLike]) -> CongestionMetrics:
    airspace = scenario.airspace()
    for cells in plans:
        if len(cells):
            airspace.add_plan(cells)
    return airspace_metrics(airspace)


def plan_metrics(run: DemoRun) -> CongestionMetrics:
    """Congestion of the accepted plans (RFTT, as planned)."""
    return _metrics(run.scenario, [o.cells for o in run.ops if o.cells is not None])


def flown_metrics(run: DemoRun) -> CongestionMetrics:
    """Congestion of the cells the vehicles actually occupied at each plan step (module notes)."""
    return _metrics(run.scenario, [_op_flown(run.scenario.grid, o) for o in run.flown if o.cells is not None])


def _track(op: DemoOp) -> NDArray[np.float64]:
    """``op.track`` as an (n, 3) array (the executor's reports hold lists of tuples)."""
    return np.asarray(op.track, dtype=np.float64).reshape(-1, 3)


def _active_zeta(grid: Grid, op: DemoOp) -> NDArray[np.float64]:
    """``op.zeta`` from the plan's first step on: before it the vehicle waits, ζ held at t0, and ζ − t
    (up to t0 minus the take-off time) would dwarf the schedule error in flight."""
    assert op.cells is not None
    z = np.asarray(op.zeta, dtype=np.float64).reshape(-1, 2)
    return z[z[:, 0] >= grid.step_time_s(op.cells[0, 0]) - STEP_TOLERANCE_S]


def _op_flown(grid: Grid, op: DemoOp) -> NDArray[np.int64]:
    assert op.cells is not None
    return flown_cells(_track(op), grid, op.cells[:, 0])


# -- summary --------------------------------------------------------------------------------------
def _path_m(cells: NDArray[np.int64] | None, cell_m: float) -> float | None:
    if cells is None:
        return None
    return float(np.hypot(*np.diff(cells[:, 1:], axis=0).T).sum() * cell_m)


def _op_row(grid: Grid, op: DemoOp) -> dict[str, Any]:
    flown = op.status in ("completed", "aborted") and op.cells is not None
    row: dict[str, Any] = {
        "id": op.op_id, "operator": op.operator, "system_id": op.system_id, "status": op.status, "reason": op.reason,
        "steps": op.steps_total, "steps_in_cell": op.steps_in_cell,
        "conformance": op.conformance if flown else None,
        "max_schedule_error_s": op.max_schedule_error_s if flown else None,
        "planned_steps": None if op.cells is None else int(len(op.cells)),
        "t0_s": None if op.cells is None else float(grid.step_time_s(op.cells[0, 0])),
        "planned_path_m": _path_m(op.cells, grid.cell_m)}
    if flown:
        assert op.cells is not None
        fc = _op_flown(grid, op)
        planned = {tuple(r) for r in op.cells.tolist()}
        row["track_steps"] = int(len(fc))
        row["track_steps_in_cell"] = sum(tuple(r) in planned for r in fc.tolist())
    return row


def _totals(run: DemoRun) -> dict[str, Any]:
    steps = sum(o.steps_total for o in run.flown)
    in_cell = sum(o.steps_in_cell for o in run.flown)
    count = {s: sum(o.status == s for o in run.ops) for s in ("completed", "aborted", "rejected")}
    flown = {id(o) for o in run.flown}
    count["not_flown"] = sum(o.cells is not None and id(o) not in flown for o in run.ops)  # accepted, never flown
    return {"operations": len(run.ops), "planned": sum(o.cells is not None for o in run.ops), **count,
            "steps": steps, "steps_in_cell": in_cell, "conformance": in_cell / steps if steps else None}


def _jsonable(x: Any) -> Any:
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (set, frozenset, tuple)):
        return list(x)
    return str(x)


# -- GeoJSON --------------------------------------------------------------------------------------
def _lonlat(grid: Grid, en: ArrayLike) -> list[list[float]]:
    lla = grid.enu_to_geodetic(np.asarray(en, dtype=np.float64).reshape(-1, 2))
    return np.round(lla[:, 1::-1], 7).tolist()  # 1e-7° is about 1 cm


def _collection(features: list[dict[str, Any]]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": features}


def _feature(kind: str, coords: Any, props: dict[str, Any]) -> dict[str, Any]:
    return {"type": "Feature", "geometry": {"type": kind, "coordinates": coords}, "properties": props}


def _line(grid: Grid, en: NDArray[np.float64], props: dict[str, Any]) -> dict[str, Any]:
    coords = _lonlat(grid, en)
    return _feature("LineString", coords if len(coords) > 1 else coords * 2, props)


def zone_rectangles(zones2d: ArrayLike) -> list[tuple[int, int, int, int, int]]:
    """Yellow and red cells of an (nx, ny) zone map merged into rectangles.

    Runs of one class along each row (east) are merged, then a run repeated unchanged in the
    rows just north of it joins them. Returns ``(zone, i0, j0, i1, j1)`` with inclusive cell
    corners; green (the default) is not listed.

    >>> zone_rectangles([[2, 2, 0], [2, 2, 1]])
    [(2, 0, 0, 1, 1), (1, 1, 2, 1, 2)]
    """
    z = np.asarray(zones2d)
    if z.ndim != 2:
        raise ValueError(f"zones2d must have shape (nx, ny), got {z.shape}")
    done: list[tuple[int, int, int, int, int]] = []
    open_: dict[tuple[int, int, int], int] = {}  # (zone, i0, i1) -> first row j0
    nx, ny = z.shape
    for j in range(ny + 1):
        runs: set[tuple[int, int, int]] = set()
        if j < ny:
            col = z[:, j]
            edges = np.flatnonzero(np.diff(col)) + 1
            for i0, i1 in zip(np.r_[0, edges], np.r_[edges, nx]):
                if int(col[i0]) in _ZONE_NAMES:
                    runs.add((int(col[i0]), int(i0), int(i1) - 1))
        for key in [k for k in open_ if k not in runs]:
            done.append((key[0], key[1], open_.pop(key), key[2], j - 1))
        for key in runs:
            open_.setdefault(key, j)
    return sorted(done, key=lambda r: (r[2], r[1]))


def zones_geojson(scenario: Scenario) -> dict[str, Any]:
    """The yellow and red zones of step 0 as rectangles (:func:`zone_rectangles`), property ``zone``."""
    g = scenario.grid
    feats = []
    for zone, i0, j0, i1, j1 in zone_rectangles(scenario.zones[0]):
        w, s, e, n = i0 * g.cell_m, j0 * g.cell_m, (i1 + 1) * g.cell_m, (j1 + 1) * g.cell_m
        ring = _lonlat(g, [[w, s], [e, s], [e, n], [w, n], [w, s]])  # counter-clockwise (RFC 7946 §3.1.6)
        feats.append(_feature("Polygon", [ring], {"zone": _ZONE_NAMES[Zone(zone)],
                                                  "cells": (i1 - i0 + 1) * (j1 - j0 + 1)}))
    return _collection(feats)


def plans_geojson(run: DemoRun) -> dict[str, Any]:
    """One LineString per accepted plan through its cell centres, with its step times."""
    g = run.scenario.grid
    return _collection([
        _line(g, g.cell_center_enu(o.cells[:, 1:]),
              {"id": o.op_id, "operator": o.operator, "status": o.status, "t0": int(o.cells[0, 0]),
               "t0_s": float(g.step_time_s(o.cells[0, 0])), "step_times_s": g.step_time_s(o.cells[:, 0]).tolist()})
        for o in run.ops if o.cells is not None])


def tracks_geojson(run: DemoRun) -> dict[str, Any]:
    """One LineString per flown track (ops with at least one sample)."""
    g = run.scenario.grid
    return _collection([
        _line(g, t[:, 1:3], {"id": o.op_id, "system_id": o.system_id, "status": o.status,
                             "conformance": o.conformance, "t_start_s": float(t[0, 0]), "t_end_s": float(t[-1, 0])})
        for o in run.flown if len(t := _track(o))])


# -- figures --------------------------------------------------------------------------------------
def _param_line(run: DemoRun) -> str:
    sc, st = run.scenario, run.settings
    parts = [f"N={len(run.ops)}", f"ρ={sc.rho if isinstance(sc.rho, int) else 'map'}", f"q_max={sc.q_max}",
             f"l={sc.planner.l:g}", f"m={sc.cost.m}", f"{sc.grid.nx}×{sc.grid.ny} cells of {sc.grid.cell_m:g} m",
             f"dt={sc.grid.dt_s:g} s"]
    parts += [f"{k}={st[k]}" for k in ("planner", "seed", "speedup") if st.get(k) is not None]
    return ", ".join(parts)


def _figures(run: DemoRun, out_dir: Path, planned: CongestionMetrics, flown: CongestionMetrics,
             baselines: dict[str, CongestionMetrics]) -> dict[str, dict[str, Any]]:
    sc = run.scenario
    g = sc.grid
    params = _param_line(run)
    with_plan = [o for o in run.ops if o.cells is not None]
    flown_ops = [o for o in run.flown if o.cells is not None]
    flown_ids = {id(o) for o in flown_ops}
    figs: dict[str, dict[str, Any]] = {}

    plot_zone_paths(out_dir / "map.png", sc.zones[0], g.cell_m, {"accepted plans and flown tracks": [
        o.cells for o in with_plan]}, flown={"accepted plans and flown tracks": [
            _track(o)[:, 1:3] if id(o) in flown_ids else None for o in with_plan]},
        labels=[o.op_id for o in with_plan], title=f"{sc.name}: planned paths (solid) and flown tracks (dashed) "
                                                     f"({params})")
    figs["map.png"] = {"ops": [o.op_id for o in with_plan],
                       "caption": "Zone map with each accepted plan through its cell centres (solid, o start, "
                                  "□ goal) and the track its vehicle flew (dashed; × where a flight ended "
                                  "short of its goal)."}

    curves = {"rftt (planned)": planned, "flown (RFTT plans as flown)": flown}
    curves |= {f"{mode} (RFTT off, planned)": m for mode, m in baselines.items()}
    plot_congestion_curves(out_dir / "congestion.png", g.dt_s, {
        name: {"cumulative": m.cumulative_per_step, "maximum": m.maximum_per_step} for name, m in curves.items()},
        title=f"{sc.name}: congestion over time, RFTT plans as planned and as flown vs RFTT-off baselines ({params})")
    figs["congestion.png"] = {"ops": [o.op_id for o in with_plan], "series": list(curves),
                              "caption": "Per-step cumulative and maximum congestion over the non-red cells (Fig. 2 "
                                         "of the paper)."}

    plot_schedule_error(out_dir / "schedule.png", {o.op_id: _active_zeta(g, o) for o in flown_ops},
                        aborted=[o.op_id for o in flown_ops if o.status == "aborted"],
                        theta_s=run.settings.get("theta_s", run.stats.get("theta_s")),
                        title=f"{sc.name}: virtual time ζ against plan time t per vehicle ({params})")
    figs["schedule.png"] = {"ops": [o.op_id for o in flown_ops],
                            "caption": "ζ − t of the time-critical controller per flown operation from its first "
                                       "plan step on; × marks an abort."}

    plot_conformance(out_dir / "conformance.png", [o.op_id for o in flown_ops], [o.conformance for o in flown_ops],
                     [o.status for o in flown_ops], title=f"{sc.name}: conformance to the reserved cells ({params})",
                     counts=[(o.steps_in_cell, o.steps_total) for o in flown_ops],
                     planned_steps=[len(o.cells) if o.cells is not None else 0 for o in flown_ops])
    figs["conformance.png"] = {"ops": [o.op_id for o in flown_ops],
                               "caption": "Share of each flown operation's plan steps with its vehicle in the reserved "
                                          "cell (the executor's conformance monitor); for an aborted operation, the "
                                          "share of its whole plan, since it was checked only until the abort."}
    return figs


# -- HTML -----------------------------------------------------------------------------------------
_CSS = """body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1100px;color:#222}
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:.85em;margin:.5em 0}th,td{border:1px solid #ccc;padding:.2em .5em;
text-align:left;vertical-align:top}th{background:#f2f2f2}td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ddd}figcaption{font-size:.85em;color:#555}
""" + "".join(f"tr.{s} td.status{{background:{c};color:#fff;font-weight:bold}}" for s, c in STATUS_COLORS.items())


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (dict, list)):
        return json.dumps(v, default=_jsonable)
    return str(v)


def _cell(v: Any, cls: str = "") -> str:
    num = isinstance(v, (int, float)) and not isinstance(v, bool)
    klass = " ".join(c for c in (cls, "num" if num else "") if c)
    return f"<td class=\"{klass}\">{html.escape(_fmt(v))}</td>" if klass else f"<td>{html.escape(_fmt(v))}</td>"


def _kv_table(items: dict[str, Any]) -> str:
    rows = "".join(f"<tr><th>{html.escape(str(k))}</th>{_cell(v)}</tr>" for k, v in items.items())
    return f"<table>{rows}</table>"


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out |= _flatten(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


_OP_COLUMNS = [("id", "id"), ("operator", "operator"), ("system_id", "system"), ("status", "status"),
               ("reason", "reason"), ("planned_steps", "planned steps"), ("t0_s", "t0 (s)"),
               ("planned_path_m", "path (m)"), ("steps", "steps checked"), ("steps_in_cell", "steps in cell"),
               ("conformance", "conformance"), ("max_schedule_error_s", "max |ζ − t| (s)")]


def _html(summary: dict[str, Any], out_dir: Path, figs: dict[str, dict[str, Any]], links: list[str]) -> str:
    e = html.escape
    name = summary["scenario"]["name"]
    congestion = summary["congestion"]
    scenario = {k: v for k, v in summary["scenario"].items() if k != "description"}  # description heads the page
    cong_rows = "".join(
        f"<tr><th>{e(label)}</th>{_cell(m['cumulative'])}{_cell(m['maximum'])}{_cell(m['overload'])}</tr>"
        for label, m in [("planned (RFTT)", congestion["planned"]), ("flown", congestion["flown"])]
        + [(f"{k} (RFTT off)", m) for k, m in congestion["baselines"].items()])
    figures = "".join(
        f"<figure><img alt=\"{e(fname)}\" src=\"data:image/png;base64,"
        f"{base64.b64encode((out_dir / fname).read_bytes()).decode('ascii')}\">"
        f"<figcaption>{e(meta['caption'])}</figcaption></figure>" for fname, meta in figs.items())
    head = "".join(f"<th>{e(label)}</th>" for _, label in _OP_COLUMNS)
    body = "".join(
        f"<tr class=\"{e(r['status'])}\">"
        + "".join(_cell(r[key], "status" if key == "status" else "") for key, _ in _OP_COLUMNS) + "</tr>"
        for r in summary["operations"])
    files = "".join(f"<li><a href=\"{e(quote(href))}\">{e(href)}</a></li>" for href in links)
    return (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{e(name)}: utm-gcs demo report"
            f"</title><style>{_CSS}</style></head><body><h1>utm-gcs demo report: {e(name)}</h1>"
            f"<p>{e(summary['scenario'].get('description') or '')}</p>"
            f"<h2>Summary</h2>{_kv_table(summary['totals'])}"
            f"<table><tr><th>congestion (non-red cells)</th><th>cumulative</th><th>maximum</th><th>overload</th>"
            f"</tr>{cong_rows}</table>"
            f"<h2>Figures</h2>{figures}"
            f"<h2>Operations</h2><table><tr>{head}</tr>{body}</table>"
            f"<h2>Parameters</h2><h3>settings</h3>{_kv_table(_flatten(summary['settings']))}"
            f"<h3>scenario</h3>{_kv_table(_flatten(scenario))}"
            f"<h3>run statistics</h3>{_kv_table(_flatten(summary['stats']))}"
            f"<h2>Files</h2>{_replay_note(out_dir, links)}<ul>{files}</ul></body></html>")


def _replay_note(out_dir: Path, links: list[str]) -> str:
    """How to watch the run again on the live map, when it left a replay.json."""
    if "replay.json" not in links:
        return ""
    return (f"<p>Watch the flight again on the live map: <code>utm-gcs replay {html.escape(str(out_dir))}</code> "
            "(then open the address it prints; <a href=\"replay.json\">replay.json</a> holds the run).</p>")


def _links(out_dir: Path, run: DemoRun) -> list[str]:
    found = {p.relative_to(out_dir).as_posix() for p in out_dir.rglob("*") if p.is_file()}
    found |= {Path(os.path.relpath(o.tlog, out_dir)).as_posix() for o in run.ops if o.tlog is not None
              and Path(o.tlog).exists()}
    found.discard("report.html")
    return sorted(found)


# -- the report -----------------------------------------------------------------------------------
def write_report(run: DemoRun, out_dir: Path) -> dict[str, Any]:
    """Write the report of ``run`` into ``out_dir`` (created if missing); return the summary it wrote.

    See the module notes for the files. The summary's ``figures`` names, per PNG, the operations
    whose data it shows (a rejected operation is in none). ``run.settings`` goes into the summary
    as it is; of its keys the figures read ``planner``, ``seed`` and ``speedup`` (in the titles) and
    ``theta_s`` (the abort threshold θ, drawn on the ζ − t figure; else from ``run.stats``), each only
    when present. An accepted operation that was never flown (status ``"planned"``) is drawn on the
    map and counted in the planned demand, and counted as ``not_flown`` in the totals.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sc = run.scenario
    planned, flown = plan_metrics(run), flown_metrics(run)
    baselines = {mode: _metrics(sc, plans) for mode, plans in run.baseline.items()}
    summary: dict[str, Any] = {
        "settings": run.settings, "scenario": {**sc.to_dict(), "description": sc.description},
        "operations": [_op_row(sc.grid, o) for o in run.ops], "totals": _totals(run),
        "congestion": {"planned": planned.scalars(), "flown": flown.scalars(),
                       "baselines": {mode: m.scalars() for mode, m in baselines.items()}},
        "stats": run.stats}
    for fname, doc in (("zones.geojson", zones_geojson(sc)), ("plans.geojson", plans_geojson(run)),
                       ("tracks.geojson", tracks_geojson(run))):
        (out_dir / fname).write_text(json.dumps(doc))
    summary["figures"] = _figures(run, out_dir, planned, flown, baselines)
    summary = json.loads(json.dumps(summary, default=_jsonable))
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    (out_dir / "report.html").write_text(_html(summary, out_dir, summary["figures"], _links(out_dir, run)),
                                         encoding="utf-8")
    return summary
