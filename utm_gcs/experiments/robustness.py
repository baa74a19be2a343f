"""Closed-loop robustness experiment: the fig2 plans flown with and without time-critical control.

``run_robustness(seeds=K, out_dir=DIR)`` plans a scenario (fig2 by default) with the sequential
exact planner, turns every plan into a trajectory (:mod:`mission.trajectory`), and flies the fleet
in the kinematic model (:mod:`mission.fleet_model`) with control noise ω ~ N(0, 0.1) per channel
and a steady wind, in four *arms*:

``open-auto``
    Open-loop timing as ArduPilot AUTO flies a mission without a ground-station outer loop: the
    vehicle keeps its own mission clock, which waits when the vehicle falls behind and never runs
    faster than planned (AC_WPNav's time scaler, :func:`mission.fleet_model.ardupilot_clock_rate`);
    nothing monitors or aborts.
``open-clock``
    Open-loop timing with setpoints streamed on the plan clock: the reference is ``p(t)``
    whatever the vehicle does (GUIDED without feedback on the timing).
``tc-paper``
    The time-critical controller exactly as (10) is printed, with Table I gains (a = 0, b = 1,
    δ_v = 0.1) and no schedule term (c = 0), the abort rule (9) with θ, and the path-dependent rate
    cap from the vehicle's limits.
``tc-a0``
    The same with our schedule gain c > 0 (the plan clock as a virtual-leader neighbour).
``tc-a``
    The same with the consensus term on (a > 0) over the neighbour sets N_i.

each under three *delays*: ``none``, ``delay`` (one vehicle held ``delay_s``) and ``long``
(``long_delay_s``, beyond θ). The held vehicle is drawn per seed among operations that have
neighbours. Metrics per run:

- conformance: the fraction of reserved (step, cell) pairs where the vehicle was in that cell at
  that step (pairs after an abort are released and not counted);
- flown congestion: demand recomputed from where the airborne vehicles actually were at each
  step (a vehicle is airborne from t_i^0 until the later of its planned end and its arrival, i.e.
  finishing its virtual time inside its last cell, or until it aborts), scored with the congestion
  metrics against the planned demand;
- max |ζ − t| (fleet, the delayed vehicle, its neighbours), aborts, and seconds spent in red cells.

Orchestration only: it reads the wall clock for progress messages and draws figures, so it lives
here and not in the pure ``mission`` package.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.airspace import demand
from mission.conformance import flown_cells
from mission.errors import InfeasibleTrajectory
from mission.fleet_model import FleetParams, FleetState, KinematicFleet, ardupilot_clock_rate
from mission.grid import Grid
from mission.metrics import congestion_metrics
from mission.planners import Plan, plan_sequence
from mission.scenario import Scenario, load_scenario
from mission.timecritical import ControllerParams, OpStatus, TimeCriticalController, neighbour_matrix
from mission.trajectory import DesignLimits, Trajectory, TrajectoryBundle, build_trajectory
from mission.vehicle import DESIGN_FRACTION, VehicleLimits

__all__ = ["ARMS", "DELAYS", "RobustnessConfig", "run_robustness", "simulate"]

ARMS = ("open-auto", "open-clock", "tc-paper", "tc-a0", "tc-a")
DELAYS = ("none", "delay", "long")


@dataclass(frozen=True)
class RobustnessConfig:
    """Everything the experiment depends on besides the seeds (all recorded in summary.json).

    ``scenario`` and ``planner`` name what is planned; ``vehicle``, ``speed_fraction`` and
    ``accel_fraction`` give the design limits (8); ``control_dt_s`` is the command interval; ``a``,
    ``b``, ``delta_v``, ``c``, ``theta_s`` and ``rate_max`` the controller; ``r_cells`` and
    ``m_steps`` the neighbour sets; ``delay_s`` and ``long_delay_s`` the two holds; ``wind_m_s``
    and ``noise_var`` the disturbances; ``max_ops`` keeps only the first operations (None = all);
    ``tail_s`` is how long the simulation may run past the last planned step.

    The vehicle is an ArduCopter with a waypoint speed of 10 m/s and an acceleration of 5 m/s² (the top of its
    range): the fig2 plans move up to 2 cells (20 m) per 5 s step straight from a hover, which needs
    a peak acceleration of about 3.75 m/s² through the cell centres; with the default 2.5 m/s² no
    fig2 plan is flyable (see README).
    """

    scenario: str = "fig2"
    planner: str = "exact"
    vehicle: VehicleLimits = field(default_factory=lambda: VehicleLimits(speed_m_s=10.0, accel_m_s2=5.0))
    speed_fraction: float = DESIGN_FRACTION
    accel_fraction: float = 0.8
    control_dt_s: float = 0.5
    a: float = 0.1
    b: float = 1.0
    delta_v: float = 0.1
    c: float = 0.25
    theta_s: float = 15.0
    rate_max: float = 2.0
    r_cells: int = 2
    m_steps: int = 2
    delay_s: float = 10.0
    long_delay_s: float = 30.0
    wind_m_s: float = 3.0
    noise_var: float = 0.1
    max_ops: int | None = None
    tail_s: float = 120.0

    def __post_init__(self) -> None:
        if self.planner not in ("exact", "greedy"):
            raise ValueError(f"planner must be 'exact' or 'greedy', got {self.planner!r}")
        for name in ("control_dt_s", "theta_s", "delay_s", "long_delay_s", "tail_s"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be positive and finite, got {getattr(self, name)!r}")
        if self.max_ops is not None and self.max_ops < 1:
            raise ValueError(f"max_ops must be None or at least 1, got {self.max_ops!r}")
        self.design()  # the fractions are checked there
        self.params("tc-a")  # and the gains there

    def design(self) -> DesignLimits:
        return DesignLimits.from_vehicle(self.vehicle, speed_fraction=self.speed_fraction,
                                         accel_fraction=self.accel_fraction)

    def params(self, arm: str) -> ControllerParams | None:
        """Controller parameters of an arm (``None`` for the two open-loop arms)."""
        if arm in ("open-clock", "open-auto"):
            return None
        if arm not in ("tc-paper", "tc-a0", "tc-a"):
            raise ValueError(f"unknown arm {arm!r}; choose from {ARMS}")
        return ControllerParams.for_vehicle(
            self.vehicle, a=self.a if arm == "tc-a" else 0.0, b=self.b, delta_v=self.delta_v,
            c=0.0 if arm == "tc-paper" else self.c, theta_s=self.theta_s, rate_max=self.rate_max,
        )

    def delay_of(self, level: str) -> float:
        """Seconds of hold for a delay ``level`` of :data:`DELAYS`."""
        return {"none": 0.0, "delay": self.delay_s, "long": self.long_delay_s}[level]


@dataclass(frozen=True, eq=False)
class Setup:
    """The planned fleet: what every run flies."""

    scenario: Scenario
    grid: Grid
    plans: list[NDArray[np.int64]]
    op_ids: list[str]
    bundle: TrajectoryBundle
    adjacency: NDArray[np.bool_]
    red: NDArray[np.bool_]
    q: NDArray[np.integer]
    zones: NDArray[np.integer]
    unflyable: dict[str, str]
    unplanned: dict[str, str]


def prepare(cfg: RobustnessConfig, scenario: Scenario | None = None) -> Setup:
    """Plan the scenario and build the trajectories (operations that cannot be flown are reported)."""
    sc = scenario if scenario is not None else load_scenario(cfg.scenario)
    cm = sc.costmap()
    ops = sc.operations if cfg.max_ops is None else sc.operations[: cfg.max_ops]
    results = plan_sequence(cm, ops, planner=cfg.planner, pp=sc.planner)
    airspace = sc.airspace()
    red = airspace.red
    design = cfg.design()
    trajs: list[Trajectory] = []
    plans, ids, unflyable, unplanned = [], [], {}, {}
    for res in results:
        if not isinstance(res, Plan):
            unplanned[res.op_id] = res.reason
            continue
        try:
            trajs.append(build_trajectory(res.cells, sc.grid, red, limits=design))
        except InfeasibleTrajectory as exc:
            unflyable[res.op_id] = str(exc)
            continue
        plans.append(res.cells)
        ids.append(res.op_id)
    if not trajs:
        raise InfeasibleTrajectory("no operation of the scenario can be flown", segment=0, step=0, cause="none")
    adjacency = neighbour_matrix(plans, r_cells=cfg.r_cells, m_steps=cfg.m_steps)
    return Setup(sc, sc.grid, plans, ids, TrajectoryBundle(trajs), adjacency, red, airspace.q, airspace.zones,
                 unflyable, unplanned)


def pick_delay(setup: Setup, seed: int) -> tuple[int, float]:
    """The held operation (one with neighbours, long enough) and when its hold starts, per seed."""
    rng = np.random.default_rng([seed, 7])
    dur = setup.bundle.end_s - setup.bundle.start_s
    has_nb = setup.adjacency.any(axis=1)
    candidates = np.flatnonzero(has_nb & (dur >= 6 * setup.grid.dt_s))
    if candidates.size == 0:
        candidates = np.flatnonzero(dur == dur.max())
    op = int(rng.choice(candidates))
    return op, float(setup.bundle.start_s[op] + 0.25 * dur[op])


def simulate(setup: Setup, cfg: RobustnessConfig, *, arm: str, delay: str, seed: int,
             record: bool = False) -> dict[str, Any]:
    """Fly one run and return its metrics (and, with ``record``, the ζ − t curves).

    ``setup`` is the planned fleet from :func:`prepare`, ``cfg`` the configuration, ``arm`` one of
    :data:`ARMS`, ``delay`` one of :data:`DELAYS` and ``seed`` seeds the noise, the wind direction and
    the choice of the held vehicle.
    """
    grid, bundle = setup.grid, setup.bundle
    n = len(bundle)
    dt = cfg.control_dt_s
    per_step = int(round(grid.dt_s / dt))
    if abs(per_step * dt - grid.dt_s) > 1e-9:
        raise ValueError(f"control_dt_s = {dt} must divide the grid step dt_s = {grid.dt_s}")
    params = cfg.params(arm)
    ctl = TimeCriticalController(bundle, setup.adjacency, params) if params is not None else None
    state = ctl.initial_state() if ctl is not None else None
    own = bundle.start_s.copy()  # the vehicles' own mission clocks (open-auto), updated in place
    rng = np.random.default_rng(seed)
    fleet = KinematicFleet(FleetParams.from_vehicle(cfg.vehicle, noise_var=cfg.noise_var), rng)
    angle = np.random.default_rng([seed, 1]).uniform(0, 2 * np.pi)
    wind = cfg.wind_m_s * np.array([np.cos(angle), np.sin(angle)])
    held_op, hold_t0 = pick_delay(setup, seed)
    hold_t1 = hold_t0 + cfg.delay_of(delay)

    k0 = int(min(p[0, 0] for p in setup.plans))
    k_last = int(max(p[-1, 0] for p in setup.plans))
    t0 = float(grid.step_time_s(k0))
    n_iter = int(round((grid.step_time_s(k_last) - t0 + cfg.tail_s) / dt)) + 1
    vehicles = FleetState.at_rest(bundle.position(bundle.start_s))
    final_cell = np.array([p[-1, 1:] for p in setup.plans])

    status = np.full(n, OpStatus.PENDING, dtype=np.int8)
    arrived = np.zeros(n, dtype=bool)
    abort_t = np.full(n, np.inf)
    hold_pos = np.zeros((n, 2))
    max_lag = np.zeros(n)
    red_s = 0.0
    path = _path_samples(bundle, per_step=10, dt_s=grid.dt_s)
    max_dev = np.zeros(n)
    max_speed = 0.0
    abort_lags: list[float] = []
    flown_rows: list[tuple[int, int, int]] = []  # (step, i, j) of airborne vehicles
    at_step: dict[int, NDArray[np.float64]] = {}
    airborne_at: dict[int, NDArray[np.bool_]] = {}
    curves: list[list[float]] = []
    watch = np.concatenate([[held_op], np.flatnonzero(setup.adjacency[held_op])])
    it = 0
    for it in range(n_iter):
        t = t0 + it * dt
        y = vehicles.position_m
        # in the layer from t_i^0 until the later of its planned end and its arrival (or its abort)
        airborne = ((t >= bundle.start_s - 1e-9) & ((t <= bundle.end_s + 1e-9) | ~arrived)
                    & (status != OpStatus.ABORTED))
        if it % per_step == 0:
            k = k0 + it // per_step
            at_step[k] = y.copy()
            airborne_at[k] = airborne.copy()
            if k < grid.n_steps:
                cell = grid.enu_to_cell(y[airborne])
                inside = grid.contains_cell(cell[:, 0], cell[:, 1])
                flown_rows += [(k, int(a), int(b)) for a, b in cell[inside]]
        cell_now = grid.enu_to_cell(y)
        k_now = min(int(np.floor(grid.time_to_step(t))), grid.n_steps - 1)
        ok = grid.contains_cell(cell_now[:, 0], cell_now[:, 1])
        in_red = np.zeros(n, dtype=bool)
        in_red[ok] = setup.red[k_now, cell_now[ok, 0], cell_now[ok, 1]]
        red_s += dt * float(np.sum(in_red & airborne))
        dev = np.sqrt(np.nanmin(np.sum((path - y[:, None, :]) ** 2, axis=2), axis=1))
        max_dev = np.where(airborne, np.maximum(max_dev, dev), max_dev)
        if airborne.any():
            max_speed = max(max_speed, float(np.linalg.norm(vehicles.velocity_m_s[airborne], axis=1).max()))

        if ctl is not None:
            state, cmd = ctl.step(state, t_s=t, control_dt_s=dt, positions_m=y)
            zeta, status = cmd.zeta_s, cmd.status
            ref_p, ref_v, ref_a = cmd.position_m, cmd.velocity_m_s, cmd.accel_m_s2
            for ab in cmd.aborts:
                abort_t[ab.op] = t
                hold_pos[ab.op] = y[ab.op]
                abort_lags.append(ab.lag_s)
        else:
            zeta, status, ref_p, ref_v, ref_a = _open_loop(arm, bundle, own, t, dt, y, vehicles.velocity_m_s)
        aborted = status == OpStatus.ABORTED
        ref_p = np.where(aborted[:, None], hold_pos, ref_p)
        ref_v = np.where(aborted[:, None], 0.0, ref_v)
        ref_a = np.where(aborted[:, None], 0.0, ref_a)
        active = status == OpStatus.ACTIVE
        lag = np.where(active, t - zeta, 0.0)
        max_lag = np.maximum(max_lag, np.abs(lag))
        if record:
            curves.append([t] + [float(lag[w]) if active[w] else float("nan") for w in watch])

        held = np.zeros(n, dtype=bool)
        held[held_op] = hold_t0 <= t < hold_t1
        vehicles = fleet.step(vehicles, ref_position_m=ref_p, ref_velocity_m_s=ref_v, ref_accel_m_s2=ref_a,
                              physics_dt_s=dt, wind_m_s=wind, held=held)
        done = status == OpStatus.DONE
        cell_after = grid.enu_to_cell(vehicles.position_m)
        arrived |= done & np.all(cell_after == final_cell, axis=1)
        if np.all(arrived | aborted) and t >= grid.step_time_s(k_last):
            break

    # conformance over reserved (step, cell) pairs not released by an abort
    # (the step rule of mission.conformance, as the flight monitor and the demo report apply it, on the
    # samples taken at each step time)
    hits = total = 0
    missed: list[tuple[str, int, int]] = []  # (operation, plan row, step) where the vehicle was elsewhere
    steps_seen = np.array(sorted(at_step), dtype=np.int64)
    t_seen = grid.step_time_s(steps_seen)
    for op, plan in enumerate(setup.plans):
        keep = t_seen <= abort_t[op]
        track = np.column_stack(
            [t_seen[keep], np.array([at_step[int(k)][op] for k in steps_seen[keep]]).reshape(-1, 2)]
        )
        rows = [row for row, k in enumerate(plan[:, 0]) if int(k) in at_step and grid.step_time_s(k) <= abort_t[op]]
        flown = {int(r[0]): (int(r[1]), int(r[2])) for r in flown_cells(track, grid, plan[rows, 0])}
        for row in rows:
            k, i, j = (int(x) for x in plan[row])
            total += 1
            if flown.get(k) == (i, j):
                hits += 1
            else:
                missed.append((setup.op_ids[op], row, k))
    d_plan = demand(grid, setup.plans)
    flown = np.array(flown_rows, dtype=np.int64).reshape(-1, 3)
    d_flown = demand(grid, [flown]) if flown_rows else np.zeros_like(d_plan)
    eps = setup.scenario.cost
    m_plan = congestion_metrics(d_plan, setup.q, setup.zones, eps1=eps.eps1, eps2=eps.eps2)
    m_flown = congestion_metrics(d_flown, setup.q, setup.zones, eps1=eps.eps1, eps2=eps.eps2)
    out: dict[str, Any] = {
        "arm": arm, "delay": delay, "seed": seed, "held_op": setup.op_ids[held_op], "hold_start_s": hold_t0,
        "hold_s": cfg.delay_of(delay),
        "conformance": hits / total if total else float("nan"), "reserved_pairs": total, "missed": missed,
        "planned": m_plan.scalars(), "flown": m_flown.scalars(),
        "max_abs_lag_s": float(max_lag.max()), "delayed_max_lag_s": float(max_lag[held_op]),
        "neighbours_max_lag_s": float(max_lag[watch[1:]].max()) if watch.size > 1 else 0.0,
        "aborts": int(np.isfinite(abort_t).sum()), "abort_lags_s": abort_lags,
        "aborted_ops": [setup.op_ids[i] for i in np.flatnonzero(np.isfinite(abort_t))],
        "red_vehicle_s": red_s, "max_path_deviation_m": float(max_dev.max()),
        "delayed_path_deviation_m": float(max_dev[held_op]), "max_speed_m_s": max_speed,
        "unfinished": int(np.sum(~(arrived | np.isfinite(abort_t)))),
        "sim_s": (it + 1) * dt,
    }
    if record:
        out["curves"] = {"ops": [setup.op_ids[w] for w in watch], "t_s_and_lag": curves,
                         "planned_cumulative_per_step": m_plan.cumulative_per_step.tolist(),
                         "flown_cumulative_per_step": m_flown.cumulative_per_step.tolist()}
    return out


def _path_samples(bundle: TrajectoryBundle, *, per_step: int, dt_s: float) -> NDArray[np.float64]:
    """``(n_ops, m, 2)`` points along every trajectory (NaN-padded), to measure distance from the path."""
    spans = [np.linspace(t.start_s, t.end_s, int(np.ceil((t.end_s - t.start_s) / dt_s * per_step)) + 1)
             for t in bundle.trajectories]
    m = max(len(z) for z in spans)
    out = np.full((len(spans), m, 2), np.nan)
    for i, (traj, z) in enumerate(zip(bundle.trajectories, spans)):
        out[i, : len(z)] = traj.position(z)
    return out


def _open_loop(arm: str, bundle: TrajectoryBundle, own: NDArray[np.float64], t: float, dt: float,
               y: NDArray[np.float64], v: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """Setpoints without the outer loop: the plan clock (open-clock) or ArduPilot's own clock (open-auto)."""
    if arm == "open-clock":
        zeta = np.clip(np.full(len(bundle), t), bundle.start_s, bundle.end_s)
        rate = np.ones(len(bundle))
    else:
        zeta = own.copy()
        started = t >= bundle.start_s
        dp = bundle.velocity(zeta)
        rate = np.where(started, ardupilot_clock_rate(dp, bundle.position(zeta) - y, v), 0.0)
        own[:] = np.minimum(np.where(started, own + rate * dt, own), bundle.end_s)
    status = np.where(t < bundle.start_s, OpStatus.PENDING,
                      np.where(zeta >= bundle.end_s, OpStatus.DONE, OpStatus.ACTIVE)).astype(np.int8)
    rate = np.where(status == OpStatus.ACTIVE, rate, 0.0)
    dp, ddp = bundle.velocity(zeta), bundle.acceleration(zeta)
    return zeta, status, bundle.position(zeta), dp * rate[:, None], ddp * rate[:, None] ** 2


