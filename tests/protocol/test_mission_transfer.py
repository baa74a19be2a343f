"""Mission transfer: a GCS-role and a vehicle-role machine over an in-memory link with a fake clock."""

from __future__ import annotations

import math

import numpy as np
import pytest
from memlink import Link

from utm_gcs.protocol import (
    MavCodec,
    MissionCancelled,
    MissionClearer,
    MissionDenied,
    MissionDownloader,
    MissionTransferError,
    MissionInvalid,
    MissionInvalidParam,
    MissionNoSpace,
    MissionResult,
    MissionServer,
    MissionStored,
    MissionTimeout,
    MissionUnsupported,
    MissionUnsupportedFrame,
    MissionUploader,
    TransferState,
    error_for_result,
    mavlink,
)
from utm_gcs.protocol import MissionItem as Item

HOME = Item.at(16, 47.3977, 8.5456, 488.0, frame=0)


def _mission(n: int) -> list[Item]:
    items = [Item.at(16, 0.0, 0.0, 0.0)]  # home slot
    items.append(Item(22, z=10.0))
    for k in range(n - 2):
        items.append(Item.at(16, 47.3977 + 1e-4 * k, 8.5456 + 1e-4 * (k % 3), 10.0 + k))
    return items


def _server(**kw: object) -> tuple[MissionServer, list[tuple[int, str]]]:
    texts: list[tuple[int, str]] = []
    server = MissionServer(1, home=HOME, statustext=lambda sev, text: texts.append((sev, text)), **kw)  # type: ignore[arg-type]
    return server, texts


def test_upload_then_download_round_trip() -> None:
    server, texts = _server()
    items = _mission(20)
    up = MissionUploader(1, items)
    up.start(0.0)
    Link(up, server).run()
    assert up.state is TransferState.DONE and up.error is None
    assert server.items == items[1:]
    assert server.pop_events() == [MissionStored(tuple(items[1:]))]
    assert (6, "Flight plan received") in texts

    down = MissionDownloader(1)
    down.start(0.0)
    link = Link(down, server)
    link.run()
    assert down.state is TransferState.DONE
    assert down.items[0] == HOME
    assert down.items[1:] == [it.normalised() for it in items[1:]]
    assert link.log[-1] == ("gcs", "MISSION_ACK")


def test_vehicle_requests_with_mission_request_40() -> None:
    server, _ = _server()
    up = MissionUploader(1, _mission(3))
    up.start(0.0)
    link = Link(up, server)
    link.run()
    assert ("vehicle", "MISSION_REQUEST") in link.log
    assert ("vehicle", "MISSION_REQUEST_INT") not in link.log


@pytest.mark.parametrize("seed", range(6))
def test_lossy_link_still_completes(seed: int) -> None:
    server, _ = _server()
    items = _mission(12)
    up = MissionUploader(1, items, retry_s=1.0, max_retries=20)
    up.start(0.0)
    Link(up, server, rng=np.random.default_rng(seed), drop=0.2, duplicate=0.2, reorder=0.3).run(until_s=300)
    assert up.state is TransferState.DONE, up.error
    assert server.items == items[1:]
    down = MissionDownloader(1, retry_s=1.0, max_retries=20)
    down.start(0.0)
    Link(down, server, rng=np.random.default_rng(seed + 100), drop=0.2, duplicate=0.2, reorder=0.3).run(300)
    assert down.state is TransferState.DONE
    assert down.items[1:] == items[1:]


def test_vehicle_re_requests_every_second_and_cancels_after_8_s() -> None:
    server, texts = _server()
    server.receive(_count_msg(3), 0.0)
    requests = [m.seq for m in server.pop_outgoing()]
    t = 0.0
    while t < 9.0:
        t += 0.1
        if (d := server.next_deadline()) is not None and t >= d:
            server.handle_timeout(t)
        requests += [getattr(m, "seq", None) for m in server.pop_outgoing() if m.get_type() == "MISSION_REQUEST"]
    assert 7 <= len(requests) <= 9 and set(requests) == {0}
    assert server.state is TransferState.IDLE
    assert (4, "Mission upload timeout") in texts


