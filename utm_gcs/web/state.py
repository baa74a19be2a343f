"""What the live page shows, as JSON-ready dicts, with no network I/O of its own (the server in
:mod:`utm_gcs.web.server` sends them).

Two sources give the same shapes, so one page draws both:

- :class:`LiveSource` reads a flight while it runs: the scenario, the :class:`~utm_gcs.live.FleetProgress`
  the terminal view reads (the executor's reports, the ANSP replica's airspace, the plans and the
  event log), nothing else. It only reads: nothing here can reach a vehicle.
- :class:`ReplaySource` reads a finished run's ``replay.json`` (written by :func:`write_replay` beside
  the report) and rebuilds the airspace from the scenario and the accepted plans.

The page gets :meth:`~Source.scene` once (grid, zones, time axis), then over the WebSocket one
:meth:`~Source.full` message and, live, a :meth:`~Source.frame` at most five times a second with
what changed: new track points (plan time, lat, lon), ζ − t samples, each vehicle's state, new
events, totals. κ(t, x) of one step comes on request (:meth:`~Source.kappa`): *planned* demand (the
airspace's d, every accepted plan) or *flown* demand (the cell each vehicle occupied at that step,
by the conformance rule of :func:`mission.conformance.flown_cells`); ``auto`` takes flown behind the
flight clock and planned ahead of it.
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.airspace import Airspace, Zone, congestion
from mission.conformance import STEP_TOLERANCE_S, flown_cells
from mission.errors import MissionError
from mission.scenario import Scenario, load_scenario

__all__ = ["AnspSource", "LiveSource", "ReplaySource", "TRACK_MIN_DT_S", "write_replay"]

TRACK_MIN_DT_S = 0.5   # plan seconds between two track points sent to the page (the newest is always sent)
REPLAY_FORMAT = "utm-gcs-replay/1"


def _r(x: float, nd: int = 7) -> float:
    return round(float(x), nd)


@dataclass
class _OpView:
    """One operation as the page sees it: the rows of its track and ζ already sent."""

    sent_track: int = 0          # rows of the report's track looked at so far
    sent_zeta: int = 0
    last_t: float = -math.inf    # plan time of the last track point sent
    track: list[list[float]] = field(default_factory=list)  # [t, lat, lon] as sent
    zeta: list[list[float]] = field(default_factory=list)   # [t, ζ − t] as sent


class _Base:
    """What both sources share: the scene, κ of a step."""

    mode = "live"

    def __init__(self, scenario: Scenario, airspace: Airspace | None) -> None:
        self.sc = scenario
        self.grid = scenario.grid
        self._airspace = airspace
        self._flown: dict[tuple[str, int], tuple[int, int]] = {}  # (op, step) -> the cell it was in

    # -- overridden ------------------------------------------------------------------------
    def airspace(self) -> Airspace | None:
        return self._airspace

    def plans(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def tracks_enu(self) -> dict[str, Any]:
        """Rows (plan t, east, north) in time order per flown operation (an (n, 3) array or a list)."""
        raise NotImplementedError

    def now_s(self) -> float | None:
        raise NotImplementedError

    # -- the scene -------------------------------------------------------------------------
    def scene(self) -> dict[str, Any]:
        from utm_gcs.report import zones_geojson

        g = self.grid
        sw, se, ne, nw = g.bounds_geodetic().tolist()
        return {"mode": self.mode, "scenario": self.sc.name, "nx": g.nx, "ny": g.ny, "n_steps": g.n_steps,
                "dt_s": g.dt_s, "epoch_s": g.epoch_s, "cell_m": g.cell_m,
                "bounds": [[min(sw[0], se[0]), min(sw[1], nw[1])], [max(ne[0], nw[0]), max(ne[1], se[1])]],
                "zones": zones_geojson(self.sc)}

    def plan_lines(self) -> list[dict[str, Any]]:
        g = self.grid
        out = []
        for op_id, cells in self.plans().items():
            lla = g.enu_to_geodetic(np.column_stack([g.cell_center_enu(cells[:, 1:]), np.zeros(len(cells))]))
            out.append({"id": op_id, "steps": cells[:, 0].astype(int).tolist(),
                        "latlon": np.round(lla[:, :2], 7).tolist()})
        return out

    # -- κ(t, x) ---------------------------------------------------------------------------
    def kappa(self, step: int, demand: str = "auto") -> dict[str, Any]:
        """κ at ``step`` of the cells with demand, ``[i, j, κ]`` each (an empty cell's κ, tanh(ε1/q),
        says only its capacity, which the zone layer shows), and the largest κ of a free cell."""
        a = self.airspace()
        g = self.grid
        if demand not in ("auto", "planned", "flown"):
            raise ValueError(f"demand must be auto, planned or flown, got {demand!r}")
        if not 0 <= step < g.n_steps:
            raise ValueError(f"step must be in 0..{g.n_steps - 1}, got {step}")
        if a is None:
            return {"step": step, "demand": "none", "t_s": float(g.step_time_s(step)), "max": None, "cells": []}
        now = self.now_s()
        if demand == "auto":
            demand = "flown" if now is not None and g.step_time_s(step) < now else "planned"
        d = a.d[step] if demand == "planned" else self._flown_demand(step)
        k = congestion(d, a.q[step], a.eps1, a.eps2)
        free = a.zones[step] != Zone.RED
        ii, jj = np.nonzero((d > 0) & free)
        return {"step": step, "demand": demand, "t_s": float(g.step_time_s(step)),
                "max": round(float(k[free].max()), 3) if free.any() else 0.0,
                "cells": [[int(i), int(j), round(float(k[i, j]), 3)] for i, j in zip(ii, jj)]}

    def _flown_demand(self, step: int) -> np.ndarray:
        d = np.zeros((self.grid.nx, self.grid.ny), dtype=np.int64)
        plans = self.plans()
        for op_id, tr in self.tracks_enu().items():
            cells = plans.get(op_id)
            if cells is None or not len(tr) or step not in cells[:, 0]:
                continue
            cell = self._flown.get((op_id, step))
            if cell is None:
                # the rule's sample (the first at or after the step's time) and what follows it: the
                # same answer as the whole track, without reading it all on every request
                at = bisect.bisect_left(tr, self.grid.step_time_s(step) - STEP_TOLERANCE_S, key=lambda row: row[0])
                found = flown_cells(np.asarray(tr[at:at + 1], dtype=np.float64).reshape(-1, 3), self.grid,
                                    [step]).tolist()
                if not found:
                    continue  # not flown yet (or outside the grid)
                cell = self._flown[(op_id, step)] = (found[0][1], found[0][2])  # a track only grows: final
            d[cell] += 1
        return d

    def _latlon(self, rows: Any) -> list[list[float]]:
        """(t, east, north) rows as [t, lat, lon], in one conversion."""
        if not len(rows):
            return []
        arr = np.asarray(rows, dtype=np.float64)
        lla = self.grid.enu_to_geodetic(np.column_stack([arr[:, 1:3], np.zeros(len(arr))]))
        return np.column_stack([np.round(arr[:, 0], 2), np.round(lla[:, :2], 7)]).tolist()


class LiveSource(_Base):
    """A flight in progress, read from the :class:`~utm_gcs.live.FleetProgress` of ``demo`` or ``fly``."""

    def __init__(self, scenario: Scenario, progress: Any) -> None:
        super().__init__(scenario, None)
        self.p = progress
        self._ops: dict[str, _OpView] = {}
        self._events_sent = 0
        self._plans_sent = 0

    def airspace(self) -> Airspace | None:
        return self.p.airspace

    def plans(self) -> dict[str, np.ndarray]:
        return dict(self.p.plans)

    def _reports(self) -> list[Any]:
        return list(self.p.executor.reports) if self.p.executor is not None else []

    def tracks_enu(self) -> dict[str, Any]:
        """Each report's own track list (read, not copied: a κ request reads one row of it)."""
        return {r.op_id: r.track for r in self._reports()}

    def now_s(self) -> float | None:
        return self.p.plan_time()

    def _new_rows(self, r: Any) -> tuple[list[tuple[float, float, float]], list[list[float]]]:
        """The track rows and ζ − t samples of report ``r`` not sent yet, thinned to one per
        TRACK_MIN_DT_S of plan time (the newest track row always: it is where the vehicle is)."""
        v = self._ops.setdefault(r.op_id, _OpView())
        rows = r.track[v.sent_track:]
        v.sent_track += len(rows)
        keep = []
        last = len(rows) - 1
        for n, row in enumerate(rows):
            if row[0] - v.last_t >= TRACK_MIN_DT_S or n == last:
                keep.append(row)
                v.last_t = row[0]
        zrows = r.zeta[v.sent_zeta:]
        v.sent_zeta += len(zrows)
        zeta = []
        for t, z in zrows:
            if not v.zeta or t - v.zeta[-1][0] >= TRACK_MIN_DT_S:
                zeta.append([_r(t, 2), _r(z - t, 2)])
                v.zeta.append(zeta[-1])
        return keep, zeta

    def _vehicle(self, r: Any) -> dict[str, Any]:
        lag = r.zeta[-1][1] - r.zeta[-1][0] if r.zeta else None
        heading = None
        if len(r.track) >= 2:
            (_, e0, n0), (_, e1, n1) = r.track[-2], r.track[-1]
            if math.hypot(e1 - e0, n1 - n0) > 1e-3:
                heading = round(math.degrees(math.atan2(e1 - e0, n1 - n0)) % 360.0, 1)
        return {"id": r.op_id, "sysid": r.system_id, "state": r.status, "zeta_t": None if lag is None else _r(lag, 2),
                "steps_in_cell": r.steps_in_cell, "steps": r.steps_total, "reason": r.reason, "heading": heading}

    def _header(self) -> dict[str, Any]:
        t = self.p.plan_time()
        k = self.p.max_kappa_now()
        return {"phase": self.p.phase, "total": self.p.total, "planned": self.p.planned, "rejected": self.p.rejected,
                **self.p.counts(), "t_s": None if t is None else _r(t, 2), "max_kappa": None if k is None else _r(k, 3)}

    def frame(self) -> dict[str, Any]:
        """What changed since the last frame (every connected page gets the same one)."""
        reports = self._reports()
        new = [self._new_rows(r) for r in reports]
        points = self._latlon([row for rows, _ in new for row in rows])  # one conversion for the fleet
        tracks, zetas, at = {}, {}, 0
        for r, (rows, ze) in zip(reports, new):
            if rows:
                tracks[r.op_id] = points[at:at + len(rows)]
                self._ops[r.op_id].track.extend(tracks[r.op_id])
                at += len(rows)
            if ze:
                zetas[r.op_id] = ze
        vehicles = [self._vehicle(r) for r in reports]
        events = self.p.events[self._events_sent:]
        self._events_sent += len(events)
        msg: dict[str, Any] = {"type": "frame", "totals": self._header(), "vehicles": vehicles, "tracks": tracks,
                               "zeta": zetas, "events": list(events)}
        if len(self.p.plans) != self._plans_sent:
            self._plans_sent = len(self.p.plans)
            msg["plans"] = self.plan_lines()
        return msg

    def full(self) -> dict[str, Any]:
        """Everything sent in frames so far (call :meth:`frame` first and send it to the others)."""
        return {"type": "full", "totals": self._header(),
                "vehicles": [self._vehicle(r) for r in self._reports()],
                "tracks": {k: v.track for k, v in self._ops.items()},
                "zeta": {k: v.zeta for k, v in self._ops.items()},
                "events": list(self.p.events[:self._events_sent]), "plans": self.plan_lines()}


