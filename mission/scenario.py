"""Scenario files: grid, zones, capacity, parameters and operations, in TOML or JSON.

A scenario file has these tables (every key not listed here is an error)::

    name = "fig2"                      # optional, defaults to the file stem
    description = "…"                  # optional

    [grid]                             # the space-time grid (mission.grid.Grid)
    nx = 30; ny = 30; n_steps = 500    # cells east, north; time steps
    cell_m = 10.0; dt_s = 5.0          # cell edge (m), step (s)
    epoch_s = 0.0                      # optional: plan-clock time of step 0
    origin = [37.5072, -122.2605, 0.0] # optional: lat, lon, alt of the SW corner of cell (0, 0)
    alt_m = 30.0                       # optional: flight layer above the origin

    [zones]                            # exactly one of rows / image / geojson / ed269 / ed318
    rows = ["GGYY…", …]                # ny strings of nx chars G/Y/R, NORTH ROW FIRST
    image = "map.png"                  # colour-coded PNG (path relative to the file)
    geojson = "zones.geojson"          # polygons with a "zone" property
    ed269 = "zones.json"               # EUROCAE ED-269 UAS geographical zones (mission.geozones)
    ed318 = "zones.geojson"            # EUROCAE ED-318 GeoZones (mission.geozones)
    default = "G"                      # geojson/ed269/ed318: class of cells no zone covers
    at = "2023-01-07T18:00:00Z"        # ed269/ed318 only, optional: apply only the zones active
                                       # at this UTC instant (default: every zone, whatever its schedule)
    utc_epoch = "2023-01-07T17:00:00Z" # … or: the UTC instant of plan-clock 0; each zone then holds
                                       # only at the steps its schedule is active (not with at)
    [[zones.changes]]                  # optional time-bounded changes (e.g. a temporary red zone)
    steps = [100, 200]                 # from step 100 up to, not including, 200
    zone = "R"
    cells = [[3, 4], [6, 8]]           # inclusive rectangle of cells [i0, j0], [i1, j1]

    [capacity]
    rho = 5                            # ρ: an integer, or ny rows (north first) of nx integers
    q_max = 10

    [params]                           # optional, mission.params.CostParams (Table I defaults)
    [planner]                          # optional, mission.params.PlannerParams: l, horizon, …
    [vehicle]                          # optional, mission.vehicle.VehicleLimits (ArduPilot defaults):
    speed_m_s = 10.0; accel_m_s2 = 2.5 # the plan moves at most 0.8 × speed_m_s (l·cell_m/dt_s)

    [[operations]]                     # explicit operations …
    id = "op1"; t0 = 0; start = [2, 3]; goal = [27, 25]
    [random]                           # … and/or random ones exactly as in Section IV
    n = 100; seed = 0; t0_max = 50     # t0 ~ U{0..t0_max}; start, goal ~ U(X) resampled out of R

Zone sources are exclusive: one file or table gives the whole base map, so what a cell is
never depends on the order of overlays; time-bounded ``changes`` then apply on top. ED-269 and
ED-318 zones apply to the flight layer ``grid.alt_m`` (vertical limits compared as
:mod:`mission.geozones` documents, with ``grid.origin`` altitude as the ground elevation).

The random generator follows Section IV: t0 uniform over the integer steps 0..t0_max, start and
goal uniform over the cells and resampled while red (at t0); we also resample a goal equal to its
start, since a zero-length operation reserves nothing to fly (a documented deviation).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.airspace import Airspace, Zone
from mission.costmap import CostMap, Mode
from mission.errors import MissionError, ScenarioError
from mission.geozones import utc_instant, zones_from_ed269, zones_from_ed318
from mission.grid import Grid
from mission.params import CostParams, PlannerParams
from mission.planners import Operation
from mission.vehicle import DESIGN_FRACTION, VehicleLimits
from mission.zonemaps import ZONE_NAMES, zones_from_geojson, zones_from_image, zones_from_rows

__all__ = ["Scenario", "RandomOperations", "load_scenario", "builtin_scenarios",
           "random_operations", "parse_scenario"]


@dataclass(frozen=True)
class RandomOperations:
    """Section IV's generator: ``n`` operations, ``t0 ~ U{0..t0_max}``, seeded."""

    n: int
    seed: int = 0
    t0_max: int = 50