def test_vehicle_timeout_reaches_the_gcs_as_cancelled() -> None:
    server, _ = _server()
    up = MissionUploader(1, _mission(4))
    up.start(0.0)
    Link(up, server, drop=1.0).run(until_s=1.0)  # COUNT lost... then the link dies for the items
    server.receive(_count_msg(4), 1.0)
    t = 1.0
    while server.state is TransferState.RECEIVING:
        t += 0.5
        server.handle_timeout(t)
    acks = [m for m in server.pop_outgoing() if m.get_type() == "MISSION_ACK"]
    assert acks[-1].type == MissionResult.OPERATION_CANCELLED
    up2 = MissionUploader(1, _mission(4))
    up2.state = TransferState.SENDING
    (wire_ack,) = MavCodec(255, 190).decode(MavCodec(1, 1).encode(acks[-1]))
    up2.receive(wire_ack, t)
    assert isinstance(up2.error, MissionCancelled) and isinstance(up2.error, ConnectionAbortedError)


def _count_msg(n: int, src: tuple[int, int] = (255, 190)) -> mavlink.MAVLink_message:
    msg = mavlink.MAVLink_mission_count_message(1, 1, n, 0)
    codec = mavlink.MAVLink(None, *src)
    return mavlink.MAVLink(None).parse_buffer(msg.pack(codec))[0]  # type: ignore[index]


def _upload_one_bad(item: Item) -> MissionTransferError | None:
    server, _ = _server()
    up = MissionUploader(1, [HOME, Item(22, z=5.0), item])
    up.start(0.0)
    Link(up, server).run()
    assert up.state is TransferState.FAILED
    return up.error


@pytest.mark.parametrize(
    ("item", "error_type", "result"),
    [
        (Item(0), MissionInvalid, MissionResult.INVALID),
        (Item(1), MissionInvalid, MissionResult.INVALID),
        (Item(9999), MissionUnsupported, MissionResult.UNSUPPORTED),
        (Item.at(16, 47.0, 8.0, 10.0, frame=1), MissionUnsupportedFrame, MissionResult.UNSUPPORTED_FRAME),
        (Item.at(16, 47.0, 8.0, 10.0, param1=math.nan), MissionInvalidParam, MissionResult.INVALID_PARAM1),
        (Item.at(16, 47.0, 8.0, 10.0, param4=math.inf), MissionInvalidParam, MissionResult.INVALID_PARAM4),
        (Item(16, x=950_000_000, y=0, z=10.0), MissionInvalidParam, MissionResult.INVALID_PARAM5_X),
        (Item(16, x=0, y=1_900_000_000, z=10.0), MissionInvalidParam, MissionResult.INVALID_PARAM6_Y),
        (Item.at(16, 47.0, 8.0, math.nan), MissionInvalidParam, MissionResult.INVALID_PARAM7),
        (Item(177, param1=math.nan, param2=1), MissionInvalidParam, MissionResult.INVALID_PARAM1),
        # MissionItemProtocol_Waypoints::append_item: a DO_JUMP to item 0 or past the last item is ERROR
        (Item(177, param1=0, param2=1), MissionTransferError, MissionResult.ERROR),
        (Item(177, param1=3, param2=1), MissionTransferError, MissionResult.ERROR),  # the mission has items 0..2
    ],
)
def test_bad_items_end_the_upload_with_typed_errors(item: Item, error_type: type, result: MissionResult) -> None:
    error = _upload_one_bad(item)
    assert isinstance(error, error_type) and (isinstance(error, ValueError) or result is MissionResult.ERROR)
    assert error.result is result and error.origin == "upload"


def test_nan_yaw_is_accepted_on_waypoint_land_and_takeoff_and_a_jump_backwards_is_stored() -> None:
    """AP_Mission::sanity_check_params lets param4 (yaw) of NAV_WAYPOINT/LAND/TAKEOFF be NaN (a QGC .plan
    writes null there) and MissionItemProtocol_Waypoints stores a DO_JUMP to an item that exists."""
    server, _ = _server()
    items = [HOME, Item(22, z=5.0, param4=math.nan), Item.at(16, 47.0, 8.0, 10.0, param4=math.nan),
             Item(177, param1=2, param2=1), Item.at(21, 47.0, 8.0, 0.0, param4=math.nan)]
    up = MissionUploader(1, items)
    up.start(0.0)
    Link(up, server).run()
    assert up.state is TransferState.DONE, up.error
    assert [it.command for it in server.items] == [22, 16, 177, 21] and math.isnan(server.items[1].param4)


