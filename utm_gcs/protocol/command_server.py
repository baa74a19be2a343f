"""The vehicle role of the command protocol (COMMAND_LONG / COMMAND_INT → COMMAND_ACK), sans-I/O.

:class:`CommandServer` answers each command with one COMMAND_ACK, as ArduPilot does
(``GCS_MAVLINK::handle_command_long`` / ``handle_command_int`` in libraries/GCS_MAVLink/GCS_Common.cpp
send the ack unconditionally, whatever the handler's MAV_RESULT):

* a command id without a handler goes to ``fallback``, or is UNSUPPORTED without one;
* a handler that raises ``ValueError`` or ``OverflowError`` (a NaN or infinite param where it needs a
  number: ``int(nan)`` raises) is answered DENIED instead of not at all;
* a handler may return None: it has started work that it answers later itself, with
  :meth:`CommandServer.ack` (IN_PROGRESS reports, then the final result).

Both messages give a handler the same seven numbers, as ArduPilot converts every COMMAND_LONG to a
COMMAND_INT before dispatch (``GCS_MAVLINK::try_command_long_as_command_int``): a COMMAND_INT's x and
y (degrees × 1e7 for a position) come as floats in params 5 and 6. ``frame`` is a COMMAND_INT's own;
a COMMAND_LONG has none and is given MAV_FRAME_GLOBAL_RELATIVE_ALT (``is_int`` tells them apart).
ArduPilot ignores ``confirmation`` and runs a retried command again; ``honour_confirmation=True``
answers a repeat (confirmation > 0) of the command it last ran, with the same params, with that
command's result, without running it.
Routing (target system and component) is the caller's.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from utm_gcs.protocol.codec import mavlink
from utm_gcs.protocol.names import CommandResult

__all__ = ["CommandRequest", "CommandServer"]


@dataclass(frozen=True, slots=True)
class CommandRequest:
    """One received command: ``params`` are param1..param7 (COMMAND_INT: param1..4, x, y, z)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int
    is_int: bool
    confirmation: int
    source: tuple[int, int]  # the sender's (system, component), to address the ack
    now: float

    @classmethod
    def from_message(cls, msg: Any, now: float) -> CommandRequest | None:
        """The request a COMMAND_LONG or COMMAND_INT carries, None for any other message."""
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            frame, is_int, confirmation = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, False, int(msg.confirmation)
        elif kind == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            frame, is_int, confirmation = int(msg.frame), True, 0
        else:
            return None
        return cls(int(msg.command), params, frame, is_int, confirmation, (msg.get_srcSystem(), msg.get_srcComponent()),
                   now)


Handler = Callable[[CommandRequest], "int | None"]


class CommandServer:
    """Answers commands through ``handlers`` (command id → handler returning a MAV_RESULT, or None if it
    answers later) and ``fallback`` for the other ids; see the module rules."""

    def __init__(self, handlers: Mapping[int, Handler], *, fallback: Handler | None = None,
                 honour_confirmation: bool = False) -> None:
        self.handlers = handlers
        self.fallback = fallback
        self.honour_confirmation = honour_confirmation
        self._last: tuple[int, tuple[float, ...], int] | None = None  # (command, params, result) last run

    def answer(self, msg: Any, now: float) -> Any | None:
        """The COMMAND_ACK for a COMMAND_LONG/COMMAND_INT (None for other messages, or when the handler
        will answer later)."""
        request = CommandRequest.from_message(msg, now)
        if request is None:
            return None
        last = self._last
        if (self.honour_confirmation and request.confirmation > 0 and last is not None
                and last[:2] == (request.command, request.params)):
            return self.ack(request, last[2])
        result = self.run(request)
        if result is None:
            return None
        self._last = (request.command, request.params, result)
        return self.ack(request, result)

    def run(self, request: CommandRequest) -> int | None:
        handler = self.handlers.get(request.command, self.fallback)
        if handler is None:
            return CommandResult.UNSUPPORTED
        try:
            return handler(request)
        except (ValueError, OverflowError):
            return CommandResult.DENIED

    @staticmethod
    def ack(request: CommandRequest, result: int, progress: int = 0) -> Any:
        return mavlink.MAVLink_command_ack_message(request.command, int(result), progress, 0, *request.source)