@dataclass(frozen=True, eq=False)
class Scenario:
    """Everything needed to plan: see the module docstring for the file format."""

    name: str
    grid: Grid
    zones: NDArray[np.uint8]
    rho: int | NDArray[np.int64]
    q_max: int
    cost: CostParams = field(default_factory=CostParams)
    planner: PlannerParams = field(default_factory=PlannerParams)
    vehicle: VehicleLimits = field(default_factory=VehicleLimits)
    explicit_operations: tuple[Operation, ...] = ()
    random: RandomOperations | None = None
    alt_m: float = 30.0
    description: str = ""

    def __post_init__(self) -> None:
        self.check_vehicle(self.vehicle, who="the scenario's [vehicle]", where="planner.l",
                           speed_text=f"speed_m_s {self.vehicle.speed_m_s:g} m/s")
        for op in self.explicit_operations:
            _check_operation(self, op)

    def check_vehicle(self, vehicle: VehicleLimits, *, who: str, where: str | None = None,
                      speed_text: str | None = None) -> None:
        """Refuse a vehicle too slow for this grid: a plan may move ``l`` cells per step, so the vehicle's
        design speed (``DESIGN_FRACTION`` × its waypoint speed) must reach ``l·cell_m/dt_s``. ``who`` names
        the vehicle and ``speed_text`` its speed as the vehicle names it (``"WPNAV_SPEED 500 cm/s"``).

        Raises
        ------
        ScenarioError
        """
        speed = self.planner.l * self.grid.cell_m / self.grid.dt_s
        if speed > vehicle.design_speed_m_s + 1e-9:
            raise ScenarioError(
                f"l·cell_m/dt_s = {self.planner.l:g}·{self.grid.cell_m:g}/{self.grid.dt_s:g} = {speed:.2f} m/s exceeds "
                f"the design speed {vehicle.design_speed_m_s:.2f} m/s of {who} "
                f"({DESIGN_FRACTION:g} × {speed_text or f'speed {vehicle.speed_m_s:g} m/s'})",
                where=where)

    @property
    def operations(self) -> tuple[Operation, ...]:
        """Explicit operations followed by the random ones (if any)."""
        extra = () if self.random is None else random_operations(self, self.random)
        return self.explicit_operations + extra

    def with_seed(self, seed: int) -> Scenario:
        """The same scenario with the random generator re-seeded."""
        if self.random is None:
            return self
        return replace(self, random=replace(self.random, seed=int(seed)))

    def airspace(self) -> Airspace:
        return Airspace(self.grid, self.zones, rho=self.rho, q_max=self.q_max, eps1=self.cost.eps1,
                        eps2=self.cost.eps2)

    def costmap(self, mode: Mode | str = Mode.RFTT, *, incremental: bool = True) -> CostMap:
        return CostMap(self.airspace(), self.cost, mode=mode, incremental=incremental)

    def to_dict(self) -> dict[str, Any]:
        """The parameters (for reports and summaries; not the zone arrays)."""
        g = self.grid
        return {"name": self.name, "grid": {"nx": g.nx, "ny": g.ny, "n_steps": g.n_steps, "cell_m": g.cell_m,
                                            "dt_s": g.dt_s, "epoch_s": g.epoch_s,
                                            "origin": [g.origin_lat_deg, g.origin_lon_deg, g.origin_alt_m],
                                            "alt_m": self.alt_m},
                "rho": self.rho if isinstance(self.rho, int) else "array", "q_max": self.q_max,
                "params": self.cost.to_dict(),
                "planner": {f.name: getattr(self.planner, f.name) for f in fields(self.planner)},
                "vehicle": {f.name: getattr(self.vehicle, f.name) for f in fields(self.vehicle)},
                "random": None if self.random is None else {"n": self.random.n, "seed": self.random.seed,
                                                            "t0_max": self.random.t0_max},
                "n_operations": len(self.explicit_operations) + (0 if self.random is None else self.random.n)}


def _check_operation(sc: Scenario, op: Operation) -> None:
    g = sc.grid
    where = f"operation {op.op_id}"
    if not 0 <= op.t0 < g.n_steps:
        raise ScenarioError(f"t0 = {op.t0} lies outside the steps [0, {g.n_steps})", where=where)
    for name, c in (("start", op.start), ("goal", op.goal)):
        if not bool(g.contains_cell(*c)):
            raise ScenarioError(f"{name} {list(c)} lies outside the {g.nx}×{g.ny} grid", where=where)
        if sc.zones[op.t0, c[0], c[1]] == Zone.RED:
            raise ScenarioError(f"{name} {list(c)} is in a red zone at step {op.t0}", where=where)


