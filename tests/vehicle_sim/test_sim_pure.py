"""The simulation without sockets: parameters change the flight, naming sets, bad input, CLI."""

from __future__ import annotations

import io
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from utm_gcs.protocol import MavCodec, MissionItem, mavlink
from vehicle_sim import SimConfig, Simulation, VehicleConfig
from vehicle_sim.cli import ExitStatus, main
from vehicle_sim.params import ParamStore

GCS = MavCodec(255, 190)


def _send(sim: Simulation, msg: object, index: int = 0) -> None:
    sim.deliver(index, GCS.decode(GCS.encode(msg)))


def _cmd(sim: Simulation, command: int, *p: float) -> None:
    _send(sim, mavlink.MAVLink_command_long_message(1, 1, command, 0, *(list(p) + [0.0] * (7 - len(p)))))


def _out(sim: Simulation) -> list[object]:
    return [m for _, d in sim.pop_datagrams() for m in GCS.decode(d)]


def _flying_sim(**kw: object) -> Simulation:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0), **kw))  # type: ignore[arg-type]
    sim.advance_to(1.5)
    _cmd(sim, 176, 1, 4)
    _cmd(sim, 400, 1)
    _cmd(sim, 22, 0, 0, 0, 0, 0, 0, 10)
    sim.advance_to(15.0)
    _out(sim)
    return sim


def _peak_speed_to(sim: Simulation, north_m: float) -> float:
    _send(sim, mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 3576, north_m, 0, -10, 0, 0, 0,
                                                                     0, 0, 0, 0, 0))
    peak = 0.0
    for _ in range(1200):
        sim.advance_to(sim.time_s + 0.05)
        peak = max(peak, float(np.hypot(*sim.fleet.vel[0, :2])))
    return peak


def test_wpnav_speed_parameter_changes_the_flight() -> None:
    assert abs(_peak_speed_to(_flying_sim(), 150.0) - 10.0) < 0.05
    sim = _flying_sim()
    _send(sim, mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 500.0, 9))
    assert abs(_peak_speed_to(sim, 150.0) - 5.0) < 0.05


def test_2026_naming_exposes_si_names_with_the_same_values() -> None:
    store = ParamStore("2026")
    assert store.exposed("WP_SPD") == (10.0, 9) and store.exposed("WPNAV_SPEED") is None
    assert store.exposed("MAV_GCS_SYSID")[0] == 255.0  # type: ignore[index]
    assert store.set_exposed("WP_SPD", 4.0) is True and store["WPNAV_SPEED"] == 400.0
    classic = ParamStore()
    assert classic.set_exposed("FORMAT_VERSION", 1.0) is False and classic.set_exposed("X", 1.0) is None
    assert classic.set_exposed("DISARM_DELAY", 7.9) and classic["DISARM_DELAY"] == 7.0  # INT8 storage


def test_before_the_ekf_is_ready_modes_change_when_disarmed_but_position_modes_do_not_arm() -> None:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=30.0)))
    sim.advance_to(1.0)
    _out(sim)

    def acks() -> list[int]:
        return [m.result for m in _out(sim) if m.get_type() == "COMMAND_ACK"]  # type: ignore[attr-defined]

    _cmd(sim, 176, 1, 4)
    assert acks() == [0]  # disarmed: any mode, even without a position estimate
    _cmd(sim, 400, 1)
    out = _out(sim)
    assert [m.result for m in out if m.get_type() == "COMMAND_ACK"] == [4]
    assert "PreArm: Need Position Estimate" in [m.text for m in out if m.get_type() == "STATUSTEXT"]
    _cmd(sim, 176, 1, 0)
    _cmd(sim, 400, 1)
    assert acks() == [0, 0]  # STABILIZE arms early (SITL observation)
    _cmd(sim, 176, 1, 4)
    out = _out(sim)
    assert [m.result for m in out if m.get_type() == "COMMAND_ACK"] == [4]
    assert "Mode change to GUIDED failed: requires position" in [m.text for m in out if m.get_type() == "STATUSTEXT"]
    sim.advance_to(1.5)
    hb = [m for m in _out(sim) if m.get_type() == "HEARTBEAT"]
    assert hb[-1].base_mode == 209 and hb[-1].system_status == 3  # armed STABILIZE on the ground


def test_auto_missing_takeoff_and_mission_start_rules() -> None:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0)))
    sim.advance_to(1.5)
    v = sim.vehicle(1)
    v.mission.items = [MissionItem.at(16, -35.3632, 149.1652, 10.0)]
    _cmd(sim, 176, 1, 4)
    _cmd(sim, 400, 1)
    _cmd(sim, 176, 1, 3)
    texts = [m.text for m in _out(sim) if m.get_type() == "STATUSTEXT"]
    assert "Auto: Missing Takeoff Cmd" in texts and "Mode change to AUTO failed: init failed" in texts
    v.mission.items = [MissionItem(22, z=10.0), MissionItem.at(16, -35.3632, 149.1652, 10.0)]
    _cmd(sim, 176, 1, 3)
    sim.advance_to(3.0)
    assert v.mode.name == "AUTO" and v.land_complete  # armed on the ground in AUTO: waits for MISSION_START
    _cmd(sim, 300, 1, 0)
    acks = [m.result for m in _out(sim) if m.get_type() == "COMMAND_ACK" and m.command == 300]
    assert acks == [2]  # DENIED: param1 must be 0
    _cmd(sim, 300)
    sim.advance_to(8.0)
    assert not v.land_complete and sim.fleet.pos[0, 2] > 1.0


