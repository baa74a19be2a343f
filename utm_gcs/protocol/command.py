"""Commands with acknowledgement (COMMAND_LONG / COMMAND_INT → COMMAND_ACK), sans-I/O.

Rules of this file:

* A :class:`CommandSender` sends one command to one (system, component) and waits for the
  COMMAND_ACK that names the same command id. It never reads a clock: ``start(now)``,
  ``receive(msg, now)``, ``next_deadline()`` and ``handle_timeout(now)`` drive it, and
  ``pop_outgoing()`` yields what to send.
* No ack within ``retry_s`` → the command is sent again with ``confirmation`` incremented (as
  MAVLink asks, so the vehicle can tell a retry from a new command), up to ``retries`` times;
  then :class:`CommandTimeout`. An IN_PROGRESS ack resets the wait without using a retry.
* Every final result other than ACCEPTED becomes a typed :class:`CommandError` that names the
  command and the result (``.command``, ``.result``) and how many times it was sent (``.attempts``).
* A refusal that answers a *retry* (``attempts > 1``) of a command that is not safe to repeat
  (NAV_TAKEOFF, MISSION_START, ...) is ambiguous: the first copy may have been executed and its ack
  lost, and the vehicle then refuses the copy (ArduCopter's takeoff: "can't takeoff again" when no
  longer landed, Copter::do_user_takeoff). Such an error says so (``.ambiguous``); the caller judges
  the outcome by the vehicle's state (altitude, mode), as MAVProxy's users do.
* A refusal is final only ``settle_s`` after it arrives: a link that duplicates datagrams can carry
  the command twice, the vehicle runs the first copy and refuses the second ("can't takeoff again"),
  and the two acks can arrive in either order. An ACCEPTED for the same command within that window
  means a copy was executed, and wins (nothing is sent meanwhile). ``settle_s=0`` (the default) takes
  the first final answer as it comes. (:class:`~utm_gcs.protocol.settle.Settling`, shared with the
  mission upload's last ERROR.)
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

from utm_gcs.protocol.codec import mavlink
from utm_gcs.protocol.errors import (CommandDenied, CommandError, CommandFailed, CommandRejected, CommandTimeout,
                                     CommandUnsupported, ProtocolError)
from utm_gcs.protocol.names import CommandResult, command_name, deg_e7
from utm_gcs.protocol.settle import Settling

__all__ = ["CommandResult", "CommandError", "CommandRejected", "CommandDenied", "CommandUnsupported",
           "CommandFailed", "CommandTimeout", "CommandSender", "CommandState", "command_name"]


_ERRORS = {CommandResult.TEMPORARILY_REJECTED: CommandRejected, CommandResult.CANCELLED: CommandRejected,
           CommandResult.DENIED: CommandDenied, CommandResult.UNSUPPORTED: CommandUnsupported,
           CommandResult.FAILED: CommandFailed}


class CommandState(enum.Enum):
    IDLE = "idle"
    WAITING = "waiting"
    DONE = "done"
    ERROR = "error"


@dataclass(frozen=True)
class _Spec:
    command: int
    params: tuple[float, float, float, float, float, float, float]
    use_int: bool
    frame: int


class CommandSender(Settling):
    """One command with ack, retries and deadline (see the module rules).

    Parameters
    ----------
    target_system, target_component : int
    command : int
        MAV_CMD id.
    params : up to 7 floats
        param1..param7. With ``use_int`` param5/param6 are latitude/longitude in degrees and are
        sent as × 1e7 integers (COMMAND_INT x/y).
    use_int : bool
        Send COMMAND_INT (needed for DO_REPOSITION and other positional commands on ArduPilot).
    frame : int
        COMMAND_INT frame (default 6, GLOBAL_RELATIVE_ALT_INT).
    retry_s, retries : float, int
        Resend after ``retry_s`` without an ack, at most ``retries`` times.
    settle_s : float
        How long a refusal waits for an ACCEPTED of a duplicated copy before it is final (module rules).
    """

    def __init__(self, target_system: int, target_component: int, command: int, *params: float,
                 use_int: bool = False, frame: int = 6, retry_s: float = 1.0, retries: int = 3,
                 settle_s: float = 0.0) -> None:
        if len(params) > 7:
            raise ValueError(f"{command_name(command)}: at most 7 params, got {len(params)}")
        if retry_s <= 0 or retries < 0 or not settle_s >= 0:
            raise ValueError("retry_s must be > 0, retries >= 0 and settle_s >= 0")
        p = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        self.target = (int(target_system), int(target_component))
        self.spec = _Spec(int(command), p, bool(use_int), int(frame))  # type: ignore[arg-type]
        self.retry_s = float(retry_s)
        self.retries = int(retries)
        self.settle_s = float(settle_s)
        self._refusal: CommandError | None = None  # a refusal waiting out settle_s (Settling)
        self.state = CommandState.IDLE
        self.result: CommandResult | None = None
        self.error: CommandError | None = None
        self.progress: int | None = None
        self._sent = 0
        self._deadline: float | None = None
        self._out: list[Any] = []

    # -- driving ----------------------------------------------------------------------------
    def start(self, now: float) -> None:
        if self.state is not CommandState.IDLE:
            raise ProtocolError(f"{command_name(self.spec.command)}: start() in state {self.state.value}")
        self.state = CommandState.WAITING
        self._send(now)

    def pop_outgoing(self) -> list[Any]:
        out, self._out = self._out, []
        return out

    def next_deadline(self) -> float | None:
        return self._deadline if self.state is CommandState.WAITING else None

    @property
    def finished(self) -> bool:
        return self.state in (CommandState.DONE, CommandState.ERROR)

    def receive(self, msg: Any, now: float) -> None:
        """Feed any message; only the matching COMMAND_ACK from the target changes the state."""
        if self.state is not CommandState.WAITING or msg.get_type() != "COMMAND_ACK":
            return
        if int(msg.command) != self.spec.command or msg.get_srcSystem() != self.target[0]:
            return
        result = _result(int(msg.result))
        if result is CommandResult.ACCEPTED:
            self.result = result
            self.state = CommandState.DONE
            self._refusal = self._deadline = None
            return
        if self._refusal is not None:
            return  # settling: only an ACCEPTED changes the outcome now
        if result is CommandResult.IN_PROGRESS:
            self.progress = int(getattr(msg, "progress", 0) or 0)
            self._deadline = now + self.retry_s * (self.retries + 1)
            return
        self.result = result
        refusal = _ERRORS.get(result, CommandFailed)(self.spec.command, result,  # type: ignore[arg-type]
                                                      attempts=self._sent)
        self._refuse(refusal, now)

    def handle_timeout(self, now: float) -> None:
        if self.state is not CommandState.WAITING or self._deadline is None or now < self._deadline:
            return
        if self._settled(now):
            return
        if self._sent > self.retries:
            self._fail(CommandTimeout(self.spec.command, None,
                                      f"{command_name(self.spec.command)}: no COMMAND_ACK after "
                                      f"{self._sent} attempt(s) {self.retry_s:g} s apart", attempts=self._sent))
            return
        self._send(now)

    # -- internals ----------------------------------------------------------------------------
    def _fail(self, error: CommandError) -> None:
        self.state = CommandState.ERROR
        self.error = error
        self._deadline = None

    def _send(self, now: float) -> None:
        s, (ts, tc) = self.spec, self.target
        p = s.params
        if s.use_int:
            msg = mavlink.MAVLink_command_int_message(ts, tc, s.frame, s.command, 0, 1, p[0], p[1], p[2], p[3],
                                                      deg_e7(p[4]), deg_e7(p[5]), p[6])
        else:
            msg = mavlink.MAVLink_command_long_message(ts, tc, s.command, min(self._sent, 255), *p)
        self._sent += 1
        self._out.append(msg)
        self._deadline = now + self.retry_s


def _result(value: int) -> CommandResult:
    try:
        return CommandResult(value)
    except ValueError:
        return CommandResult.FAILED