def random_operations(sc: Scenario, spec: RandomOperations) -> tuple[Operation, ...]:
    """Section IV's random operations (see the module notes), reproducible from ``spec.seed``."""
    rng = np.random.default_rng(spec.seed)
    g = sc.grid
    t0_max = min(int(spec.t0_max), g.n_steps - 1)
    ops = []
    for n in range(int(spec.n)):
        t0 = int(rng.integers(0, t0_max + 1))
        free = sc.zones[t0] != Zone.RED
        if free.sum() < 2:
            raise ScenarioError(f"fewer than two free cells at step {t0}", where="random")

        def draw(free: np.ndarray = free) -> tuple[int, int]:
            while True:
                c = (int(rng.integers(0, g.nx)), int(rng.integers(0, g.ny)))
                if free[c]:
                    return c

        start = draw()
        goal = draw()
        while goal == start:
            goal = draw()
        ops.append(Operation(f"r{n:04d}", t0, start, goal))
    return tuple(ops)


# -- parsing --------------------------------------------------------------------------------------
_TOP = {"name", "description", "grid", "zones", "capacity", "params", "planner", "vehicle", "operations", "random"}
_GRID = {"nx", "ny", "n_steps", "cell_m", "dt_s", "epoch_s", "origin", "alt_m"}
_ZONES = {"rows", "image", "geojson", "ed269", "ed318", "default", "at", "utc_epoch", "changes"}
_ZONE_SOURCES = ("rows", "image", "geojson", "ed269", "ed318")
_CHANGE = {"steps", "zone", "cells"}
_CAP = {"rho", "q_max"}
_OP = {"id", "t0", "start", "goal"}
_RANDOM = {"n", "seed", "t0_max"}
_VEHICLE = {f.name for f in fields(VehicleLimits)}


def _table(doc: Any, where: str, allowed: set[str], required: set[str] = frozenset()) -> dict[str, Any]:
    if not isinstance(doc, dict):
        raise ScenarioError(f"must be a table, got {type(doc).__name__}", where=where)
    unknown = sorted(set(doc) - allowed)
    if unknown:
        raise ScenarioError(f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))} "
                            f"(allowed: {', '.join(sorted(allowed))})", where=where)
    missing = sorted(required - set(doc))
    if missing:
        raise ScenarioError(f"missing key{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))}",
                            where=where)
    return doc


