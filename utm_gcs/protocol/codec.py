"""A sans-I/O wrapper around pymavlink's generated ardupilotmega codec (MAVLink 2).

pymavlink's ``MAVLink`` class parses bytes and packs messages without touching I/O, but it
returns ``None`` for "nothing yet", keeps partial frames between calls, and raises on some bad
frames and not others. :class:`MavCodec` gives one contract: a datagram in, a list of good messages
out (never None, never an exception); a message in, bytes out.

MAVLink 2 signing (optional, one :class:`LinkSigning` per link, shared by every codec of that link)
uses pymavlink's own implementation: ``MAVLink.signing`` signs in ``pack`` and checks in ``decode``,
with pymavlink's ``allow_unsigned_callback(mav, msg_id) -> bool`` convention for the messages that
may arrive unsigned (by default RADIO_STATUS, which radios inject, as ArduPilot allows).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["LinkSigning", "MavCodec", "SigningCounts", "mavlink", "signing_timestamp"]

_IGNORED_TYPES = ("BAD_DATA",)
_REJECTED = "Invalid signature"  # pymavlink's BAD_DATA reason when signing refuses a frame
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the zero of MAVLink signing timestamps
ALLOW_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})


def signing_timestamp(unix_s: float) -> int:
    """A MAVLink signing timestamp (10 µs units since 2015-01-01 UTC) for a UNIX time in seconds."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


@dataclass(frozen=True)
class SigningCounts:
    """Signing outcomes on a link so far: ``rejected`` frames were dropped (bad signature, replayed
    or stale timestamp, or unsigned and not in ``allow_unsigned``); ``unsigned_accepted`` came in
    unsigned (or badly signed) but were allowed."""

    good: int
    bad_signature: int
    unsigned_accepted: int
    rejected: int


class LinkSigning:
    """MAVLink 2 signing state of one link: secret key, link id, timestamp, per-stream replay guard.

    Parameters
    ----------
    key : bytes
        The 32-byte secret key both ends share.
    link_id : int
        0..255, stamped on what this end signs (one per physical link).
    initial_timestamp : int
        First signing timestamp (see :func:`signing_timestamp`); the caller supplies the clock.
    allow_unsigned : iterable of message ids
        Messages accepted without a good signature (default RADIO_STATUS).
    """

    def __init__(self, key: bytes, *, link_id: int = 0, initial_timestamp: int = 0,
                 allow_unsigned: Iterable[int] = ALLOW_UNSIGNED) -> None:
        key = bytes(key)
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link_id must be 0..255, got {link_id}")
        if initial_timestamp < 0 or initial_timestamp >= 1 << 48:
            raise ValueError("initial_timestamp must fit in 48 bits")
        self.allow_unsigned = frozenset(int(m) for m in allow_unsigned)
        self.state = mavlink.MAVLinkSigning()
        self.state.secret_key = key
        self.state.link_id = int(link_id)
        self.state.timestamp = int(initial_timestamp)
        self.state.sign_outgoing = True
        self.state.allow_unsigned_callback = lambda _mav, msg_id: msg_id in self.allow_unsigned

    @property
    def timestamp(self) -> int:
        return int(self.state.timestamp)

    def advance(self, timestamp: int) -> None:
        """Move the signing clock forward to ``timestamp`` (never back), e.g. from wall time."""
        self.state.timestamp = max(self.state.timestamp, int(timestamp))

    @property
    def counts(self) -> SigningCounts:
        st = self.state
        return SigningCounts(st.goodsig_count, st.badsig_count, st.unsigned_count, st.reject_count)


class _MAVLink(mavlink.MAVLink):  # type: ignore[misc]
    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        # pymavlink records a stream's timestamp before it checks the hash, so one forged frame with
        # a future timestamp would lock the real sender out; keep the record only for good frames.
        stream = (msgbuf[-13], srcSystem, srcComponent)
        known = self.signing.stream_timestamps.get(stream)
        ok = bool(super().check_signature(msgbuf, srcSystem, srcComponent))
        if not ok:
            if known is None:
                self.signing.stream_timestamps.pop(stream, None)
            else:
                self.signing.stream_timestamps[stream] = known
        return ok


class MavCodec:
    """Encoder/decoder for one MAVLink link endpoint.

    Parameters
    ----------
    system_id, component_id : int
        Source ids stamped on every packed message.
    datagram_mode : bool
        If True (UDP), bytes left over at the end of a datagram are discarded, so a truncated
        frame never glues itself onto the next datagram. If False (TCP), partial frames are kept
        until the rest arrives.
    signing : LinkSigning or None
        Sign everything packed here and drop incoming frames that fail the check (counted in
        ``signing.counts.rejected``, not in ``bad_frames``). None: no signing, and signed frames
        are accepted without a check, as pymavlink does.
    """

    def __init__(self, system_id: int, component_id: int, *, datagram_mode: bool = True,
                 signing: LinkSigning | None = None) -> None:
        self._mav = _MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        if signing is not None:
            self._mav.signing = signing.state
        self.signing = signing
        self._datagram_mode = datagram_mode
        self.bad_frames = 0

    @property
    def system_id(self) -> int:
        return int(self._mav.srcSystem)

    def decode(self, data: bytes) -> list[Any]:
        """Parse ``data``; return the well-formed, known messages in order (possibly empty)."""
        out: list[Any] = []
        try:
            parsed = self._mav.parse_buffer(data) or []
        except (mavlink.MAVError, struct.error, ValueError, IndexError, TypeError, OverflowError):
            self.bad_frames += 1
            self._reset()
            return out
        for msg in parsed:
            kind = msg.get_type()
            if kind in _IGNORED_TYPES or kind.startswith("UNKNOWN_"):
                if getattr(msg, "reason", None) != _REJECTED:
                    self.bad_frames += 1
                continue
            out.append(msg)
        if self._datagram_mode:
            self._reset()
        return out

    def encode(self, msg: Any) -> bytes:
        """Pack ``msg`` as a MAVLink 2 frame with this endpoint's ids and the next sequence number."""
        frame = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256  # pymavlink counts in MAVLink.send, which we do not call
        return frame

    def _reset(self) -> None:
        # pymavlink keeps the unparsed tail here; see MAVLink.parse_char.
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2
