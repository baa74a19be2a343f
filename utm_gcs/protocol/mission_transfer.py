"""Mission transfer (MAVLink mission protocol, mission_type 0) in both roles, sans-I/O.

Rules of this file:

- Every machine takes ``receive(msg, now)`` with an already-decoded pymavlink message and
  ``handle_timeout(now)`` when ``next_deadline()`` has passed. Nothing reads a clock or a socket.
- Replies are queued; the caller takes them with ``pop_outgoing()`` and packs/sends them.
- Which messages a machine reacts to in which state is a table, ``_TABLE``: (state, message type)
  → handler name. Pairs not in the table are ignored, because on a shared MAVLink link most
  traffic belongs to somebody else (telemetry, other transfers); this is what ArduPilot does.

The vehicle role (:class:`MissionServer`) follows ArduPilot's MissionItemProtocol: MISSION_COUNT
truncates and starts requesting items with MISSION_REQUEST (id 40), re-requests after 1 s without
an item, and cancels after 8 s with OPERATION_CANCELLED. Item 0 is home: dropped on upload and
reported from the current home on download. The GCS roles (:class:`MissionUploader`,
:class:`MissionDownloader`, :class:`MissionClearer`) retry their own requests and end in DONE or
FAILED with a typed :class:`~utm_gcs.protocol.errors.MissionTransferError`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from utm_gcs.protocol.codec import mavlink
from utm_gcs.protocol.errors import MissionTimeout, MissionTransferError, error_for_result
from utm_gcs.protocol.names import MissionResult
from utm_gcs.protocol.settle import Settling
from utm_gcs.protocol.mission_items import GLOBAL_FRAMES, MissionItem

__all__ = [
    "MissionCleared",
    "MissionClearer",
    "MissionDownloader",
    "MissionServer",
    "MissionStored",
    "MissionUploader",
    "TransferState",
    "validate_item",
]

MISSION_TYPE_MISSION = 0
MISSION_TYPE_ALL = 255

# Commands with a location (x/y/z are lat/lon/alt; the frame is checked).
_POSITIONAL = frozenset({16, 17, 18, 19, 20, 21, 22, 31, 82, 94, 179, 189, 195, 201})
# Commands the vehicle stores; everything else gets MAV_MISSION_UNSUPPORTED.
_SUPPORTED = _POSITIONAL | frozenset({92, 93, 112, 113, 114, 115, 176, 177, 178, 181, 183, 184, 203, 205, 206,
                                      211, 212, 218, 222, 223, 2000, 2001, 2003, 2004, 3000})
# Params that may be NaN, by command (AP_Mission::sanity_check_params; 0-based: 3 is param4).
_NAN_PARAMS_OK = {16: (3,), 21: (3,), 22: (3,)}
_DO_JUMP = 177


class TransferState(enum.Enum):
    IDLE = "idle"
    RECEIVING = "receiving"  # vehicle: upload in progress
    SENDING = "sending"  # GCS: upload in progress
    FETCHING = "fetching"  # GCS: download in progress
    CLEARING = "clearing"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class MissionStored:
    """Vehicle-role event: a complete upload was accepted. ``items`` excludes home."""

    items: tuple[MissionItem, ...]


@dataclass(frozen=True, slots=True)
class MissionCleared:
    """Vehicle-role event: the mission was cleared (MISSION_CLEAR_ALL or a count of 0)."""


def validate_item(item: MissionItem, count: int | None = None) -> MissionResult:
    """The MISSION_ACK code ArduPilot gives this item on upload (ACCEPTED if it is stored), in a
    mission of ``count`` items (home included) when known.

    As AP_Mission::sanity_check_params: a NaN param is refused (INVALID_PARAMn) except param4 (yaw)
    of NAV_WAYPOINT, NAV_LAND and NAV_TAKEOFF (QGroundControl writes ``null`` there); an infinite
    one always. As MissionItemProtocol_Waypoints::replace_item /
    append_item: a DO_JUMP to item 0 or beyond the mission's last item is MAV_MISSION_ERROR."""
    if item.command in (0, 1):
        return MissionResult.INVALID
    if item.command not in _SUPPORTED:
        return MissionResult.UNSUPPORTED
    nan_ok = _NAN_PARAMS_OK.get(item.command, ())
    for k, value in enumerate(item.params()):
        if math.isinf(value) or (math.isnan(value) and k not in nan_ok):
            return MissionResult(MissionResult.INVALID_PARAM1 + k)
    if item.command == _DO_JUMP and (int(item.param1) == 0 or (count is not None and int(item.param1) >= count)):
        return MissionResult.ERROR
    if item.command in _POSITIONAL:
        if item.frame not in GLOBAL_FRAMES:
            return MissionResult.UNSUPPORTED_FRAME
        if abs(item.x) > 900_000_000:
            return MissionResult.INVALID_PARAM5_X
        if abs(item.y) > 1_800_000_000:
            return MissionResult.INVALID_PARAM6_Y
        if not math.isfinite(item.z) or abs(item.z) > 83_000.0:
            return MissionResult.INVALID_PARAM7
    elif not math.isfinite(item.z):
        return MissionResult.INVALID_PARAM7
    return MissionResult.ACCEPTED