# -- the ANSP alone ------------------------------------------------------------------------------
@dataclass
class _EmptyLedger:
    seq: int = 0
    ops: dict[str, Any] = field(default_factory=dict)
    released: dict[str, int] = field(default_factory=dict)


_NO_LEDGER = _EmptyLedger()


class AnspSource(_Base):
    """``utm-gcs ansp --web``: the airspace the ANSP keeps (its ledger), no vehicles: the active
    reservations as plans, κ of the planned demand, reservations and releases as events.

    ``ledger()`` gives the ANSP's current ledger (None before it has one; a standby that takes
    the lease rebuilds its service, so the page asks each time)."""

    def __init__(self, scenario: Scenario, ledger: Any, plan_clock: Any = None) -> None:
        super().__init__(scenario, None)
        self._ledger = ledger
        self.plan_clock = plan_clock
        self._known: set[str] = set()
        self._released: set[str] = set()
        self._events: list[dict[str, Any]] = []
        self._plans_sent = -1

    @property
    def ledger(self) -> Any:
        got = self._ledger()
        return got if got is not None else _NO_LEDGER

    def airspace(self) -> Airspace | None:
        return getattr(self.ledger, "airspace", None)

    def plans(self) -> dict[str, np.ndarray]:
        return {op: np.asarray(rec.cells) for op, rec in self.ledger.ops.items()}

    def tracks_enu(self) -> dict[str, np.ndarray]:
        return {}

    def now_s(self) -> float | None:
        return None if self.plan_clock is None else float(self.plan_clock())

    def _totals(self, led: Any) -> dict[str, Any]:
        t = self.now_s()
        return {"phase": f"ANSP at seq {led.seq}", "total": len(led.ops) + len(led.released),
                "planned": len(led.ops), "rejected": 0, "airborne": 0, "completed": 0,
                "aborted": 0, "released": len(led.released), "t_s": None if t is None else _r(t, 2),
                "max_kappa": None}

    def frame(self) -> dict[str, Any]:
        new: list[dict[str, Any]] = []
        led = self.ledger
        msg: dict[str, Any] = {"type": "frame", "totals": self._totals(led), "vehicles": [], "tracks": {},
                               "zeta": {}, "events": new}
        if led.seq != self._plans_sent:  # nothing is accepted or released without a new seq
            self._plans_sent = led.seq
            for op in led.ops.keys() - self._known:
                new.append({"kind": "accepted", "op": op, "t_s": None, "reason": f"seq {led.ops[op].seq}"})
            for op in led.released.keys() - self._released:
                new.append({"kind": "released", "op": op, "t_s": None, "reason": f"seq {led.released[op]}"})
            self._known |= led.ops.keys()
            self._released |= led.released.keys()
            self._events.extend(new)
            msg["plans"] = self.plan_lines()
        return msg

    def full(self) -> dict[str, Any]:
        return {"type": "full", "totals": self._totals(self.ledger), "vehicles": [], "tracks": {}, "zeta": {},
                "events": list(self._events), "plans": self.plan_lines()}


