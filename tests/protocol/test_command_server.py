"""The vehicle role of the command protocol (utm_gcs.protocol.CommandServer), as ArduPilot answers:
every COMMAND_LONG/COMMAND_INT gets one COMMAND_ACK [GCS_Common.cpp handle_command_long/_int]."""

from __future__ import annotations

import math

from utm_gcs.protocol import CommandRequest, CommandResult, CommandServer, MavCodec, mavlink

GCS = MavCodec(255, 190)
TAKEOFF, ARM, LAND = mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_LAND


def _wire(msg: object) -> object:
    (decoded,) = GCS.decode(GCS.encode(msg))
    return decoded


def _long(command: int, *p: float, confirmation: int = 0) -> object:
    return _wire(mavlink.MAVLink_command_long_message(1, 1, command, confirmation, *(list(p) + [0.0] * (7 - len(p)))))


def test_requests_decode_both_messages_into_the_same_seven_numbers() -> None:
    seen: list[CommandRequest] = []
    server = CommandServer({TAKEOFF: lambda r: seen.append(r) or CommandResult.ACCEPTED})
    server.answer(_long(TAKEOFF, 0, 0, 0, 0, -35.36, 149.16, 30.0, confirmation=2), 1.5)
    as_int = mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, TAKEOFF, 0, 0,
                                                 0, 0, 0, 0, -353600000, 1491600000, 30.0)
    server.answer(_wire(as_int), 2.0)
    long_req, int_req = seen
    assert long_req.params[6] == 30.0 and not long_req.is_int and long_req.confirmation == 2
    assert long_req.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT and long_req.source == (255, 190)
    assert int_req.params[4:] == (-353600000.0, 1491600000.0, 30.0) and int_req.is_int and int_req.confirmation == 0
    assert int_req.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT and int_req.now == 2.0


def test_every_command_is_answered_unknown_unsupported_nan_denied() -> None:
    server = CommandServer({ARM: lambda r: CommandResult.ACCEPTED if int(r.params[0]) == 1 else CommandResult.FAILED})
    acks = [server.answer(_long(c, *p), 0.0) for c, p in ((ARM, (1.0,)), (ARM, (0.0,)), (ARM, (math.nan,)),
                                                          (LAND, ()))]
    assert [(a.command, a.result) for a in acks] == [
        (ARM, CommandResult.ACCEPTED), (ARM, CommandResult.FAILED), (ARM, CommandResult.DENIED),
        (LAND, CommandResult.UNSUPPORTED)]
    assert all((a.target_system, a.target_component) == (255, 190) for a in acks)
    assert server.answer(_wire(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)), 0.0) is None


def test_a_handler_that_answers_later_gets_no_ack_now_and_confirmation_is_honoured_on_request() -> None:
    runs: list[int] = []

    def land(r: CommandRequest) -> int | None:
        runs.append(r.confirmation)
        return None if len(runs) == 1 else CommandResult.ACCEPTED

    server = CommandServer({LAND: land}, honour_confirmation=True)
    assert server.answer(_long(LAND), 0.0) is None  # IN_PROGRESS work: the handler answers with ack() itself
    assert server.answer(_long(LAND, confirmation=1), 1.0).result == CommandResult.ACCEPTED
    repeat = server.answer(_long(LAND, confirmation=2), 2.0)  # same command and params: not run again
    assert repeat.result == CommandResult.ACCEPTED and runs == [0, 1]
    assert server.answer(_long(LAND, 1.0, confirmation=3), 3.0) is not None and runs == [0, 1, 3]  # other params
    plain = CommandServer({LAND: land})  # ArduPilot: a retry runs again
    plain.answer(_long(LAND), 0.0)
    plain.answer(_long(LAND, confirmation=1), 0.0)
    assert runs[-2:] == [0, 1]
