"""Command/ack and link liveness machines against the simulator's pure ArduCopter logic (fake clock)."""

from __future__ import annotations

from typing import Any

import pytest

from utm_gcs.protocol import MavCodec, mavlink
from utm_gcs.protocol.command import (CommandDenied, CommandFailed, CommandResult, CommandSender, CommandState,
                                      CommandTimeout, CommandUnsupported, command_name)
from utm_gcs.protocol.liveness import LinkMonitor, PeerLost, PeerUp
from vehicle_sim.sim import SimConfig, Simulation


class Bench:
    """A GCS-side machine joined to a real simulated vehicle by real MAVLink bytes."""

    def __init__(self) -> None:
        self.sim = Simulation(SimConfig(count=1))
        self.gcs_tx = MavCodec(255, 190)
        self.gcs_rx = MavCodec(255, 190)
        self.now = 0.0
        self.sent: list[Any] = []
        self.deliver = True

    def run(self, machine: Any, until: float, tick: float = 0.05) -> None:
        while self.now < until and not getattr(machine, "finished", False):
            out = machine.pop_outgoing()
            self.sent.extend(out)
            if self.deliver and out:
                self.sim.deliver(0, [m for frame in out for m in self.sim_rx(self.gcs_tx.encode(frame))])
            self.now = round(self.now + tick, 9)
            self.sim.advance_to(self.now)
            for _, datagram in self.sim.pop_datagrams():
                for msg in self.gcs_rx.decode(datagram):
                    machine.receive(msg, self.now)
            deadline = machine.next_deadline()
            if deadline is not None and self.now >= deadline:
                machine.handle_timeout(self.now)

    @staticmethod
    def sim_rx(frame: bytes) -> list[Any]:
        return MavCodec(1, 1).decode(frame)