def test_no_space() -> None:
    server, texts = _server(capacity=5)
    up = MissionUploader(1, _mission(6))
    up.start(0.0)
    Link(up, server).run()
    assert isinstance(up.error, MissionNoSpace) and up.error.result is MissionResult.NO_SPACE
    assert (4, "Only 5 items are supported") in texts


def test_second_gcs_is_denied_during_an_upload() -> None:
    server, _ = _server()
    server.receive(_count_msg(3, (255, 190)), 0.0)
    server.pop_outgoing()
    server.receive(_count_msg(3, (246, 1)), 0.1)
    (ack,) = server.pop_outgoing()
    assert ack.type == MissionResult.DENIED and ack.target_system == 246
    down = MissionDownloader(1)
    down.start(0.2)
    Link(down, server).run(until_s=1.0)
    assert isinstance(down.error, MissionDenied)


def test_count_zero_and_clear_all() -> None:
    server, _ = _server()
    server.items = _mission(4)[1:]
    up = MissionUploader(1, [])
    up.start(0.0)
    Link(up, server).run()
    assert up.state is TransferState.DONE and server.items == []
    server.items = _mission(4)[1:]
    server.clear_locked = True
    clear = MissionClearer(1)
    clear.start(0.0)
    Link(clear, server).run()
    assert clear.error is not None and clear.error.result is MissionResult.ERROR and server.items
    server.clear_locked = False
    clear = MissionClearer(1)
    clear.start(0.0)
    Link(clear, server).run()
    assert clear.state is TransferState.DONE and server.items == []


def test_download_of_empty_mission_has_home_and_out_of_range_seq_is_invalid_sequence() -> None:
    server, _ = _server()
    down = MissionDownloader(1)
    down.start(0.0)
    Link(down, server).run()
    assert down.items == [HOME]
    req = mavlink.MAVLink_mission_request_int_message(1, 1, 5, 0)
    req._header = mavlink.MAVLink_header(req.id, srcSystem=255, srcComponent=190)
    server.receive(req, 0.0)
    ack, count = server.pop_outgoing()
    assert ack.type == MissionResult.INVALID_SEQUENCE and count.count == 1


def test_item_without_upload_gets_error_and_other_sysid_is_ignored() -> None:
    server, _ = _server()
    item = Item(16).to_item_int(1, 1, 0)
    item._header = mavlink.MAVLink_header(item.id, srcSystem=255, srcComponent=190)
    server.receive(item, 0.0)
    assert [m.type for m in server.pop_outgoing()] == [MissionResult.ERROR]
    other = Item(16).to_item_int(2, 1, 0)
    other._header = mavlink.MAVLink_header(other.id, srcSystem=255, srcComponent=190)
    server.receive(other, 0.0)
    assert server.pop_outgoing() == []


def test_gcs_gives_up_with_timeout_when_nobody_answers() -> None:
    server, _ = _server()
    up = MissionUploader(1, _mission(3), retry_s=1.0, max_retries=3)
    up.start(0.0)
    Link(up, server, drop=1.0).run()
    assert isinstance(up.error, MissionTimeout) and isinstance(up.error, TimeoutError)


@pytest.mark.parametrize("result", [r for r in MissionResult if r is not MissionResult.ACCEPTED])
def test_every_result_has_a_typed_error(result: MissionResult) -> None:
    error = error_for_result(result, "upload")
    assert isinstance(error, MissionTransferError) and error.result is result


