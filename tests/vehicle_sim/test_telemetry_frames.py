"""The simulator's packed position messages: the same frames pymavlink packs, and what a GCS decodes."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from utm_gcs.protocol import LinkSigning, MavCodec, mavlink
from vehicle_sim import SimConfig, Simulation, VehicleConfig
from vehicle_sim.telemetry import PackedMessage, position_fields

GPI = mavlink.MAVLink_global_position_int_message
LPN = mavlink.MAVLink_local_position_ned_message


def _gpi_fields(rng: np.random.Generator) -> tuple:
    zeros = rng.random(9) < 0.4  # trailing zeros exercise MAVLink 2's payload truncation
    vals = [int(rng.integers(0, 2**32)), int(rng.integers(-900_000_000, 900_000_000)),
            int(rng.integers(-1_800_000_000, 1_800_000_000)), int(rng.integers(-10**6, 10**7)),
            int(rng.integers(-10**6, 10**7)), *(int(x) for x in rng.integers(-32768, 32768, 3)),
            int(rng.integers(0, 36000))]
    return tuple(0 if z else x for z, x in zip(zeros, vals))


def _lpn_fields(rng: np.random.Generator) -> tuple:
    zeros = rng.random(7) < 0.4
    vals = [int(rng.integers(0, 2**32)), *(float(x) for x in rng.normal(0, 300, 6))]
    return tuple(0 if z else x for z, x in zip(zeros, vals))


def test_packed_frames_equal_pymavlink_frames() -> None:
    rng = np.random.default_rng(7)
    ours, theirs = MavCodec(17, 1), MavCodec(17, 1)
    cases = [(GPI, (0,) * 9), (LPN, (0,) * 7), (GPI, (5,) + (0,) * 8)]
    cases += [(GPI, _gpi_fields(rng)) for _ in range(300)] + [(LPN, _lpn_fields(rng)) for _ in range(300)]
    for cls, fields in cases:
        packed = PackedMessage(cls, *fields)
        assert packed.get_type() == cls.msgname and packed.time_boot_ms == fields[0]
        frame = ours.encode(packed)
        assert frame == theirs.encode(cls(*fields))
        (decoded,) = MavCodec(255, 190).decode(frame)
        assert decoded.get_type() == cls.msgname
        assert decoded.time_boot_ms == fields[0]


def test_packed_frames_signed_and_out_of_range() -> None:
    key = bytes(range(32))
    ours = MavCodec(3, 1, signing=LinkSigning(key, initial_timestamp=1000))
    theirs = MavCodec(3, 1, signing=LinkSigning(key, initial_timestamp=1000))
    fields = (1234, -353632610, 1491652300, 600000, 30000, -5, 7, 0, 9000)
    assert ours.encode(PackedMessage(GPI, *fields)) == theirs.encode(GPI(*fields))
    with pytest.raises(struct.error):  # as pymavlink refuses it, when packed
        MavCodec(3, 1).encode(PackedMessage(GPI, 0, 0, 0, 0, 0, 40000, 0, 0, 0))
    with pytest.raises(AttributeError):
        _ = PackedMessage(GPI, *fields).no_such_field


def test_simulator_position_datagrams_decode_to_the_fleet_state() -> None:
    sim = Simulation(SimConfig(count=3, vehicle=VehicleConfig(boot_s=1.0)))
    gcs = MavCodec(255, 190)
    for sysid in (1, 2, 3):
        sim.deliver(sysid - 1, gcs.decode(gcs.encode(mavlink.MAVLink_request_data_stream_message(sysid, 1, 6, 10, 1))))
    sim.advance_to(2.0)  # booted: the EKF has an origin, positions are real (vehicles 5 m apart, at rest)
    sim.pop_datagrams()
    sim.advance_to(2.2)
    got: dict[tuple[int, str], object] = {}
    for index, data in sim.pop_datagrams():
        for msg in gcs.decode(data):
            got[(index, msg.get_type())] = msg
    for v in sim.vehicles:
        gpi, lpn = got[(v.index, "GLOBAL_POSITION_INT")], got[(v.index, "LOCAL_POSITION_NED")]
        lat, lon, _ = v.lla.tolist()
        assert (gpi.lat, gpi.lon) == (int(round(lat * 1e7)), int(round(lon * 1e7)))
        assert gpi.time_boot_ms == lpn.time_boot_ms == sim.sent_position_ms[v.index][-1] > 2000
        pe, pn, _ = sim.fleet.pos[v.index].tolist()
        oe, on, _ = v.origin_enu.tolist()
        assert lpn.x == pytest.approx(pn - on, abs=1e-4) and lpn.y == pytest.approx(pe - oe, abs=1e-4)
    assert sim.errors == 0


def _one_by_one(v, now: float) -> tuple[list[int], list[float]]:
    """The position fields as the simulator computed them vehicle by vehicle, in Python scalars."""
    f, i = v.fleet, v.index
    lat, lon, alt = v.lla.tolist() if v.ekf_ready else (0.0, 0.0, 0.0)
    ve, vn, vu = f.vel[i].tolist()
    pe, pn, pu = f.pos[i].tolist()
    oe, on, ou = v.origin_enu.tolist()

    def i16(x: float) -> int:
        return max(-32768, min(32767, round(x)))

    gpi = [round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round((pu - v.home_enu.item(2)) * 1000),
           i16(vn * 100), i16(ve * 100), i16(-vu * 100), int(math.degrees(f.yaw_rad.item(i)) * 100) % 36000]
    return gpi, [pn - on, pe - oe, ou - pu, vn, ve, -vu]


def test_fleet_position_fields_equal_the_vehicle_by_vehicle_formulas() -> None:
    """position_fields computes both position messages for the whole fleet with numpy: every field
    equals the scalar formula (round half to even, truncation of the heading, int16 clipping), for
    booted and booting vehicles, headings either side of zero, and speeds past the int16 range."""
    sim = Simulation(SimConfig(count=40, seed=3, vehicle=VehicleConfig(boot_s=1.0)))
    rng = np.random.default_rng(11)
    sim.advance_to(1.5)
    f = sim.fleet
    checked = 0
    for trial in range(30):
        f.pos[:] = rng.normal(0, 400, f.pos.shape)
        f.vel[:] = rng.normal(0, 30 if trial % 3 else 400, f.vel.shape)  # some past 327.67 m/s
        f.vel[rng.random(f.n) < 0.2] = rng.integers(-3, 4, (1, 3)) * 0.005  # exact halves of a cm/s
        f.yaw_rad[:] = rng.uniform(-2 * math.pi, 2 * math.pi, f.n)
        for v in sim.vehicles:
            v.ekf_ready = bool(rng.random() < 0.8)
        sim.vehicles[0].positions.moved()  # as after a physics step
        lla = sim.geo.to_lla(f.pos)
        gpi, lpn = position_fields(sim.vehicles, lla)
        for v in sim.vehicles:
            assert v.lla.tolist() == lla[v.index].tolist()
            want_gpi, want_lpn = _one_by_one(v, 12.34)
            assert gpi[v.index] == want_gpi and all(type(x) is int for x in gpi[v.index])
            assert lpn[v.index] == want_lpn
            checked += 1
    assert checked == 1200


def test_simulator_position_messages_follow_boot_and_home_changes() -> None:
    """The fleet keeps a copy of each vehicle's EKF readiness and home for its position messages:
    the messages it sends must still equal the per-vehicle formulas while the EKF comes up and after
    a vehicle's home moves (DO_SET_HOME to a point 7 m up: its relative altitude drops by 7000 mm)."""
    sim = Simulation(SimConfig(count=4, vehicle=VehicleConfig(boot_s=1.0)))
    gcs = MavCodec(255, 190)
    for sysid in (1, 2, 3, 4):
        sim.deliver(sysid - 1, gcs.decode(gcs.encode(mavlink.MAVLink_request_data_stream_message(sysid, 1, 6, 10, 1))))
    compared, booting = 0, 0
    for step in range(60):
        if step == 40:
            lat, lon, alt = sim.vehicle(3).lla.tolist()
            sim.deliver(2, gcs.decode(gcs.encode(mavlink.MAVLink_command_long_message(
                3, 1, mavlink.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, lat, lon, alt + 7.0))))
        sim.advance_to(sim.time_s + 0.05)
        for index, data in sim.pop_datagrams():
            v = sim.vehicles[index]
            for msg in gcs.decode(data):
                if msg.get_type() != "GLOBAL_POSITION_INT":
                    continue
                want, _ = _one_by_one(v, sim.time_s)
                assert [msg.lat, msg.lon, msg.alt, msg.relative_alt, msg.vx, msg.vy, msg.vz, msg.hdg] == want
                compared += 1
                booting += msg.lat == 0
                if step > 40 and index == 2:
                    assert msg.relative_alt == -7000
    # at 0.05 s (the first step after the request), then every 0.1 s to 3.0
    assert compared == 4 * 31 and 0 < booting < compared
    assert sim.errors == 0