class _Machine:
    """Outgoing queue, table dispatch and the peer filter shared by every role."""

    _TABLE: dict[tuple[TransferState, str], str] = {}

    def __init__(self, own_system: int, own_component: int) -> None:
        self.own_system = own_system
        self.own_component = own_component
        self.state = TransferState.IDLE
        self._outgoing: list[Any] = []
        self._deadline: float | None = None

    def pop_outgoing(self) -> list[Any]:
        out, self._outgoing = self._outgoing, []
        return out

    def next_deadline(self) -> float | None:
        return self._deadline

    def _addressed_to_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.own_system) and tc in (0, self.own_component)

    def _accepts_peer(self, msg: Any) -> bool:
        return True

    def receive(self, msg: Any, now: float) -> None:
        """Feed one decoded message; replies go to the outgoing queue."""
        handler = self._TABLE.get((self.state, msg.get_type()))
        if handler is None or not self._addressed_to_me(msg) or not self._accepts_peer(msg):
            return
        if getattr(msg, "mission_type", 0) not in (MISSION_TYPE_MISSION, MISSION_TYPE_ALL):
            self._reject_mission_type(msg)
            return
        getattr(self, handler)(msg, now)

    def _reject_mission_type(self, msg: Any) -> None:
        """Fence and rally transfers are not implemented; the vehicle role answers UNSUPPORTED."""


# --------------------------------------------------------------------------------------------
# Vehicle role
# --------------------------------------------------------------------------------------------