def test_a_duplicated_last_request_whose_error_overtakes_the_accepted_does_not_fail_the_upload() -> None:
    """Issue 18: the vehicle's last MISSION_REQUEST arrives twice, the GCS sends the last item twice, the
    vehicle answers ACCEPTED and then ERROR for the copy (ArduPilot MissionItemProtocol::handle_mission_item:
    an item when not receiving is MAV_MISSION_ERROR), and the ACCEPTED is held back behind the ERROR."""
    from memlink import Fault

    server, _ = _server()
    items = _mission(5)
    up = MissionUploader(1, items)
    up.start(0.0)
    link = Link(up, server, faults=(Fault("vehicle", "MISSION_REQUEST", nth=len(items), action="duplicate"),
                                    Fault("vehicle", "MISSION_ACK", nth=1, action="delay", delay_s=0.5)))
    link.run()
    acks = [k for k in link.log if k == ("vehicle", "MISSION_ACK")]
    assert len(acks) == 2  # ACCEPTED (held) and ERROR: the stray copy really was answered
    assert up.state is TransferState.DONE and up.error is None
    assert server.items == items[1:]


def _from_vehicle(msg):
    """``msg`` as system 1 sent it."""
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=1, srcComponent=1)
    return msg


def test_an_error_for_an_upload_whose_last_item_went_once_still_fails() -> None:
    """The rule above is narrow: an ERROR to a last item sent once is the vehicle's verdict, once no
    ACCEPTED has followed it within ``settle_s`` (the link may have carried that item twice: below)."""
    items = _mission(3)
    up = MissionUploader(1, items, settle_s=0.3)
    up.start(0.0)
    for seq in range(len(items)):
        up.receive(_from_vehicle(mavlink.MAVLink_mission_request_int_message(255, 190, seq)), 0.1 * seq)
    assert up.all_sent
    ack = _from_vehicle(mavlink.MAVLink_mission_ack_message(255, 190, int(MissionResult.ERROR)))
    up.receive(ack, 1.0)
    assert up.state is TransferState.SENDING and up.next_deadline() == pytest.approx(1.3)
    up.handle_timeout(1.3)
    assert up.state is TransferState.FAILED and isinstance(up.error, MissionTransferError)
    assert up.error.result is MissionResult.ERROR
    now = MissionUploader(1, items, settle_s=0.0)  # no settling: at once
    now.start(0.0)
    for seq in range(len(items)):
        now.receive(_from_vehicle(mavlink.MAVLink_mission_request_int_message(255, 190, seq)), 0.1 * seq)
    now.receive(ack, 1.0)
    assert now.state is TransferState.FAILED


def test_a_last_item_the_link_carried_twice_whose_error_overtakes_the_accepted_does_not_fail_the_upload() -> None:
    """Seen through the lossy relay (issue 18): the GCS sent the last item once, the link duplicated it,
    the vehicle answered ACCEPTED and then ERROR for the copy, and the ERROR arrived first."""
    from memlink import Fault

    server, _ = _server()
    items = _mission(5)
    up = MissionUploader(1, items, settle_s=0.3)
    up.start(0.0)
    link = Link(up, server, faults=(Fault("gcs", "MISSION_ITEM_INT", nth=len(items), action="duplicate"),
                                    Fault("vehicle", "MISSION_ACK", nth=1, action="delay", delay_s=0.1)))
    link.run()
    assert link.log.count(("gcs", "MISSION_ITEM_INT")) == len(items) + 1  # sent once each, the last carried twice
    assert len([k for k in link.log if k == ("vehicle", "MISSION_ACK")]) == 2
    assert up.state is TransferState.DONE and up.error is None and server.items == items[1:]


def test_a_settling_error_stands_at_once_when_the_callers_deadline_comes() -> None:
    """The session lets a settling refusal be the answer at its own deadline (not a timeout): the
    uploader offers the same ``settling`` / ``settle_now`` as CommandSender."""
    items = _mission(2)
    up = MissionUploader(1, items, settle_s=5.0)
    up.start(0.0)
    for seq in range(len(items)):
        up.receive(_from_vehicle(mavlink.MAVLink_mission_request_int_message(255, 190, seq)), 0.1 * seq)
    assert not up.settling
    up.receive(_from_vehicle(mavlink.MAVLink_mission_ack_message(255, 190, int(MissionResult.ERROR))), 1.0)
    assert up.settling and not up.finished
    up.settle_now()
    assert up.state is TransferState.FAILED and up.error.result is MissionResult.ERROR and not up.settling