def _count_flyable(setup: Setup, limits: DesignLimits) -> int:
    """How many of the planned operations would have a trajectory under other design limits."""
    count = 0
    for plan in setup.plans:
        try:
            build_trajectory(plan, setup.grid, setup.red, limits=limits)
        except InfeasibleTrajectory:
            continue
        count += 1
    return count


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def summarise(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (arm, delay): means over seeds and the worst seed where it matters."""
    rows = []
    for arm in ARMS:
        for delay in DELAYS:
            rs = [r for r in runs if r["arm"] == arm and r["delay"] == delay]
            if not rs:
                continue
            rows.append({
                "arm": arm, "delay": delay, "seeds": len(rs),
                "conformance_mean": _mean([r["conformance"] for r in rs]),
                "conformance_min": float(min(r["conformance"] for r in rs)),
                "flown_cumulative_mean": _mean([r["flown"]["cumulative"] for r in rs]),
                "planned_cumulative": rs[0]["planned"]["cumulative"],
                "flown_maximum_max": float(max(r["flown"]["maximum"] for r in rs)),
                "planned_maximum": rs[0]["planned"]["maximum"],
                "flown_overload_max": int(max(r["flown"]["overload"] for r in rs)),
                "planned_overload": rs[0]["planned"]["overload"],
                "max_abs_lag_s_mean": _mean([r["max_abs_lag_s"] for r in rs]),
                "delayed_max_lag_s_mean": _mean([r["delayed_max_lag_s"] for r in rs]),
                "neighbours_max_lag_s_mean": _mean([r["neighbours_max_lag_s"] for r in rs]),
                "aborts_total": int(sum(r["aborts"] for r in rs)),
                "red_vehicle_s_mean": _mean([r["red_vehicle_s"] for r in rs]),
                "max_path_deviation_m_mean": _mean([r["max_path_deviation_m"] for r in rs]),
                "delayed_path_deviation_m_mean": _mean([r["delayed_path_deviation_m"] for r in rs]),
                "max_speed_m_s_max": float(max(r["max_speed_m_s"] for r in rs)),
                "unfinished_total": int(sum(r["unfinished"] for r in rs)),
            })
    return rows


def conformance_floor(lowest: float) -> float:
    """The y-axis floor of the conformance chart: a 0.05 step at least 0.01 below the lowest bar.

    >>> conformance_floor(0.8686), conformance_floor(0.99), conformance_floor(0.02)
    (0.85, 0.95, 0.0)
    """
    return max(0.0, round(float(np.floor((lowest - 0.01) / 0.05)) * 0.05, 2))


def _figures(out_dir: Path, rows: list[dict[str, Any]], recorded: dict[str, dict[str, Any]]) -> list[str]:
    from matplotlib.figure import Figure

    names = []
    x = np.arange(len(DELAYS))
    width = 0.8 / len(ARMS)

    def bars(metric: str, ylabel: str, fname: str, title: str, zoom_top: float | None = None,
             notes: dict[str, str] | None = None) -> None:
        """Grouped bars; with ``zoom_top`` the axis runs from a floor just below the lowest bar to it."""
        fig = Figure(figsize=(8, 4), layout="constrained")
        ax = fig.add_subplot()
        lowest = np.inf
        for a, arm in enumerate(ARMS):
            vals = [next((r[metric] for r in rows if r["arm"] == arm and r["delay"] == d), np.nan) for d in DELAYS]
            ax.bar(x + (a - (len(ARMS) - 1) / 2) * width, vals, width, label=(notes or {}).get(arm, arm))
            lowest = min(lowest, float(np.nanmin(vals))) if np.isfinite(vals).any() else lowest
        ax.set_xticks(x, DELAYS)
        ax.set_xlabel("delay of one held vehicle")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        if zoom_top is not None and np.isfinite(lowest):
            ax.set_ylim(conformance_floor(lowest), zoom_top)  # every bar shows, the differences too
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)  # beside, not on, the bars
        fig.savefig(out_dir / fname, dpi=120)
        names.append(fname)

    bars("conformance_mean", "fraction of reserved (step, cell) pairs flown", "conformance.png",
         "Conformance (mean over seeds)", zoom_top=1.0)
    bars("max_abs_lag_s_mean", "max |ζ − t| over the fleet, s", "max_lag.png", "Schedule error of virtual time",
         notes={"open-clock": "open-clock (ζ ≡ t, no bar)"})
    bars("aborts_total", "aborts (all seeds)", "aborts.png", "Aborts by rule (9)")

    fig = Figure(figsize=(9, 4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for a, arm in enumerate(ARMS):
        vals = [next((r["flown_cumulative_mean"] for r in rows if r["arm"] == arm and r["delay"] == d), np.nan)
                for d in DELAYS]
        ax1.bar(x + (a - (len(ARMS) - 1) / 2) * width, vals, width, label=arm)
    planned = rows[0]["planned_cumulative"] if rows else np.nan
    ax1.axhline(planned, color="k", ls="--", lw=1, label="planned")
    ax1.set_xticks(x, DELAYS)
    ax1.set_ylabel("cumulative congestion Σ κ(d,q) − κ(0,q)")
    ax1.set_xlabel("delay of one held vehicle")
    if rows:  # the differences are a fraction of a percent: zoom in on them
        flown_all = [planned, *(r["flown_cumulative_mean"] for r in rows)]
        ax1.set_ylim(0.99 * np.nanmin(flown_all), 1.01 * np.nanmax(flown_all))
    ax1.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, frameon=False)  # off the bars
    ax1.set_title("Flown vs planned congestion")
    for arm, rec in recorded.items():
        flown = np.asarray(rec["curves"]["flown_cumulative_per_step"])
        planned_k = np.asarray(rec["curves"]["planned_cumulative_per_step"])
        busy = np.flatnonzero((flown > 0) | (planned_k > 0))
        ks = np.arange(busy.min(), busy.max() + 1) if busy.size else np.arange(flown.size)
        ax2.plot(ks, flown[ks] - planned_k[ks], label=arm, lw=1)
    ax2.axhline(0.0, color="k", lw=0.5)
    ax2.set_xlabel("time step")
    ax2.set_ylabel("flown − planned congestion in the step")
    ax2.set_title("seed 0, delay")
    ax2.legend(fontsize=8)
    fig.savefig(out_dir / "congestion.png", dpi=120)
    names.append("congestion.png")

    fig = Figure(figsize=(13, 4), layout="constrained")
    shown = ("open-auto", "tc-paper", "tc-a0", "tc-a")
    axes = fig.subplots(1, len(shown), sharey=True)
    for ax, arm in zip(axes, shown):
        rec = recorded.get(arm)
        if rec is None:
            continue
        data = np.array(rec["curves"]["t_s_and_lag"], dtype=float)
        ops = rec["curves"]["ops"]
        for w, op in enumerate(ops):  # recorded as the lag t − ζ; drawn as ζ − t, the sign the demo uses
            ax.plot(data[:, 0], -data[:, w + 1], lw=2.0 if w == 0 else 1.0,
                    label=f"{op} (held)" if w == 0 else op)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(f"{arm}: ζ − t of the held vehicle and its neighbours")
        ax.set_xlabel("plan time t, s")
        ax.title.set_fontsize(8)
    axes[0].set_ylabel("ζ − t, s (negative: behind schedule)")
    axes[-1].legend(fontsize=7)
    fig.savefig(out_dir / "zeta_delayed.png", dpi=120)
    names.append("zeta_delayed.png")
    return names


def run_robustness(*, seeds: int, out_dir: str | Path, progress: Callable[[str, int, int], None] | None = None,
                   config: RobustnessConfig | None = None, scenario: Scenario | None = None,
                   figures: bool = True) -> dict[str, Any]:
    """Run the experiment for seeds ``0 .. seeds-1`` and write ``summary.json`` and figures to ``out_dir``.

    Parameters
    ----------
    seeds : int
        Number of seeds K (noise, wind direction and the held vehicle change with the seed).
    out_dir : path
        Created if missing.
    progress : callable, optional
        ``progress(label, done, total)`` after planning and after every run (the CLI's progress bar).
    config : RobustnessConfig, optional
    scenario : Scenario, optional
        Instead of loading ``config.scenario`` by name.
    figures : bool
        Draw the PNG figures (the summary is always written).

    Returns
    -------
    dict
        The summary (also written as JSON): config, table rows, every run's metrics.
    """
    if not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds must be a positive integer, got {seeds!r}")
    cfg = config or RobustnessConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _label, _done, _total: None)
    started = time.perf_counter()
    setup = prepare(cfg, scenario)
    total = seeds * len(ARMS) * len(DELAYS)
    say(f"planned {len(setup.plans)} flyable operations ({len(setup.unflyable)} unflyable, "
        f"{len(setup.unplanned)} unplanned) in {time.perf_counter() - started:.1f} s", 0, total)
    runs, recorded = [], {}
    for seed in range(seeds):
        for arm in ARMS:
            for delay in DELAYS:
                record = seed == 0 and delay == "delay"
                t_run = time.perf_counter()
                res = simulate(setup, cfg, arm=arm, delay=delay, seed=seed, record=record)
                if record:
                    recorded[arm] = res
                    res = {k: v for k, v in res.items() if k != "curves"}
                runs.append(res)
                say(f"seed {seed} {arm} {delay}: conformance {res['conformance']:.4f}, "
                    f"max|ζ−t| {res['max_abs_lag_s']:.2f} s, aborts {res['aborts']} "
                    f"({time.perf_counter() - t_run:.1f} s)", len(runs), total)
    rows = summarise(runs)
    cfg_dict = asdict(cfg)
    default = DesignLimits.from_vehicle(VehicleLimits(), speed_fraction=cfg.speed_fraction,
                                        accel_fraction=cfg.accel_fraction)
    summary = {
        "experiment": "robustness", "scenario": setup.scenario.name, "planner": cfg.planner, "seeds": seeds,
        "config": cfg_dict, "operations": len(setup.plans), "unflyable": setup.unflyable,
        "unplanned": setup.unplanned, "neighbour_pairs": int(setup.adjacency.sum() // 2),
        "design_limits": asdict(cfg.design()), "rows": rows, "runs": runs,
        "peak_accel_m_s2": max(t.accel_bound_m_s2 for t in setup.bundle.trajectories),
        "flyable_with_default_wpnav": _count_flyable(setup, default),
        "curves_seed0_delay": {arm: rec["curves"] for arm, rec in recorded.items()},
        "wall_s": time.perf_counter() - started,
    }
    if figures:
        summary["figures"] = _figures(out, rows, recorded)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The README table of the summary rows (ζ columns are n/a for open-clock, where ζ ≡ t)."""
    head = ("| arm | delay | conformance mean (min) | flown / planned Σκ | flown max κ (planned) "
            "| max \\|ζ−t\\| s | held / neighbours max lag s | aborts | max path deviation m | red vehicle·s "
            "| max speed m/s |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        clock = r["arm"] == "open-clock"
        lag = "n/a" if clock else f"{r['max_abs_lag_s_mean']:.2f}"
        held = "n/a" if clock else f"{r['delayed_max_lag_s_mean']:.2f} / {r['neighbours_max_lag_s_mean']:.2f}"
        lines.append(
            f"| {r['arm']} | {r['delay']} | {r['conformance_mean']:.4f} ({r['conformance_min']:.4f}) "
            f"| {r['flown_cumulative_mean']:.2f} / {r['planned_cumulative']:.2f} "
            f"| {r['flown_maximum_max']:.3f} ({r['planned_maximum']:.3f}) | {lag} | {held} | {r['aborts_total']} "
            f"| {r['max_path_deviation_m_mean']:.2f} | {r['red_vehicle_s_mean']:.1f} | {r['max_speed_m_s_max']:.1f} |"
        )
    return "\n".join(lines)
