"""MavCodec: datagrams in, lists of messages out, never None and never an exception."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from utm_gcs.protocol import LinkSigning, MavCodec, SigningCounts, mavlink, signing_timestamp


def _heartbeat_bytes(codec: MavCodec) -> bytes:
    return codec.encode(mavlink.MAVLink_heartbeat_message(2, 3, 81, 0, 3, 3))


def test_round_trip_is_mavlink2_with_source_ids() -> None:
    frame = _heartbeat_bytes(MavCodec(7, 1))
    assert frame[0] == 0xFD
    (msg,) = MavCodec(255, 190).decode(frame)
    assert (msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), msg.base_mode) == ("HEARTBEAT", 7, 1, 81)


def test_each_frame_carries_the_next_sequence_number_modulo_256() -> None:
    # the receiver counts lost frames from gaps in seq (MAVProxy's and QGC's link-quality figures)
    codec, reader = MavCodec(7, 1), MavCodec(255, 190)
    seqs = [reader.decode(_heartbeat_bytes(codec))[0].get_seq() for _ in range(300)]
    assert seqs == [k % 256 for k in range(300)]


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


# -- MAVLink 2 signing ----------------------------------------------------------------------------

KEY = bytes(range(32))
T0 = signing_timestamp(1_765_000_000.0)  # a fixed wall time: the codec never reads a clock


def _signed(system_id: int, key: bytes = KEY, timestamp: int = T0, **kw: Any) -> MavCodec:
    return MavCodec(system_id, 1, signing=LinkSigning(key, initial_timestamp=timestamp, **kw))


def test_signed_frames_carry_link_id_and_timestamp_and_pass_with_the_same_key() -> None:
    tx, rx = _signed(1, link_id=7), _signed(255)
    frames = [_heartbeat_bytes(tx) for _ in range(3)]
    assert all(f[2] & mavlink.MAVLINK_IFLAG_SIGNED for f in frames)
    assert frames[0][-13] == 7 and int.from_bytes(frames[0][-12:-6], "little") == T0
    assert int.from_bytes(frames[2][-12:-6], "little") == T0 + 2  # one tick per frame
    assert [len(rx.decode(f)) for f in frames] == [1, 1, 1]
    assert rx.signing is not None and rx.signing.counts == SigningCounts(3, 0, 0, 0)
    # and back the other way: both ends sign, both ends check
    assert [m.get_type() for m in _signed(1).decode(_heartbeat_bytes(rx))] == ["HEARTBEAT"]


def test_wrong_key_and_unsigned_frames_are_rejected_and_counted_apart_from_bad_frames() -> None:
    rx = _signed(255)
    assert rx.decode(_heartbeat_bytes(_signed(1, key=bytes(32)))) == []
    assert rx.decode(_heartbeat_bytes(MavCodec(1, 1))) == []
    assert rx.signing is not None and rx.signing.counts == SigningCounts(0, 1, 0, 2) and rx.bad_frames == 0
    # an unsigned codec still reads signed traffic (it does not check), as pymavlink does
    assert len(MavCodec(255, 190).decode(_heartbeat_bytes(_signed(1)))) == 1


def test_radio_status_may_arrive_unsigned_other_messages_may_not() -> None:
    rx, radio = _signed(255), MavCodec(51, 68)
    status = radio.encode(mavlink.MAVLink_radio_status_message(200, 190, 90, 80, 70, 0, 0))
    assert [m.get_type() for m in rx.decode(status)] == ["RADIO_STATUS"]
    assert rx.decode(_heartbeat_bytes(radio)) == []
    assert rx.signing is not None and rx.signing.counts == SigningCounts(0, 0, 1, 1)


def test_replayed_and_stale_timestamps_are_rejected() -> None:
    tx, rx = _signed(1), _signed(255)
    first, second = _heartbeat_bytes(tx), _heartbeat_bytes(tx)
    assert len(rx.decode(first)) == 1 and len(rx.decode(second)) == 1
    assert rx.decode(first) == [] and rx.decode(second) == []  # replays: timestamp not newer
    # a new stream more than a minute behind the receiver's clock is refused
    old = _signed(2, timestamp=T0 - 61 * 100_000)
    assert rx.decode(_heartbeat_bytes(old)) == []
    recent = _signed(3, timestamp=T0 - 30 * 100_000)
    assert len(rx.decode(_heartbeat_bytes(recent))) == 1
    assert rx.signing is not None and rx.signing.counts.rejected == 3


def test_a_forged_future_timestamp_does_not_lock_out_the_real_sender() -> None:
    rx, real = _signed(255), _signed(1)
    forged = _signed(1, key=bytes(32), timestamp=T0 + 10**9)
    assert rx.decode(_heartbeat_bytes(forged)) == []
    assert len(rx.decode(_heartbeat_bytes(real))) == 1


def test_signing_parameters_are_checked() -> None:
    with pytest.raises(ValueError, match="32 bytes, got 16"):
        LinkSigning(bytes(16))
    with pytest.raises(ValueError, match="link_id"):
        LinkSigning(KEY, link_id=256)
    assert signing_timestamp(1420070400.0 + 1.5) == 150_000 and signing_timestamp(0.0) == 0
