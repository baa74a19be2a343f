"""MavCodec: datagrams in, lists of messages out, never None and never an exception."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from utm_gcs.protocol import MavCodec, mavlink


def _heartbeat_bytes(codec: MavCodec) -> bytes:
    return codec.encode(mavlink.MAVLink_heartbeat_message(2, 3, 81, 0, 3, 3))


def test_round_trip_is_mavlink2_with_source_ids() -> None:
    frame = _heartbeat_bytes(MavCodec(7, 1))
    assert frame[0] == 0xFD
    (msg,) = MavCodec(255, 190).decode(frame)
    assert (msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), msg.base_mode) == ("HEARTBEAT", 7, 1, 81)


def test_several_frames_in_one_datagram() -> None:
    frame = _heartbeat_bytes(MavCodec(1, 1))
    assert len(MavCodec(255, 190).decode(frame * 3)) == 3


def test_truncated_and_corrupt_frames_give_empty_lists_and_do_not_poison_the_next() -> None:
    sender, receiver = MavCodec(1, 1), MavCodec(255, 190)
    frame = _heartbeat_bytes(sender)
    corrupt = frame[:-1] + bytes([frame[-1] ^ 0xFF])
    assert receiver.decode(frame[:-4]) == []
    assert receiver.decode(corrupt) == []
    assert receiver.decode(b"") == []
    assert [m.get_type() for m in receiver.decode(frame)] == ["HEARTBEAT"]
    assert receiver.bad_frames >= 1


def test_stream_mode_joins_split_frames() -> None:
    frame = _heartbeat_bytes(MavCodec(1, 1))
    receiver = MavCodec(255, 190, datagram_mode=False)
    assert receiver.decode(frame[:5]) == []
    assert [m.get_type() for m in receiver.decode(frame[5:])] == ["HEARTBEAT"]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise(data: bytes) -> None:
    codec = MavCodec(255, 190)
    assert isinstance(codec.decode(data), list)
    assert [m.get_type() for m in codec.decode(_heartbeat_bytes(MavCodec(1, 1)))] == ["HEARTBEAT"]