@pytest.mark.parametrize("up_m", [3.0e6, 1.0e17, math.nan])
def test_a_position_that_does_not_fit_its_field_drops_that_message_alone(up_m: float) -> None:
    """The fleet's position payloads are packed by numpy, which would wrap a value struct refuses: a
    vehicle 3,000 km up (its altitude in mm past GLOBAL_POSITION_INT's int32), 1e17 m (past int64,
    which numpy turns into INT64_MIN) or at NaN must lose that message alone, counted in ``errors`` as
    pymavlink's refusal is, and keep its LOCAL_POSITION_NED (a float); the others are unchanged."""
    sim = Simulation(SimConfig(count=3, vehicle=VehicleConfig(boot_s=1.0)))
    gcs = MavCodec(255, 190)
    for sysid in (1, 2, 3):
        sim.deliver(sysid - 1, gcs.decode(gcs.encode(mavlink.MAVLink_request_data_stream_message(sysid, 1, 6, 10, 1))))
    sim.advance_to(2.0)
    sim.pop_datagrams()
    sim.fleet.pos[1, 2] = up_m
    sim.advance_to(3.0)
    got: dict[int, list[str]] = {0: [], 1: [], 2: []}
    for index, data in sim.pop_datagrams():
        for msg in gcs.decode(data):
            got[index].append(msg.get_type())
            if msg.get_type() == "GLOBAL_POSITION_INT":
                want, _ = _one_by_one(sim.vehicles[index], sim.time_s)
                assert [msg.lat, msg.lon, msg.alt, msg.relative_alt, msg.vx, msg.vy, msg.vz, msg.hdg] == want
            elif msg.get_type() == "LOCAL_POSITION_NED" and index == 1:
                assert (math.isnan(msg.z) and math.isnan(up_m)) or msg.z == pytest.approx(-up_m)
    assert got[0].count("GLOBAL_POSITION_INT") == got[2].count("GLOBAL_POSITION_INT") == 10
    assert got[1].count("GLOBAL_POSITION_INT") == 0 and got[1].count("LOCAL_POSITION_NED") == 10
    assert sim.errors == 10