class MissionServer(_Machine):
    """The vehicle side: stores the mission, answers uploads, downloads and clears.

    Parameters
    ----------
    own_system, own_component : int
        The vehicle's ids (the component is 1, the autopilot).
    home : MissionItem
        Reported as item 0 on download; update it with :meth:`set_home`.
    capacity : int
        Maximum item count including home (ArduPilot SITL stores about 650).
    request_retry_s, upload_timeout_s : float
        1 s and 8 s in ArduPilot.
    """

    _TABLE = {
        (TransferState.IDLE, "MISSION_COUNT"): "_on_count",
        (TransferState.RECEIVING, "MISSION_COUNT"): "_on_count",
        (TransferState.IDLE, "MISSION_ITEM_INT"): "_on_item_idle",
        (TransferState.IDLE, "MISSION_ITEM"): "_on_item_idle",
        (TransferState.RECEIVING, "MISSION_ITEM_INT"): "_on_item",
        (TransferState.RECEIVING, "MISSION_ITEM"): "_on_item",
        (TransferState.IDLE, "MISSION_REQUEST_LIST"): "_on_request_list",
        (TransferState.RECEIVING, "MISSION_REQUEST_LIST"): "_deny",
        (TransferState.IDLE, "MISSION_REQUEST_INT"): "_on_request",
        (TransferState.IDLE, "MISSION_REQUEST"): "_on_request",
        (TransferState.RECEIVING, "MISSION_REQUEST_INT"): "_deny",
        (TransferState.RECEIVING, "MISSION_REQUEST"): "_deny",
        (TransferState.IDLE, "MISSION_CLEAR_ALL"): "_on_clear",
        (TransferState.RECEIVING, "MISSION_CLEAR_ALL"): "_on_clear",
    }

    def __init__(self, own_system: int, own_component: int = 1, *, home: MissionItem, capacity: int = 650,
                 request_retry_s: float = 1.0, upload_timeout_s: float = 8.0,
                 statustext: Callable[[int, str], None] | None = None) -> None:
        super().__init__(own_system, own_component)
        self.home = home
        self.items: list[MissionItem] = []
        self.capacity = capacity
        self.request_retry_s = request_retry_s
        self.upload_timeout_s = upload_timeout_s
        self.clear_locked = False  # set by the autopilot while armed with the mission running
        self._statustext = statustext or (lambda severity, text: None)
        self._events: list[MissionStored | MissionCleared] = []
        self._peer = (0, 0)
        self._count = 0
        self._next_seq = 0
        self._pending: list[MissionItem] = []
        self._last_item_s = 0.0
        self._last_request_s = 0.0
        self._warned_float_item = False
        self._warned_float_request = False

    def set_home(self, home: MissionItem) -> None:
        self.home = home

    @property
    def count(self) -> int:
        """Item count including home, as MISSION_COUNT reports it."""
        return len(self.items) + 1

    def pop_events(self) -> list[MissionStored | MissionCleared]:
        out, self._events = self._events, []
        return out

    def _ack(self, sysid: int, compid: int, result: MissionResult) -> None:
        self._outgoing.append(mavlink.MAVLink_mission_ack_message(sysid, compid, int(result), MISSION_TYPE_MISSION))

    def _reply(self, msg: Any, result: MissionResult) -> None:
        self._ack(msg.get_srcSystem(), msg.get_srcComponent(), result)

    def _reject_mission_type(self, msg: Any) -> None:
        self._outgoing.append(mavlink.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), int(MissionResult.UNSUPPORTED), int(msg.mission_type)))

    def _deny(self, msg: Any, now: float) -> None:
        self._reply(msg, MissionResult.DENIED)

    def _request(self, now: float) -> None:
        self._outgoing.append(mavlink.MAVLink_mission_request_message(
            self._peer[0], self._peer[1], self._next_seq, MISSION_TYPE_MISSION))
        self._last_request_s = now
        self._deadline = min(now + self.request_retry_s, self._last_item_s + self.upload_timeout_s)

    def _finish_upload(self) -> None:
        self.state = TransferState.IDLE
        self._deadline = None
        self._pending = []

    def _on_count(self, msg: Any, now: float) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.state is TransferState.RECEIVING and peer != self._peer:
            self._reply(msg, MissionResult.DENIED)
            return
        count = int(msg.count)
        if count > self.capacity:
            self._reply(msg, MissionResult.NO_SPACE)
            self._statustext(4, f"Only {self.capacity} items are supported")
            self._finish_upload()
            return
        # ArduPilot truncates the stored mission to the new count straight away.
        del self.items[max(count - 1, 0):]
        if count == 0:
            self._finish_upload()
            self._events.append(MissionCleared())
            self._reply(msg, MissionResult.ACCEPTED)
            return
        self.state = TransferState.RECEIVING
        self._peer, self._count, self._next_seq = peer, count, 0
        self._pending = []
        self._last_item_s = now
        self._request(now)

    def _on_item_idle(self, msg: Any, now: float) -> None:
        # current = 2/3 ("fly to here") is guided-mode business, answered by the autopilot.
        if int(msg.current) in (2, 3):
            return
        self._reply(msg, MissionResult.ERROR)

    def _on_item(self, msg: Any, now: float) -> None:
        if msg.get_type() == "MISSION_ITEM" and not self._warned_float_item:
            self._warned_float_item = True
            self._statustext(4, "got MISSION_ITEM; GCS should send MISSION_ITEM_INT")
        if int(msg.seq) != self._next_seq:
            self._reply(msg, MissionResult.INVALID_SEQUENCE)
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self._peer:
            self._reply(msg, MissionResult.DENIED)
            return
        item = MissionItem.from_message(msg)
        result = MissionResult.ACCEPTED if self._next_seq == 0 else validate_item(item, self._count)
        if result is not MissionResult.ACCEPTED:
            self._reply(msg, result)
            self._finish_upload()
            return
        if self._next_seq > 0:
            self._pending.append(item)
        self._next_seq += 1
        self._last_item_s = now
        if self._next_seq < self._count:
            self._request(now)
            return
        self.items = list(self._pending)
        self._finish_upload()
        self._statustext(6, "Flight plan received")
        self._reply(msg, MissionResult.ACCEPTED)
        self._events.append(MissionStored(tuple(self.items)))

    def _on_request_list(self, msg: Any, now: float) -> None:
        self._outgoing.append(mavlink.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), self.count, MISSION_TYPE_MISSION))

    def _item_at(self, seq: int) -> MissionItem | None:
        if seq == 0:
            return self.home
        if 0 < seq < self.count:
            return self.items[seq - 1].normalised()
        return None

    def _on_request(self, msg: Any, now: float) -> None:
        seq = int(msg.seq)
        item = self._item_at(seq)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if item is None:
            self._reply(msg, MissionResult.INVALID_SEQUENCE)
            self._on_request_list(msg, now)
            return
        if msg.get_type() == "MISSION_REQUEST":
            if not self._warned_float_request:
                self._warned_float_request = True
                self._statustext(4, "got MISSION_REQUEST; use MISSION_REQUEST_INT!")
            self._outgoing.append(item.to_item_float(src[0], src[1], seq))
        else:
            self._outgoing.append(item.to_item_int(src[0], src[1], seq))

    def _on_clear(self, msg: Any, now: float) -> None:
        if self.state is TransferState.RECEIVING or self.clear_locked:
            self._reply(msg, MissionResult.ERROR)
            return
        self.items = []
        self._events.append(MissionCleared())
        self._reply(msg, MissionResult.ACCEPTED)

    def handle_timeout(self, now: float) -> None:
        if self.state is not TransferState.RECEIVING or self._deadline is None or now < self._deadline:
            return
        if now - self._last_item_s >= self.upload_timeout_s:
            self._statustext(4, "Mission upload timeout")
            self._ack(self._peer[0], self._peer[1], MissionResult.OPERATION_CANCELLED)
            self._finish_upload()
            return
        self._request(now)


