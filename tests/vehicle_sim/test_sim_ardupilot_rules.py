"""vehicle-sim against ArduPilot's source, one rule per test (issue 18): each names the ArduPilot
file and function it follows. Pure simulation, no sockets, except the UDP endpoint test."""

from __future__ import annotations

import asyncio
import math

import pytest

from utm_gcs.protocol import MavCodec, MissionItem, mavlink
from vehicle_sim import SimConfig, SimRunner, Simulation, VehicleConfig

GCS = MavCodec(255, 190)
NAN = math.nan
_GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE


def _send(sim: Simulation, msg: object) -> None:
    sim.deliver(0, GCS.decode(GCS.encode(msg)))


def _out(sim: Simulation) -> list:
    return [m for _, d in sim.pop_datagrams() for m in GCS.decode(d)]


def _sim() -> Simulation:
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0)))
    sim.advance_to(1.5)
    _out(sim)
    return sim


def _ack(sim: Simulation, command: int, *p: float) -> int | None:
    _send(sim, mavlink.MAVLink_command_long_message(1, 1, command, 0, *(list(p) + [0.0] * (7 - len(p)))))
    acks = [m for m in _out(sim) if m.get_type() == "COMMAND_ACK" and m.command == command]
    return None if not acks else int(acks[-1].result)


@pytest.mark.parametrize(("command", "params"), [
    (mavlink.MAV_CMD_DO_SET_MODE, (1, NAN)),
    (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, NAN)),
    (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, NAN)),
    (mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, (NAN,)),
    (mavlink.MAV_CMD_DO_CHANGE_SPEED, (NAN, NAN, NAN)),
    (mavlink.MAV_CMD_DO_PAUSE_CONTINUE, (NAN,)),
    (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (NAN,)),
    (mavlink.MAV_CMD_DO_SET_HOME, (NAN, 0, 0, 0, NAN, NAN, NAN)),
    (mavlink.MAV_CMD_DO_SET_MODE, (1, math.inf)),
])
def test_nan_params_always_get_a_command_ack(command: int, params: tuple[float, ...]) -> None:
    """GCS_MAVLINK::handle_command_long (GCS_Common.cpp) sends a COMMAND_ACK with whatever result the
    handler gives, for every command: a NaN never leaves the ground station without an answer."""
    sim = _sim()
    mode, armed = sim.vehicles[0].mode, sim.vehicles[0].armed
    result = _ack(sim, command, *params)
    assert result is not None, "no COMMAND_ACK"
    assert result != 0 or command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM  # nothing NaN was carried out ...
    assert sim.vehicles[0].mode == mode and sim.vehicles[0].armed == armed  # ... and nothing changed


