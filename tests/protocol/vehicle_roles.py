"""Minimal vehicle-role counterparts for the GCS command and liveness machines (tests only).

vehicle_sim's autopilot answers commands inside a whole simulated vehicle (fleet arrays, modes,
parameters); :class:`CommandResponder` is the bare protocol behaviour on the same
:class:`~utm_gcs.protocol.CommandServer`, so a test can count executions and script IN_PROGRESS.
ArduPilot converts COMMAND_LONG to COMMAND_INT, which has no ``confirmation`` field, and runs it
again [libraries/GCS_MAVLink/GCS_Common.cpp handle_command_long, as summarised in docs/ardupilot.md
§6]: a retry after a lost ACK is executed twice. ``dedupe=True`` models a vehicle that honours
``confirmation`` instead: a repeat (confirmation > 0) of the command it last ran, with the same
params, gets the same result again without running it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from utm_gcs.protocol import CommandRequest, CommandServer, mavlink

ACCEPTED, IN_PROGRESS = 0, 5


@dataclass
class CommandResponder:
    """Answers COMMAND_LONG with COMMAND_ACK; ``results`` maps command id → MAV_RESULT (else ACCEPTED).

    ``slow`` maps command id → seconds of work: the vehicle answers IN_PROGRESS at once and every
    ``progress_every_s`` (progress 0..99), then the final result when the work is done.
    """

    own_system: int = 1
    results: dict[int, int] = field(default_factory=dict)
    slow: dict[int, float] = field(default_factory=dict)
    dedupe: bool = False
    progress_every_s: float = 0.5
    executed: list[tuple[int, int, float]] = field(default_factory=list)  # (command, confirmation, now)
    _out: list[Any] = field(default_factory=list)
    _work: dict[int, tuple[float, float, CommandRequest]] = field(default_factory=dict)  # cmd -> (start, next, req)

    def __post_init__(self) -> None:
        self._server = CommandServer({}, fallback=self._run, honour_confirmation=self.dedupe)

    def receive(self, msg: Any, now: float) -> None:
        if msg.get_type() != "COMMAND_LONG" or msg.target_system not in (0, self.own_system):
            return
        ack = self._server.answer(msg, now)
        if ack is not None:
            self._out.append(ack)

    def _run(self, req: CommandRequest) -> int | None:
        self.executed.append((req.command, req.confirmation, req.now))
        if req.command in self.slow:
            if req.command not in self._work:
                self._work[req.command] = (req.now, req.now + self.progress_every_s, req)
            self._out.append(CommandServer.ack(req, IN_PROGRESS, self._progress(req.command, req.now)))
            return None  # answered by handle_timeout when the work is done
        return self.results.get(req.command, ACCEPTED)

    def next_deadline(self) -> float | None:
        return min((w[1] for w in self._work.values()), default=None)

    def handle_timeout(self, now: float) -> None:
        for cmd, (start, due, req) in list(self._work.items()):
            if now < due:
                continue
            if now >= start + self.slow[cmd]:
                del self._work[cmd]
                self._out.append(CommandServer.ack(req, self.results.get(cmd, ACCEPTED), 100))
            else:
                self._work[cmd] = (start, due + self.progress_every_s, req)
                self._out.append(CommandServer.ack(req, IN_PROGRESS, self._progress(cmd, now)))

    def pop_outgoing(self) -> list[Any]:
        out, self._out = self._out, []
        return out

    def executions(self, command: int) -> int:
        return sum(1 for c, _, _ in self.executed if c == command)

    def _progress(self, cmd: int, now: float) -> int:
        return min(99, int(100 * (now - self._work[cmd][0]) / self.slow[cmd]))


@dataclass
class HeartbeatSource:
    """A vehicle whose clock runs ``time_scale`` × the link's: HEARTBEAT every ``period_s`` of its own
    time (from t = 0), ATTITUDE with its ``time_boot_ms`` every ``stream_s`` of link time if set;
    records when it hears the GCS's heartbeats."""

    own_system: int = 1
    period_s: float = 1.0
    time_scale: float = 1.0
    stream_s: float | None = None
    silent: bool = False
    booted_at: float = 0.0  # link time its time_boot_ms counts from
    heard: list[float] = field(default_factory=list)
    _next: float = 0.0
    _next_stream: float = 0.0
    _out: list[Any] = field(default_factory=list)

    def receive(self, msg: Any, now: float) -> None:
        if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 255:
            self.heard.append(now)

    def next_deadline(self) -> float:
        return self._next if self.stream_s is None else min(self._next, self._next_stream)

    def handle_timeout(self, now: float) -> None:
        if now >= self._next:
            while self._next <= now:
                self._next = round(self._next + self.period_s / self.time_scale, 9)
            if not self.silent:
                self._out.append(mavlink.MAVLink_heartbeat_message(2, 3, 81, 0, 3, 3))
        if self.stream_s is not None and now >= self._next_stream:
            self._next_stream = round(now + self.stream_s, 9)
            if not self.silent:
                self._out.append(
                    mavlink.MAVLink_attitude_message(
                        round((now - self.booted_at) * self.time_scale * 1e3), 0, 0, 0, 0, 0, 0
                    )
                )

    def pop_outgoing(self) -> list[Any]:
        out, self._out = self._out, []
        return out
