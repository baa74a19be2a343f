"""Fly a PlannedMission in the pure simulator (no sockets): upload, arm, AUTO, MISSION_START, sample positions."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.trajectory import Trajectory
from utm_gcs.protocol import MavCodec, MissionUploader, mavlink
from utm_gcs.protocol.plan_mission import PlannedMission
from vehicle_sim import SimConfig, Simulation, VehicleConfig

GCS = MavCodec(255, 190)


@dataclass
class Flight:
    """What the simulated vehicle did. Times are simulator seconds; positions are grid ENU metres."""

    t_s: NDArray[np.float64]
    enu_m: NDArray[np.float64]  # (n, 3)
    nav_seq: NDArray[np.int64]
    plan_start_s: float  # when the vehicle left waypoint 0 (MISSION_ITEM_REACHED of first_waypoint_seq)
    uploaded: int  # items the vehicle stored (home excluded)

    def at_plan_time(self, zeta_s: NDArray[np.float64], traj: Trajectory) -> NDArray[np.float64]:
        """Positions (n, 2) at plan-clock times, flown open loop from the plan start."""
        t = self.plan_start_s + (np.asarray(zeta_s) - traj.start_s)
        return np.stack([np.interp(t, self.t_s, self.enu_m[:, k]) for k in range(2)], axis=1)


def _send(sim: Simulation, msgs: list[Any]) -> None:
    for m in msgs:
        sim.deliver(0, GCS.decode(GCS.encode(m)))


def _cmd(sim: Simulation, command: int, *p: float) -> None:
    _send(sim, [mavlink.MAVLink_command_long_message(1, 1, command, 0, *(list(p) + [0.0] * (7 - len(p))))])


def _out(sim: Simulation) -> list[Any]:
    return [m for _, d in sim.pop_datagrams() for m in GCS.decode(d)]


def fly(mission: PlannedMission, traj: Trajectory, *, params: dict[str, float] | None = None, dt_s: float = 0.25,
        tail_s: float = 20.0, **sim_kw: Any) -> Flight:
    grid = traj.grid
    home = grid.enu_to_geodetic(np.append(mission.waypoint_enu_m[0], 0.0))
    sim = Simulation(SimConfig(count=1, home=(float(home[0]), float(home[1]), grid.origin_alt_m),
                               vehicle=VehicleConfig(boot_s=1.0), **sim_kw))
    sim.advance_to(1.5)
    for name, value in (params or {}).items():
        _send(sim, [mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, 9)])
    up = MissionUploader(1, mission.wire_items())
    up.start(sim.time_s)
    for _ in range(2000):
        _send(sim, up.pop_outgoing())
        sim.advance_to(sim.time_s + 0.05)
        for m in _out(sim):
            up.receive(m, sim.time_s)
        if up.finished:
            break
    assert up.finished and up.error is None, up.error
    vehicle = sim.vehicle(1)
    uploaded = len(vehicle.mission.items)
    _cmd(sim, 176, 1, 4)  # GUIDED, arm, AUTO, MISSION_START (docs/ardupilot.md §3)
    _cmd(sim, 400, 1)
    _cmd(sim, 176, 1, 3)
    _cmd(sim, 300)
    ts, pos, seq = [], [], []
    start = None
    end_s = sim.time_s + 60.0 + (traj.end_s - traj.start_s) * 1.5
    while sim.time_s < end_s:
        sim.advance_to(sim.time_s + dt_s)
        for m in _out(sim):
            # reached seq s: everything up to s is done (a waypoint and its DO items share one report)
            if m.get_type() == "MISSION_ITEM_REACHED" and m.seq >= mission.first_waypoint_seq and start is None:
                start = sim.time_s
        ts.append(sim.time_s)
        pos.append(grid.geodetic_to_enu(vehicle.lla))
        seq.append(vehicle.auto.nav_seq)
        if start is not None and sim.time_s > start + traj.end_s - traj.start_s + tail_s:
            break
    assert start is not None, "the vehicle never left waypoint 0"
    assert sim.errors == 0
    return Flight(np.array(ts), np.array(pos), np.array(seq), start, uploaded)


def fly_guided(traj: Trajectory, *, alt_m: float, params: dict[str, float] | None = None, period_s: float = 0.2,
               **sim_kw: Any) -> Flight:
    """GUIDED: take off, then stream guided_setpoint(p(ζ), p'(ζ)) at 1/period_s Hz with ζ = plan clock (open loop)."""
    from utm_gcs.protocol.plan_mission import guided_setpoint

    grid = traj.grid
    home = grid.enu_to_geodetic(np.append(traj.position(traj.start_s), 0.0))
    sim = Simulation(SimConfig(count=1, home=(float(home[0]), float(home[1]), grid.origin_alt_m),
                               vehicle=VehicleConfig(boot_s=1.0), **sim_kw))
    sim.advance_to(1.5)
    for name, value in (params or {}).items():
        _send(sim, [mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, 9)])
    _cmd(sim, 176, 1, 4)
    _cmd(sim, 400, 1)
    _cmd(sim, 22, 0, 0, 0, 0, 0, 0, alt_m)
    vehicle = sim.vehicle(1)
    while vehicle.rel_alt_m < alt_m - 0.2 and sim.time_s < 60.0:
        sim.advance_to(sim.time_s + 0.5)
    sim.advance_to(sim.time_s + 2.0)
    _out(sim)
    start = sim.time_s
    ts, pos, seq = [], [], []
    while sim.time_s < start + traj.end_s - traj.start_s + 10.0:
        zeta = traj.start_s + (sim.time_s - start)
        sp = guided_setpoint(traj, zeta, alt_m=alt_m)
        _send(sim, [sp.to_message(1, 1, time_boot_ms=int(sim.time_s * 1000))])
        sim.advance_to(sim.time_s + period_s)
        _out(sim)
        ts.append(sim.time_s)
        pos.append(grid.geodetic_to_enu(vehicle.lla))
        seq.append(0)
    assert sim.errors == 0
    return Flight(np.array(ts), np.array(pos), np.array(seq), start, 0)