def _upload(sim: Simulation, items: list[MissionItem]) -> list[int]:
    """Drive an upload by hand; the MISSION_ACK results the vehicle sent."""
    _send(sim, mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    results: list[int] = []
    for _ in range(3 * len(items)):
        out = _out(sim)
        results += [int(m.type) for m in out if m.get_type() == "MISSION_ACK"]
        reqs = [m for m in out if m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT")]
        if results or not reqs:
            break
        seq = int(reqs[-1].seq)
        _send(sim, items[seq].to_item_int(1, 1, seq))
    return results


def test_nan_yaw_on_waypoint_land_and_takeoff_is_accepted() -> None:
    """AP_Mission::sanity_check_params (AP_Mission.cpp): param4 of NAV_WAYPOINT, NAV_LAND and NAV_TAKEOFF
    may be NaN (QGroundControl writes null there); param1 may not."""
    sim = _sim()
    home = MissionItem.at(16, -35.36, 149.16, 0.0, frame=0)
    ok = [home, MissionItem.at(22, -35.36, 149.16, 10.0, param4=NAN),
          MissionItem.at(16, -35.3601, 149.16, 10.0, param4=NAN), MissionItem.at(21, -35.3601, 149.16, 0.0, param4=NAN)]
    assert _upload(sim, ok) == [0]
    assert _upload(sim, [home, MissionItem.at(16, -35.36, 149.16, 10.0, param1=NAN)]) == [
        mavlink.MAV_MISSION_INVALID_PARAM1]


def test_do_jump_to_a_missing_item_is_a_mission_error() -> None:
    """MissionItemProtocol_Waypoints::append_item: a DO_JUMP whose target is 0 or past the last item of the
    mission being uploaded gets MAV_MISSION_ERROR; one to an existing item is stored."""
    sim = _sim()
    home = MissionItem.at(16, -35.36, 149.16, 0.0, frame=0)
    wp = MissionItem.at(16, -35.3601, 149.16, 10.0)
    assert _upload(sim, [home, wp, MissionItem(177, param1=5, param2=1)]) == [mavlink.MAV_MISSION_ERROR]
    assert _upload(sim, [home, wp, MissionItem(177, param1=0, param2=1)]) == [mavlink.MAV_MISSION_ERROR]
    assert _upload(sim, [home, wp, MissionItem(177, param1=1, param2=1)]) == [0]


def _sys_status(sim: Simulation):
    sim.advance_to(sim.time_s + 1.5)
    return [m for m in _out(sim) if m.get_type() == "SYS_STATUS"][-1]


def test_geofence_is_healthy_without_a_fence_and_unhealthy_only_when_a_present_fence_is_breached() -> None:
    """GCS_MAVLINK::update_sensor_status_flags with AC_Fence::sys_status_present/enabled/failed: no fence
    (FENCE_ENABLE 0) is not present and *healthy* ("not failed if not present"); an enabled fence is
    present and enabled, and unhealthy while breached."""
    sim = _sim()
    _send(sim, mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 1, 2e5,
                                                    0, 0, 0, 0, 0))
    s = _sys_status(sim)
    assert s.onboard_control_sensors_health & _GEOFENCE and not s.onboard_control_sensors_present & _GEOFENCE
    _send(sim, mavlink.MAVLink_param_set_message(1, 1, b"FENCE_ENABLE", 1.0, 2))
    s = _sys_status(sim)
    assert s.onboard_control_sensors_present & s.onboard_control_sensors_enabled & _GEOFENCE
    assert s.onboard_control_sensors_health & _GEOFENCE
    _send(sim, mavlink.MAVLink_param_set_message(1, 1, b"FENCE_ALT_MAX", -1.0, 9))  # on the ground, above it
    assert not _sys_status(sim).onboard_control_sensors_health & _GEOFENCE


def test_arming_check_zero_skips_the_optional_checks_but_not_the_mandatory_ones() -> None:
    """AP_Arming_Copter::run_pre_arm_checks: with ARMING_CHECK 0 only mandatory_checks run, so a parameter
    check (FS_GCS_ENABLE=2 removed) no longer refuses the arm; the position estimate still does."""
    sim = Simulation(SimConfig(count=1, vehicle=VehicleConfig(boot_s=30.0)))
    sim.advance_to(1.0)
    _out(sim)
    _send(sim, mavlink.MAVLink_param_request_read_message(1, 1, b"ARMING_CHECK", -1))
    values = [m for m in _out(sim) if m.get_type() == "PARAM_VALUE" and m.param_id == "ARMING_CHECK"]
    assert values and values[0].param_value == 1.0  # ArduPilot's default: all checks
    _send(sim, mavlink.MAVLink_param_set_message(1, 1, b"ARMING_CHECK", 0.0, 6))
    assert _ack(sim, mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == 0  # GUIDED, disarmed: allowed before the EKF
    assert _ack(sim, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 4  # still refused: Need Position Estimate
    sim.advance_to(31.0)
    _send(sim, mavlink.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABLE", 2.0, 2))
    _send(sim, mavlink.MAVLink_param_set_message(1, 1, b"ARMING_CHECK", 1.0, 6))
    assert _ack(sim, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 4  # the parameter check refuses
    _send(sim, mavlink.MAVLink_param_set_message(1, 1, b"ARMING_CHECK", 0.0, 6))
    assert _ack(sim, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0 and sim.vehicles[0].armed


@pytest.mark.integration
async def test_the_udp_endpoint_keeps_a_quiet_gcs_while_50_other_ports_send() -> None:
    """Not an ArduPilot rule: ArduPilot's own UDP server port answers only its latest sender (as pymavlink's
    udpin does). vehicle-sim's shared endpoint serves a fleet the way a router's UDP server endpoint
    does (mavlink-router keeps each client it heard), so fifty other senders must not evict the ground
    station that spoke first and then listened."""
    loop = asyncio.get_running_loop()
    async with SimRunner(SimConfig(count=1, vehicle=VehicleConfig(boot_s=1.0)), speedup=5, udp=("127.0.0.1", 0),
                         shared=True) as sim:
        port = sim.endpoints[0].port

        class Rx(asyncio.DatagramProtocol):
            def __init__(self) -> None:
                self.n = 0

            def datagram_received(self, data: bytes, addr: object) -> None:
                self.n += 1

        gcs_t, gcs = await loop.create_datagram_endpoint(Rx, local_addr=("127.0.0.1", 0))
        others = [await loop.create_datagram_endpoint(asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0))
                  for _ in range(50)]
        try:
            hb = GCS.encode(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            gcs_t.sendto(hb, ("127.0.0.1", port))
            await asyncio.sleep(0.3)
            for t, _ in others:
                t.sendto(hb, ("127.0.0.1", port))
            await asyncio.sleep(0.3)
            before = gcs.n
            await asyncio.sleep(1.0)  # the GCS says nothing more; the vehicle's telemetry must still reach it
            assert gcs.n - before > 0
        finally:
            gcs_t.close()
            for t, _ in others:
                t.close()
