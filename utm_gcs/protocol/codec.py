"""A sans-I/O wrapper around pymavlink's generated ardupilotmega codec (MAVLink 2).

pymavlink's ``MAVLink`` class parses bytes and packs messages without touching I/O, but it
returns ``None`` for "nothing yet", keeps partial frames between calls, and raises on some bad
frames and not others. :class:`MavCodec` gives one contract: a datagram in, a list of good messages
out (never None, never an exception); a message in, bytes out.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["MavCodec", "mavlink"]

_IGNORED_TYPES = ("BAD_DATA",)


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
    """

    def __init__(self, system_id: int, component_id: int, *, datagram_mode: bool = True) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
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
                self.bad_frames += 1
                continue
            out.append(msg)
        if self._datagram_mode:
            self._reset()
        return out

    def encode(self, msg: Any) -> bytes:
        """Pack ``msg`` as a MAVLink 2 frame with this endpoint's ids and the next sequence number."""
        return bytes(msg.pack(self._mav))

    def _reset(self) -> None:
        # pymavlink keeps the unparsed tail here; see MAVLink.parse_char.
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2
