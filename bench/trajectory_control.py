"""Throughput of the trajectory builder and the time-critical controller, printed as JSON.

1. Building the trajectories of the fig2 plans (100 operations, certified limits and red check):
   milliseconds per plan and per plan segment.
2. One controller step for the whole fig2 fleet (vectorised over operations), and one fleet-model
   step (ten inner loops): microseconds per step, and the real-time factor at a 0.5 s command
   interval (how many times faster than real time the outer loop could run for 100 vehicles).
3. The same controller step with N = 1,000 operations (the fig2 fleet tiled ten times), to show it
   scales with the fleet, not with the number of pieces.

Run: python bench/trajectory_control.py [--write-docs]  (the latter also rewrites its section of
docs/benchmarks.md)
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mission.fleet_model import FleetParams, FleetState, KinematicFleet  # noqa: E402
from mission.timecritical import TimeCriticalController  # noqa: E402
from mission.trajectory import TrajectoryBundle, build_trajectory  # noqa: E402
from utm_gcs.experiments.robustness import RobustnessConfig, prepare  # noqa: E402


def _per_call(fn, n: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def main() -> None:
    cfg = RobustnessConfig()
    setup = prepare(cfg)
    design = cfg.design()
    t = time.perf_counter()
    for plan in setup.plans:
        build_trajectory(plan, setup.grid, setup.red, limits=design)
    build_s = time.perf_counter() - t
    segments = sum(len(p) - 1 for p in setup.plans)

    def controller_step(bundle: TrajectoryBundle, adjacency: np.ndarray) -> float:
        ctl = TimeCriticalController(bundle, adjacency, cfg.params("tc-a"))
        state = ctl.initial_state()
        t_mid = float(np.median(bundle.start_s)) + 20.0
        y = bundle.position(np.clip(np.full(len(bundle), t_mid), bundle.start_s, bundle.end_s))
        state, _ = ctl.step(state, t_s=t_mid, control_dt_s=0.5, positions_m=y)  # activate
        return _per_call(lambda: ctl.step(state, t_s=t_mid + 0.5, control_dt_s=0.5, positions_m=y), 200)

    step_100 = controller_step(setup.bundle, setup.adjacency)
    big = TrajectoryBundle(list(setup.bundle.trajectories) * 10)
    adj_big = np.kron(np.eye(10, dtype=bool), setup.adjacency)
    step_1000 = controller_step(big, adj_big)
    fleet = KinematicFleet(FleetParams.from_vehicle(cfg.vehicle), np.random.default_rng(0))
    fs = FleetState.at_rest(setup.bundle.position(setup.bundle.start_s))
    zeros = np.zeros(2)
    fleet_step = _per_call(lambda: fleet.step(fs, ref_position_m=fs.position_m, ref_velocity_m_s=zeros,
                                              ref_accel_m_s2=zeros, physics_dt_s=0.5), 200)
    figures = {
        "fig2_plans": len(setup.plans),
        "trajectory_build_ms_per_plan": 1e3 * build_s / len(setup.plans),
        "trajectory_build_ms_per_segment": 1e3 * build_s / segments,
        "controller_step_us_100_ops": 1e6 * step_100,
        "controller_step_us_1000_ops": 1e6 * step_1000,
        "fleet_step_us_100_vehicles": 1e6 * fleet_step,
        "real_time_factor_100_ops_at_0.5s": 0.5 / (step_100 + fleet_step),
    }
    print(json.dumps(figures, indent=1))
    if "--write-docs" in sys.argv[1:]:
        from docs_section import machine_state, replace_section

        replace_section("trajectory_control", markdown(figures) + "\n\n" + machine_state())


def markdown(f: dict) -> str:
    """The figures as the table of docs/benchmarks.md."""
    return "\n".join([
        "| figure | measured |", "|---|---:|",
        f"| build one fig2 trajectory ({f['fig2_plans']} plans) | {f['trajectory_build_ms_per_plan']:.1f} ms "
        f"({f['trajectory_build_ms_per_segment']:.2f} ms per segment) |",
        f"| controller step, 100 operations | {f['controller_step_us_100_ops'] / 1e3:.2f} ms |",
        f"| controller step, 1,000 operations | {f['controller_step_us_1000_ops'] / 1e3:.2f} ms |",
        f"| fleet-model step, 100 vehicles | {f['fleet_step_us_100_vehicles'] / 1e3:.2f} ms |",
        f"| outer loop vs real time, 100 operations at a 0.5 s command interval | "
        f"{f['real_time_factor_100_ops_at_0.5s']:.0f}× |"])


if __name__ == "__main__":
    main()
