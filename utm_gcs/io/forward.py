"""MAVLink forwarding, as MAVProxy's ``--out``: the fleet's links copied to other ground stations.

``MavForward(links, ["udpout:127.0.0.1:14550", "tcpin:0.0.0.0:5763"])`` opens one
:class:`~utm_gcs.io.connection.MavlinkConnection` per URL (the same connection strings; ``udpout``
sends to a ground station listening there, QGroundControl's default 14550; ``udpin``/``udp`` and
``tcpin`` wait for one to connect) and

- every frame any vehicle sends on ``links`` goes to every endpoint as it came (bytes unchanged,
  so a signed frame keeps its signature and a peer holding the key can check it);
- every frame an endpoint sends goes back to the vehicle it is addressed to (its ``target_system``;
  the link that system was heard on), or to every link when it names none (heartbeats). On a
  signed link the frame is re-signed with that link's key, under a link id of its own per endpoint
  (``FORWARD_LINK_ID + n``), keeping the peer's system and component ids: the vehicle accepts
  a pilot's commands through the ground station that holds the key, and the ground station's own
  signing stream is not disturbed. On an unsigned link the peer's bytes go as they came.

The ground station itself carries on as before: it does not see what the peers send, and the
peers do not see what it sends (as with MAVProxy's outputs).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from typing import Any

from utm_gcs.io.connection import ConnectionSpec, MavlinkConnection, parse_connection
from utm_gcs.protocol import LinkSigning, MavCodec, signing_timestamp

__all__ = ["FORWARD_LINK_ID", "MavForward"]

FORWARD_LINK_ID = 200  # signing link id of the first endpoint's frames (the next ones count up)


class MavForward:
    """Forward ``links`` to the endpoints ``urls`` both ways (see the module notes); an async context manager."""

    def __init__(self, links: Sequence[MavlinkConnection], urls: Sequence[str | ConnectionSpec]) -> None:
        if not urls:
            raise ValueError("no endpoint to forward to")
        self.links = list(links)
        self.specs = [parse_connection(u) if isinstance(u, str) else u for u in urls]
        self.peers: list[MavlinkConnection] = []
        self.to_peers = 0     # frames copied to the endpoints (each copy to each endpoint counted)
        self.from_peers = 0   # frames from the endpoints delivered to a vehicle link
        self._signers: dict[tuple[int, int], dict[tuple[int, int], MavCodec]] = {}
        self._signing: dict[tuple[int, int], LinkSigning] = {}

    async def __aenter__(self) -> MavForward:
        async with contextlib.AsyncExitStack() as stack:
            for n, spec in enumerate(self.specs):
                peer = await stack.enter_async_context(MavlinkConnection(spec))
                peer.set_sink(lambda msg, n=n: self._from_peer(n, msg))
                self.peers.append(peer)
            self._stack = stack.pop_all()
        for link in self.links:
            link.add_tap(self._from_vehicle)
        return self

    async def __aexit__(self, *exc: object) -> None:
        for link in self.links:
            link.remove_tap(self._from_vehicle)
        await self._stack.aclose()

    def _from_vehicle(self, msg: Any) -> None:
        frame = bytes(msg.get_msgbuf())
        for peer in self.peers:
            with contextlib.suppress(OSError):
                peer.send_bytes(frame)
                self.to_peers += 1

    def _from_peer(self, n: int, msg: Any) -> None:
        target = getattr(msg, "target_system", 0) or 0
        links = [(k, link) for k, link in enumerate(self.links) if target in link.systems] if target else []
        for k, link in links or list(enumerate(self.links)):
            with contextlib.suppress(OSError):
                link.send_bytes(self._frame_for(n, k, link, msg), target or None)
                self.from_peers += 1

    def _frame_for(self, n: int, k: int, link: MavlinkConnection, msg: Any) -> bytes:
        key = link.signing_key
        if key is None:
            return bytes(msg.get_msgbuf())
        sign = self._signing.get((n, k))
        if sign is None:
            sign = self._signing[(n, k)] = LinkSigning(key, link_id=(FORWARD_LINK_ID + n) % 256,
                                                       initial_timestamp=signing_timestamp(time.time()))
        sign.advance(signing_timestamp(time.time()))
        codecs = self._signers.setdefault((n, k), {})
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        codec = codecs.get(src)
        if codec is None:
            codec = codecs[src] = MavCodec(*src, signing=sign)
        return codec.encode(msg)
