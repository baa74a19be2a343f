"""MAVLink 2 signing through MavlinkConnection: a real UDP round trip on 127.0.0.1, and the key text.

vehicle_sim does not sign, so both ends here are MavlinkConnections (udpin and udpout).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from utm_gcs.io.connection import IoTimeout, MavlinkConnection, parse_signing_key
from utm_gcs.protocol import SigningCounts, mavlink

KEY = hashlib.sha256(b"utm-gcs test passphrase").digest()


def _heartbeat() -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)


async def _next_heartbeat(conn: MavlinkConnection, timeout: float = 2.0) -> mavlink.MAVLink_message:
    while True:
        msg = await conn.recv(timeout=timeout)
        if msg.get_type() == "HEARTBEAT":
            return msg


@pytest.mark.integration
async def test_signed_udp_round_trip_and_unsigned_or_wrong_key_peers_are_dropped() -> None:
    async with MavlinkConnection("udpin:127.0.0.1:0", system_id=1, component_id=1, signing_key=KEY) as vehicle:
        port = vehicle.local_address[1]
        async with MavlinkConnection(f"udpout:127.0.0.1:{port}", signing_key=KEY, signing_link_id=3) as gcs:
            gcs.send(_heartbeat())
            heard = await _next_heartbeat(vehicle)
            assert heard.get_srcSystem() == 255 and heard.get_signed() and heard.get_link_id() == 3
            vehicle.send(mavlink.MAVLink_command_ack_message(400, 0), target_system=255)
            ack = await gcs.recv(timeout=2.0)
            assert ack.get_type() == "COMMAND_ACK" and ack.get_signed()
            assert gcs.signing_counts == SigningCounts(1, 0, 0, 0)

        async with MavlinkConnection(f"udpout:127.0.0.1:{port}", system_id=254) as unsigned, \
                MavlinkConnection(f"udpout:127.0.0.1:{port}", system_id=253, signing_key=bytes(32)) as wrong:
            unsigned.send(_heartbeat())
            wrong.send(_heartbeat())
            unsigned.send(mavlink.MAVLink_radio_status_message(200, 190, 90, 80, 70, 0, 0))  # allowed unsigned
            msg = await vehicle.recv(timeout=2.0)
            assert msg.get_type() == "RADIO_STATUS" and msg.get_srcSystem() == 254
            with pytest.raises(IoTimeout):
                await vehicle.recv(timeout=0.3)
        assert vehicle.signing_counts == SigningCounts(good=1, bad_signature=1, unsigned_accepted=1, rejected=2)
        assert vehicle.systems == [255, 254]  # the rejected frames taught the connection no address


@pytest.mark.integration
async def test_a_connection_without_a_key_reads_signed_traffic_unchecked() -> None:
    async with MavlinkConnection("udpin:127.0.0.1:0", system_id=1, component_id=1) as plain:
        async with MavlinkConnection(f"udpout:127.0.0.1:{plain.local_address[1]}", signing_key=KEY) as signed:
            signed.send(_heartbeat())
            frame = (await _next_heartbeat(plain)).get_msgbuf()
            assert (
                frame[2] & mavlink.MAVLINK_IFLAG_SIGNED and len(frame) == 10 + 9 + 2 + 13
            )  # header, payload, crc, signature
        assert plain.signing_counts is None


def test_signing_key_text_forms(tmp_path: Path) -> None:
    hexkey = KEY.hex()
    assert parse_signing_key(hexkey) == KEY and parse_signing_key(hexkey.upper() + "\n") == KEY
    (tmp_path / "key.hex").write_text(hexkey + "\n")
    (tmp_path / "key.bin").write_bytes(KEY)
    assert parse_signing_key(f"@{tmp_path / 'key.hex'}") == KEY
    assert parse_signing_key(f"@{tmp_path / 'key.bin'}") == KEY


@pytest.mark.parametrize(("text", "message"), [
    ("abcd", "64 hex digits"),
    ("zz" * 32, "64 hex digits"),
    ("@/nonexistent/key", "No such file"),
])
def test_bad_signing_keys_say_why(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_signing_key(text)


def test_a_key_file_of_the_wrong_size_says_so(tmp_path: Path) -> None:
    (tmp_path / "short").write_bytes(b"\x00\xff" * 5)
    with pytest.raises(ValueError, match="32 raw bytes or 64 hex digits, got 10 bytes"):
        parse_signing_key(f"@{tmp_path / 'short'}")


def test_the_connection_refuses_a_short_key() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        MavlinkConnection("udpin:127.0.0.1:0", signing_key=b"short")