def test_accepted_command() -> None:
    b = Bench()
    cmd = CommandSender(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    cmd.start(b.now)
    b.run(cmd, 5.0)
    assert cmd.state is CommandState.DONE and cmd.result is CommandResult.ACCEPTED
    assert len(b.sent) == 1 and b.sent[0].get_type() == "COMMAND_LONG"


def test_denied_mode_change_names_command_and_result() -> None:
    b = Bench()
    cmd = CommandSender(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 4)  # base mode without bit 0: DENIED
    cmd.start(b.now)
    b.run(cmd, 5.0)
    assert isinstance(cmd.error, CommandDenied) and isinstance(cmd.error, PermissionError)
    assert str(cmd.error) == "MAV_CMD_DO_SET_MODE: COMMAND_ACK DENIED"
    assert cmd.error.command == 176 and cmd.error.result is CommandResult.DENIED


def test_unknown_command_is_unsupported() -> None:
    b = Bench()
    cmd = CommandSender(1, 1, 31999)
    cmd.start(b.now)
    b.run(cmd, 5.0)
    assert isinstance(cmd.error, CommandUnsupported) and "MAV_CMD 31999" in str(cmd.error)


def test_reposition_as_command_long_is_unsupported_but_as_command_int_is_not() -> None:
    b = Bench()
    cmd = CommandSender(1, 1, mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, -35.36, 149.16, 20)
    cmd.start(b.now)
    b.run(cmd, 5.0)
    assert isinstance(cmd.error, CommandUnsupported)
    cmd = CommandSender(1, 1, mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, -35.36, 149.16, 20, use_int=True)
    cmd.start(b.now)
    b.run(cmd, 5.0)
    assert b.sent[-1].get_type() == "COMMAND_INT" and b.sent[-1].x == -353600000
    assert not isinstance(cmd.error, CommandUnsupported)


def test_retries_increment_confirmation_then_time_out() -> None:
    b = Bench()
    b.deliver = False  # the vehicle never hears us
    cmd = CommandSender(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, retry_s=0.5, retries=3)
    cmd.start(b.now)
    b.run(cmd, 10.0)
    assert [m.confirmation for m in b.sent] == [0, 1, 2, 3]
    assert isinstance(cmd.error, CommandTimeout) and isinstance(cmd.error, TimeoutError)
    assert "after 4 attempt(s)" in str(cmd.error) and b.now == pytest.approx(2.0, abs=0.06)


def test_late_ack_after_a_retry_is_still_taken() -> None:
    b = Bench()
    b.deliver = False
    cmd = CommandSender(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                        retry_s=0.5, retries=5)
    cmd.start(b.now)
    b.run(cmd, 0.7)  # first attempt lost, second sent at 0.5 and lost too
    b.deliver = True
    b.run(cmd, 5.0)
    assert cmd.state is CommandState.DONE and [m.confirmation for m in b.sent] == [0, 1, 2]


def test_acks_for_other_commands_or_systems_are_ignored() -> None:
    cmd = CommandSender(1, 1, 400, 1)
    cmd.start(0.0)
    (msg,) = cmd.pop_outgoing()
    codec = MavCodec(2, 1)
    other_system = codec.decode(codec.encode(mavlink.MAVLink_command_ack_message(400, 0)))[0]
    codec1 = MavCodec(1, 1)
    other_command = codec1.decode(codec1.encode(mavlink.MAVLink_command_ack_message(176, 0)))[0]
    failed = codec1.decode(codec1.encode(mavlink.MAVLink_command_ack_message(400, 4)))[0]
    cmd.receive(other_system, 0.1)
    cmd.receive(other_command, 0.1)
    assert cmd.state is CommandState.WAITING
    cmd.receive(failed, 0.2)
    assert isinstance(cmd.error, CommandFailed) and str(cmd.error) == "MAV_CMD_COMPONENT_ARM_DISARM: COMMAND_ACK FAILED"


def test_in_progress_extends_the_wait_without_a_retry() -> None:
    cmd = CommandSender(1, 1, 241, retry_s=1.0, retries=1)  # PREFLIGHT_CALIBRATION
    cmd.start(0.0)
    cmd.pop_outgoing()
    codec = MavCodec(1, 1)
    progress = codec.decode(codec.encode(mavlink.MAVLink_command_ack_message(241, 5, 40)))[0]
    cmd.receive(progress, 0.9)
    assert cmd.progress == 40 and cmd.next_deadline() == pytest.approx(2.9)
    cmd.handle_timeout(1.5)
    assert cmd.pop_outgoing() == [] and cmd.state is CommandState.WAITING


def test_command_names_come_from_the_dialect() -> None:
    assert command_name(22) == "MAV_CMD_NAV_TAKEOFF" and command_name(178) == "MAV_CMD_DO_CHANGE_SPEED"
    with pytest.raises(ValueError, match="at most 7"):
        CommandSender(1, 1, 16, *range(8))


def test_link_monitor_sees_the_vehicle_come_and_go() -> None:
    b = Bench()
    mon = LinkMonitor(timeout_s=3.0, period_s=1.0)
    mon.start(0.0)
    b.run(mon, 4.0)
    beats = [m for m in b.sent if m.get_type() == "HEARTBEAT"]
    assert len(beats) == 4 and beats[0].type == 6  # GCS heartbeats at 0, 1, 2, 3 s
    events = mon.pop_events()
    assert [type(e) for e in events] == [PeerUp] and (events[0].system, events[0].component) == (1, 1)
    assert mon.is_alive(1) and not mon.peers[(1, 1)].armed
    # the vehicle falls silent: lost after timeout_s without a heartbeat
    last = mon.peers[(1, 1)].last_s
    while b.now < last + 3.5:
        b.now = round(b.now + 0.05, 9)
        deadline = mon.next_deadline()
        if deadline is not None and b.now >= deadline:
            mon.handle_timeout(b.now)
    lost = mon.pop_events()
    assert len(lost) == 1 and isinstance(lost[0], PeerLost) and lost[0].silent_s == pytest.approx(3.0, abs=0.06)
    assert not mon.is_alive(1)


def _from(msg, system: int = 1):
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=system, srcComponent=1)
    return msg


def test_any_message_of_a_known_peer_keeps_it_alive_but_a_stranger_needs_a_heartbeat() -> None:
    """Issue 18: at 30 % loss three 1 Hz heartbeats in a row are lost every half minute, while the
    10 Hz telemetry between them says the link works; only silence of everything loses a peer."""
    mon = LinkMonitor(timeout_s=3.0, period_s=None)
    pos = mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0)
    mon.receive(_from(pos, 2), 0.0)  # never sent a HEARTBEAT: not a peer
    mon.receive(_from(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)), 0.0)
    for k in range(1, 100):  # ten seconds of positions, no heartbeat
        mon.receive(_from(pos), 0.1 * k)
        mon.handle_timeout(0.1 * k)
    assert mon.is_alive(1) and (2, 1) not in mon.peers
    mon.handle_timeout(13.0)
    assert not mon.is_alive(1)
    mon.receive(_from(pos), 13.1)  # it speaks again: up again, announced once
    assert mon.is_alive(1) and [type(e) for e in mon.pop_events()] == [PeerUp, PeerLost, PeerUp]