# -- replay ---------------------------------------------------------------------------------------
def write_replay(out_dir: Path, scenario_ref: str, seed: int | None, scenario: Scenario, ops: list[Any],
                 events: list[dict[str, Any]]) -> Path:
    """``replay.json``: what ``utm-gcs replay`` shows of a finished run (every operation's plan, track
    (plan t, east, north), ζ samples, outcome, and the event log)."""
    doc = {"format": REPLAY_FORMAT, "scenario": scenario_ref, "seed": seed, "grid": scenario.to_dict()["grid"],
           "events": events,
           "operations": [{"id": o.op_id, "system_id": o.system_id, "status": o.status, "reason": o.reason,
                           "steps": o.steps_total, "steps_in_cell": o.steps_in_cell,
                           "cells": None if o.cells is None else np.asarray(o.cells).tolist(),
                           "track": np.round(np.asarray(o.track, dtype=float).reshape(-1, 3), 3).tolist(),
                           "zeta": np.round(np.asarray(o.zeta, dtype=float).reshape(-1, 2), 3).tolist()}
                          for o in ops]}
    path = Path(out_dir) / "replay.json"
    path.write_text(json.dumps(doc))
    return path


class ReplaySource(_Base):
    """A finished run's ``replay.json`` (folder ``out_dir``): the whole flight at once; the page plays it."""

    mode = "replay"

    def __init__(self, out_dir: Path) -> None:
        path = Path(out_dir) / "replay.json"
        try:
            doc = json.loads(path.read_text())
            if doc.get("format") != REPLAY_FORMAT:
                raise KeyError("format")
            sc = load_scenario(doc["scenario"], seed=doc.get("seed"))
            ops = doc["operations"]
        except FileNotFoundError:
            raise MissionError(f"{out_dir}: no replay.json (the output folder of a finished utm-gcs demo has one)") \
                from None
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise MissionError(f"{path}: not a replay.json written by utm-gcs demo ({exc})") from None
        super().__init__(sc, sc.airspace())
        self.doc = doc
        self._plans = {o["id"]: np.asarray(o["cells"], dtype=np.int64) for o in ops if o["cells"]}
        for cells in self._plans.values():
            self._airspace.add_plan(cells)  # type: ignore[union-attr]
        self._tracks = {o["id"]: np.asarray(o["track"], dtype=np.float64).reshape(-1, 3) for o in ops}
        ends = [float(t[-1, 0]) for t in self._tracks.values() if len(t)]
        self._end_s = max(ends) if ends else None

    def plans(self) -> dict[str, np.ndarray]:
        return self._plans

    def tracks_enu(self) -> dict[str, np.ndarray]:
        return self._tracks

    def now_s(self) -> float | None:
        return self._end_s

    def full(self) -> dict[str, Any]:
        tracks, zeta, vehicles = {}, {}, []
        for o in self.doc["operations"]:
            tr = self._tracks[o["id"]]
            if len(tr):
                tracks[o["id"]] = self._latlon(tr)
            zeta[o["id"]] = [[_r(t, 2), _r(z - t, 2)] for t, z in o["zeta"]]
            vehicles.append({"id": o["id"], "sysid": o["system_id"], "state": o["status"], "zeta_t": None,
                             "steps_in_cell": o["steps_in_cell"], "steps": o["steps"], "reason": o["reason"],
                             "heading": None})
        statuses = [o["status"] for o in self.doc["operations"]]
        totals = {"phase": "replay", "total": len(statuses), "planned": len(self._plans),
                  "rejected": statuses.count("rejected"), "airborne": 0, "completed": statuses.count("completed"),
                  "aborted": statuses.count("aborted"), "t_s": self._end_s, "max_kappa": None}
        return {"type": "full", "totals": totals, "vehicles": vehicles, "tracks": tracks, "zeta": zeta,
                "events": self.doc["events"], "plans": self.plan_lines()}

    def frame(self) -> dict[str, Any] | None:
        return None  # nothing changes: the page plays the run itself