def test_do_change_speed_rejections_and_persistence_in_auto() -> None:
    sim = _flying_sim()
    v = sim.vehicle(1)
    lat, lon = v.lla[0], v.lla[1]
    v.mission.items = [MissionItem.at(16, lat + 0.002, lon, 10.0), MissionItem.at(16, lat + 0.002, lon + 0.002, 10.0)]
    _cmd(sim, 176, 1, 3)
    sim.advance_to(sim.time_s + 2.0)
    _cmd(sim, 178, 1, 3.0)
    _cmd(sim, 178, 1, -1.0)
    _cmd(sim, 178, 4, 3.0)
    acks = [m.result for m in _out(sim) if m.get_type() == "COMMAND_ACK" and m.command == 178]
    assert acks == [0, 2, 2]
    peak = 0.0
    for _ in range(1400):
        sim.advance_to(sim.time_s + 0.05)
        if sim.time_s > 35:  # sent while accelerating: the leg first ends its acceleration (SCurve), then slows
            peak = max(peak, float(np.hypot(*sim.fleet.vel[0, :2])))
    assert 2.9 < peak <= 3.0 + 0.01  # the override survives the next waypoint


@settings(max_examples=10, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=120), max_size=6), st.integers(0, 2**32 - 1))
def test_random_and_mutated_frames_never_stall_the_vehicle(junk: list[bytes], seed: int) -> None:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=0.5)))
    rng = np.random.default_rng(seed)
    codec = MavCodec(255, 190)
    valid = [
        mavlink.MAVLink_command_long_message(1, 1, int(rng.integers(0, 600)), 0, *rng.normal(0, 1e4, 7)),
        mavlink.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            int(rng.integers(0, 12)),
            int(rng.integers(0, 4096)),
            int(rng.integers(-(2**31), 2**31)),
            int(rng.integers(-(2**31), 2**31)),
            float("nan"),
            math.inf,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ),
        mavlink.MAVLink_mission_count_message(1, 1, int(rng.integers(0, 65536)), int(rng.integers(0, 256))),
        mavlink.MAVLink_mission_item_int_message(
            1,
            1,
            0,
            int(rng.integers(0, 50)),
            int(rng.integers(0, 65536)),
            0,
            1,
            math.nan,
            0,
            0,
            0,
            2**31 - 1,
            -(2**31),
            math.inf,
            0,
        ),
        mavlink.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", float(rng.normal(0, 1e6)), 9),
        mavlink.MAVLink_set_mode_message(1, int(rng.integers(0, 256)), int(rng.integers(0, 2**32))),
    ]
    frames = [codec.encode(m) for m in valid]
    for frame in list(frames):
        b = bytearray(frame)
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
        frames.append(bytes(b))
        frames.append(frame[: int(rng.integers(1, len(frame)))])
    frames += junk
    for k, data in enumerate(frames):
        sim.deliver(0, GCS.decode(data))
        sim.advance_to(sim.time_s + 0.05 * (k % 3))
    sim.advance_to(sim.time_s + 1.0)
    _out(sim)
    _cmd(sim, 512, 148)
    sim.advance_to(sim.time_s + 0.1)
    out = _out(sim)
    assert any(m.get_type() == "COMMAND_ACK" and m.command == 512 and m.result == 0 for m in out)
    assert any(m.get_type() == "AUTOPILOT_VERSION" for m in out)
    assert np.all(np.isfinite(sim.fleet.pos))
    assert sim.errors == 0


def test_cli_usage_errors() -> None:
    assert main(["--home", "1,2"], io.StringIO(), io.StringIO()) is ExitStatus.USAGE
    err = io.StringIO()
    assert main(["--count", "0", "--udp", "127.0.0.1:0"], io.StringIO(), err) is ExitStatus.ERROR
    assert "count" in err.getvalue()


@pytest.mark.integration
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_cli_prints_endpoints_and_exits_cleanly_on_a_signal(sig: signal.Signals) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "vehicle_sim", "--count", "3", "--udp", "127.0.0.1:0",
                             "--tcp", "127.0.0.1:0", "--speedup", "10"], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    lines = [proc.stdout.readline() for _ in range(7)]
    assert [ln.startswith("endpoint udp:127.0.0.1:") for ln in lines[0:6:2]] == [True] * 3
    assert [ln.startswith("endpoint tcp:127.0.0.1:") for ln in lines[1:6:2]] == [True] * 3
    assert "(sysid 3)" in lines[5] and lines[6].startswith("ready: 3 vehicles")
    time.sleep(1.2)
    proc.send_signal(sig)
    assert proc.wait(timeout=10) == 0
    *rest, last = proc.stdout.read().strip().splitlines()
    assert last == "stopped"
    # it says how fast it really ran (at most the 10× asked; a busy machine gives less)
    assert len(rest) == 1 and rest[0].startswith("achieved speed-up "), rest
    assert 0 < float(rest[0].split()[2]) <= 10.5
    proc.stdout.close()