def test_the_fleets_packed_position_frames_equal_pymavlinks() -> None:
    """The frames the simulator sends are cut from payloads numpy packs for the whole fleet: for random
    states (negative and clipped speeds, headings either side of zero, booting vehicles, a moved home)
    every GLOBAL_POSITION_INT and LOCAL_POSITION_NED frame must be byte for byte the frame pymavlink
    packs from the per-vehicle fields."""
    sim = Simulation(SimConfig(count=30, seed=5, vehicle=VehicleConfig(boot_s=1.0)))
    rng = np.random.default_rng(23)
    sim.advance_to(1.5)
    f = sim.fleet
    ours, theirs = MavCodec(9, 1), MavCodec(9, 1)
    compared = 0
    for trial in range(20):
        f.pos[:] = rng.normal(0, 500, f.pos.shape)
        f.vel[:] = rng.normal(0, 20 if trial % 4 else 400, f.vel.shape)
        f.yaw_rad[:] = rng.uniform(-2 * math.pi, 2 * math.pi, f.n)
        for v in sim.vehicles:
            v.ekf_ready = bool(rng.random() < 0.8)
            if rng.random() < 0.2:
                v.home_enu = f.pos[v.index] + rng.normal(0, 30, 3)
        positions = sim.vehicles[0].positions
        positions.moved()
        now = 3.0 + trial
        positions.open(now)
        for v in sim.vehicles:
            gpi, lpn = position_fields([v], positions.lla()[v.index][None, :])
            boot_ms = int(now * 1000)
            for which, cls, fields in ((0, GPI, gpi[0]), (1, LPN, lpn[0])):
                packed = positions.message(v, now, which)
                assert packed is not None
                assert ours.encode(packed) == theirs.encode(cls(boot_ms, *fields))
                compared += 1
        positions.close()
    assert compared == 2 * 30 * 20