# --------------------------------------------------------------------------------------------
# GCS roles
# --------------------------------------------------------------------------------------------


class _GcsMachine(_Machine):
    """A GCS-side transfer with one vehicle: retries, and DONE/FAILED with ``error``."""

    origin = ""

    def __init__(self, target_system: int, target_component: int = 1, *, own_system: int = 255,
                 own_component: int = 190, retry_s: float = 1.5, max_retries: int = 10) -> None:
        super().__init__(own_system, own_component)
        self.target_system = target_system
        self.target_component = target_component
        self.retry_s = retry_s
        self.max_retries = max_retries
        self.error: MissionTransferError | None = None
        self._retries = 0
        self._last_sent: Any = None

    @property
    def finished(self) -> bool:
        return self.state in (TransferState.DONE, TransferState.FAILED)

    def _accepts_peer(self, msg: Any) -> bool:
        return msg.get_srcSystem() == self.target_system

    def _send(self, msg: Any, now: float, *, fresh: bool = True) -> None:
        if fresh:
            self._retries = 0
        self._last_sent = msg
        self._outgoing.append(msg)
        self._deadline = now + self.retry_s

    def _fail(self, error: MissionTransferError) -> None:
        self.state = TransferState.FAILED
        self.error = error
        self._deadline = None

    def _done(self) -> None:
        self.state = TransferState.DONE
        self._deadline = None

    def _on_ack(self, msg: Any, now: float) -> None:
        result = MissionResult(msg.type) if msg.type in MissionResult._value2member_map_ else MissionResult.ERROR
        if result is MissionResult.ACCEPTED:
            self._on_accepted(now)
        elif result is not MissionResult.INVALID_SEQUENCE:
            self._fail(error_for_result(result, self.origin))

    def _on_accepted(self, now: float) -> None:
        self._done()

    def handle_timeout(self, now: float) -> None:
        if self.finished or self._deadline is None or now < self._deadline:
            return
        if self._retries >= self.max_retries or self._last_sent is None:
            self._fail(MissionTimeout(f"mission {self.origin}: no answer from system {self.target_system}",
                                      origin=self.origin))
            return
        self._retries += 1
        self._send(self._last_sent, now, fresh=False)