def _int(v: Any, where: str, lo: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ScenarioError(f"must be an integer, got {v!r}", where=where)
    if lo is not None and v < lo:
        raise ScenarioError(f"must be >= {lo}, got {v}", where=where)
    return v


def _num(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"must be a finite number, got {v!r}", where=where)
    return float(v)


def _vehicle(doc: dict[str, Any]) -> VehicleLimits:
    values = {k: _num(v, f"vehicle.{k}") for k, v in doc.items()}
    for k, v in values.items():
        if v <= 0:
            raise ScenarioError("must be positive", where=f"vehicle.{k}")
    return VehicleLimits(**values)


def _cell(v: Any, where: str) -> tuple[int, int]:
    if not (isinstance(v, list) and len(v) == 2):
        raise ScenarioError(f"must be a cell [i, j], got {v!r}", where=where)
    return (_int(v[0], where), _int(v[1], where))


def _params(cls, doc: Any, where: str):
    if doc is None:
        return cls()
    names = {f.name for f in fields(cls)}
    _table(doc, where, names)
    try:
        return cls(**doc)
    except TypeError as exc:
        raise ScenarioError(str(exc), where=where) from exc


def _base_zones(zd: dict[str, Any], grid: Grid, alt_m: float, base_dir: Path) -> NDArray[np.uint8]:
    """The (nx, ny) or (n_steps, nx, ny) base map from the one source of ``[zones]`` (module notes)."""
    sources = [k for k in _ZONE_SOURCES if k in zd]
    if len(sources) != 1:
        raise ScenarioError(f"give exactly one of {', '.join(_ZONE_SOURCES)}"
                            + (f" (got {', '.join(sources)})" if sources else ""), where="zones")
    src = sources[0]
    for key, allowed in (("default", ("geojson", "ed269", "ed318")), ("at", ("ed269", "ed318")),
                         ("utc_epoch", ("ed269", "ed318"))):
        if key in zd and src not in allowed:
            raise ScenarioError(f"applies only to {' / '.join(allowed)} zones, not {src}", where=f"zones.{key}")
    if src == "rows":
        if not isinstance(zd["rows"], list):
            raise ScenarioError("must be a list of strings", where="zones.rows")
        return zones_from_rows(zd["rows"], grid.nx, grid.ny)
    if src == "image":
        return zones_from_image(base_dir / str(zd["image"]), grid.nx, grid.ny)
    default = ZONE_NAMES.get(str(zd.get("default", "G")).lower())
    if default is None:
        raise ScenarioError("must be G, Y or R", where="zones.default")
    if src == "geojson":
        return zones_from_geojson(base_dir / str(zd["geojson"]), grid, default=default)
    if "at" in zd and "utc_epoch" in zd:
        raise ScenarioError("give at (one instant) or utc_epoch (schedules on the plan clock), not both",
                            where="zones")
    at, epoch = (utc_instant(zd[k], "zones", k) if k in zd else None for k in ("at", "utc_epoch"))
    reader = zones_from_ed269 if src == "ed269" else zones_from_ed318
    return reader(base_dir / str(zd[src]), grid, alt_m=alt_m, default=default, at=at, utc_epoch=epoch)


def parse_scenario(doc: dict[str, Any], *, base_dir: Path | None = None, name: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from a parsed TOML/JSON document; raises :class:`ScenarioError`."""
    _table(doc, "scenario", _TOP, {"grid", "zones", "capacity"})
    gd = _table(doc["grid"], "grid", _GRID, {"nx", "ny", "n_steps"})
    origin = gd.get("origin", [Grid.origin_lat_deg, Grid.origin_lon_deg, Grid.origin_alt_m])
    if not (isinstance(origin, list) and len(origin) in (2, 3)):
        raise ScenarioError("must be [lat, lon] or [lat, lon, alt]", where="grid.origin")
    origin = [_num(v, "grid.origin") for v in origin] + [0.0] * (3 - len(origin))
    try:
        grid = Grid(nx=_int(gd["nx"], "grid.nx", 1), ny=_int(gd["ny"], "grid.ny", 1),
                    n_steps=_int(gd["n_steps"], "grid.n_steps", 1),
                    cell_m=_num(gd.get("cell_m", 10.0), "grid.cell_m"), dt_s=_num(gd.get("dt_s", 1.0), "grid.dt_s"),
                    epoch_s=_num(gd.get("epoch_s", 0.0), "grid.epoch_s"),
                    origin_lat_deg=origin[0], origin_lon_deg=origin[1], origin_alt_m=origin[2])
    except MissionError as exc:
        raise ScenarioError(str(exc), where="grid") from exc

    zd = _table(doc["zones"], "zones", _ZONES)
    alt_m = _num(gd.get("alt_m", 30.0), "grid.alt_m")
    zones2 = _base_zones(zd, grid, alt_m, base_dir or Path.cwd())
    zones = np.array(np.broadcast_to(zones2, grid.shape))  # a writable copy: changes apply on top
    for n, ch in enumerate(zd.get("changes", [])):
        where = f"zones.changes[{n}]"
        ch = _table(ch, where, _CHANGE, _CHANGE)
        steps = ch["steps"]
        if not (isinstance(steps, list) and len(steps) == 2):
            raise ScenarioError("steps must be [first, end)", where=where)
        k0, k1 = _int(steps[0], where, 0), _int(steps[1], where, 0)
        if not k0 < k1 <= grid.n_steps:
            raise ScenarioError(f"steps [{k0}, {k1}) must be a non-empty range within [0, {grid.n_steps}]", where=where)
        code = ZONE_NAMES.get(str(ch["zone"]).lower())
        if code is None:
            raise ScenarioError(f"zone must be G, Y or R, got {ch['zone']!r}", where=where)
        cells = ch["cells"]
        if not (isinstance(cells, list) and len(cells) == 2):
            raise ScenarioError("cells must be [[i0, j0], [i1, j1]]", where=where)
        (i0, j0), (i1, j1) = _cell(cells[0], where), _cell(cells[1], where)
        if not (0 <= i0 <= i1 < grid.nx and 0 <= j0 <= j1 < grid.ny):
            raise ScenarioError(f"rectangle {cells} is not inside the {grid.nx}×{grid.ny} grid", where=where)
        zones[k0:k1, i0:i1 + 1, j0:j1 + 1] = code

    cd = _table(doc["capacity"], "capacity", _CAP, _CAP)
    q_max = _int(cd["q_max"], "capacity.q_max", 0)
    rho_doc = cd["rho"]
    rho: int | NDArray[np.int64]
    if isinstance(rho_doc, list):
        arr = np.asarray(rho_doc)
        if arr.shape != (grid.ny, grid.nx) or not np.issubdtype(arr.dtype, np.integer):
            raise ScenarioError(f"must be an integer or {grid.ny} rows of {grid.nx} integers, got shape {arr.shape}",
                                where="capacity.rho")
        rho = np.ascontiguousarray(arr[::-1, :].T.astype(np.int64))
        bad = (rho < 0) | (rho > q_max)
    else:
        rho = _int(rho_doc, "capacity.rho", 0)
        bad = np.array(rho > q_max)
    if np.any(bad):
        raise ScenarioError(f"ρ must lie in [0, q_max = {q_max}]", where="capacity.rho")

    cost = _params(CostParams, doc.get("params"), "params")
    planner = _params(PlannerParams, doc.get("planner"), "planner")
    vdoc = doc.get("vehicle")
    vehicle = VehicleLimits() if vdoc is None else _vehicle(_table(vdoc, "vehicle", _VEHICLE))
    ops = []
    seen: set[str] = set()
    for n, od in enumerate(doc.get("operations", [])):
        where = f"operations[{n}]"
        od = _table(od, where, _OP, {"t0", "start", "goal"})
        op_id = str(od.get("id", f"op{n}"))
        if op_id in seen:
            raise ScenarioError(f"duplicate operation id {op_id!r}", where=where)
        seen.add(op_id)
        ops.append(Operation(op_id, _int(od["t0"], f"{where}.t0", 0), _cell(od["start"], f"{where}.start"),
                             _cell(od["goal"], f"{where}.goal")))
    random = None
    if "random" in doc:
        rd = _table(doc["random"], "random", _RANDOM, {"n"})
        random = RandomOperations(n=_int(rd["n"], "random.n", 0), seed=_int(rd.get("seed", 0), "random.seed", 0),
                                  t0_max=_int(rd.get("t0_max", 50), "random.t0_max", 0))
    if not ops and random is None:
        raise ScenarioError("has no operations: give [[operations]] or [random]", where="scenario")
    return Scenario(name=str(doc.get("name", name)), description=str(doc.get("description", "")), grid=grid,
                    zones=zones, rho=rho, q_max=q_max, cost=cost, planner=planner, vehicle=vehicle,
                    explicit_operations=tuple(ops), random=random, alt_m=alt_m)


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    root = resources.files("mission") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path, *, seed: int | None = None) -> Scenario:
    """Load a shipped scenario by name (``fig1``, ``fig2``, …) or a ``.toml``/``.json`` file."""
    text: str
    path = Path(name_or_path)
    if path.suffix.lower() in (".toml", ".json") or path.exists():
        where = str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f"cannot read scenario: {exc.strerror or exc}", where=where) from exc
        base = path.parent
        fmt = "json" if path.suffix.lower() == ".json" else "toml"
    else:
        names = builtin_scenarios()
        if str(name_or_path) not in names:
            raise ScenarioError(f"no such file, and not a shipped scenario ({', '.join(names)})",
                                where=str(name_or_path))
        res = resources.files("mission") / "scenarios" / f"{name_or_path}.toml"
        text = res.read_text()
        where = f"{name_or_path}.toml"
        base = Path(str(res)).parent
        fmt = "toml"
    try:
        doc = json.loads(text) if fmt == "json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"not valid {fmt.upper()}: {exc}", where=where) from exc
    try:
        sc = parse_scenario(doc, base_dir=base, name=path.stem)
    except ScenarioError as exc:
        raise ScenarioError(str(exc), where=where) from exc
    return sc if seed is None else sc.with_seed(seed)