class MissionUploader(_GcsMachine, Settling):
    """Upload ``items`` (the full wire list: item 0 is the home slot, any placeholder)."""

    origin = "upload"
    _TABLE = {
        (TransferState.SENDING, "MISSION_REQUEST"): "_on_request",
        (TransferState.SENDING, "MISSION_REQUEST_INT"): "_on_request",
        (TransferState.SENDING, "MISSION_ACK"): "_on_ack",
    }

    def __init__(self, target_system: int, items: Sequence[MissionItem], target_component: int = 1, *,
                 settle_s: float = 0.3, **options: Any) -> None:
        super().__init__(target_system, target_component, **options)
        self.items = tuple(items)
        self.settle_s = float(settle_s)
        self._highest_sent = -1
        self._last_sends = 0  # times the last item went out (a duplicated MISSION_REQUEST sends it twice)
        self._refusal: MissionTransferError | None = None  # an ERROR after the last item, settling (Settling)

    def start(self, now: float) -> None:
        self.state = TransferState.SENDING
        self._send(mavlink.MAVLink_mission_count_message(
            self.target_system, self.target_component, len(self.items), MISSION_TYPE_MISSION), now)

    def _on_request(self, msg: Any, now: float) -> None:
        seq = int(msg.seq)
        if not 0 <= seq < len(self.items):
            self._fail(error_for_result(MissionResult.INVALID_SEQUENCE, self.origin))
            return
        self._highest_sent = max(self._highest_sent, seq)
        self._last_sends += seq == len(self.items) - 1
        self._send(self.items[seq].to_item_int(self.target_system, self.target_component, seq), now)
        # The vehicle drives an upload; only its silence is our timeout, so wait longer than its 8 s.
        # After the last item its MISSION_ACK comes at once: wait less, and let the caller re-upload
        # (ArduPilot answers a repeated last item with ERROR, so that cannot recover a lost ACK).
        last = seq == len(self.items) - 1
        self._deadline = now + (2 * self.retry_s if last else max(self.retry_s * self.max_retries, 9.0))
        self._retries = self.max_retries

    @property
    def all_sent(self) -> bool:
        """Every item went out: a timeout now means the final MISSION_ACK was lost (or never sent)."""
        return self._highest_sent == len(self.items) - 1

    def _on_ack(self, msg: Any, now: float) -> None:
        if msg.type == MissionResult.ERROR and self.all_sent:
            # An ERROR after the last item may answer a second copy of it, sent when the vehicle was no
            # longer receiving (ArduPilot MissionItemProtocol::handle_mission_item), and overtake the
            # ACCEPTED. Sent twice by us (a duplicated MISSION_REQUEST): it says nothing of the upload, so
            # wait for the ACCEPTED (a timeout lets the caller upload afresh to learn the outcome). Sent
            # once (the link may still have carried it twice): it stands if no ACCEPTED follows in settle_s.
            if self._last_sends == 1:
                self._refuse(error_for_result(MissionResult.ERROR, self.origin), now)
            return
        super()._on_ack(msg, now)

    def handle_timeout(self, now: float) -> None:
        if not self._settled(now):
            super().handle_timeout(now)

    def _on_accepted(self, now: float) -> None:
        if self._highest_sent == len(self.items) - 1 or not self.items:
            self._done()
        else:
            self._fail(error_for_result(MissionResult.ERROR, self.origin))


class MissionDownloader(_GcsMachine):
    """Download the mission; ``items`` holds the full list (item 0 is home) once DONE."""

    origin = "download"
    _TABLE = {
        (TransferState.FETCHING, "MISSION_COUNT"): "_on_count",
        (TransferState.FETCHING, "MISSION_ITEM_INT"): "_on_item",
        (TransferState.FETCHING, "MISSION_ACK"): "_on_ack",
    }

    def __init__(self, target_system: int, target_component: int = 1, **options: Any) -> None:
        super().__init__(target_system, target_component, **options)
        self.items: list[MissionItem] = []
        self._count: int | None = None

    def start(self, now: float) -> None:
        self.state = TransferState.FETCHING
        self._send(mavlink.MAVLink_mission_request_list_message(
            self.target_system, self.target_component, MISSION_TYPE_MISSION), now)

    def _request(self, now: float) -> None:
        self._send(mavlink.MAVLink_mission_request_int_message(
            self.target_system, self.target_component, len(self.items), MISSION_TYPE_MISSION), now)

    def _on_count(self, msg: Any, now: float) -> None:
        if self._count is not None:
            return  # a duplicate, or the vehicle's answer to an out-of-range request
        self._count = int(msg.count)
        if self._count == 0:
            self._finish(now)
        else:
            self._request(now)

    def _on_item(self, msg: Any, now: float) -> None:
        if self._count is None or int(msg.seq) != len(self.items):
            return  # duplicate or reordered: the retry asks again
        self.items.append(MissionItem.from_message(msg))
        if len(self.items) == self._count:
            self._finish(now)
        else:
            self._request(now)

    def _finish(self, now: float) -> None:
        self._outgoing.append(mavlink.MAVLink_mission_ack_message(
            self.target_system, self.target_component, int(MissionResult.ACCEPTED), MISSION_TYPE_MISSION))
        self._done()

    def _on_accepted(self, now: float) -> None:
        """A vehicle never ACKs a download positively; ignore it."""


class MissionClearer(_GcsMachine):
    """MISSION_CLEAR_ALL with retries."""

    origin = "clear"
    _TABLE = {(TransferState.CLEARING, "MISSION_ACK"): "_on_ack"}

    def start(self, now: float) -> None:
        self.state = TransferState.CLEARING
        self._send(mavlink.MAVLink_mission_clear_all_message(
            self.target_system, self.target_component, MISSION_TYPE_MISSION), now)
