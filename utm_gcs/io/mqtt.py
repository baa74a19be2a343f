"""The MQTT transport: aiomqtt against a real broker (mosquitto), QoS 1 both ways.

Reconnection is the caller's policy (as aiomqtt intends): :meth:`MqttTransport.messages`
raises :class:`~utm_gcs.io.errors.BusClosed` when the link drops, and the ANSP runner and the
operator client reconnect with a fresh transport and resynchronise.
"""

from __future__ import annotations

import socket
import urllib.parse
from collections.abc import AsyncIterator
from dataclasses import dataclass, replace

import aiomqtt
from aiomqtt.exceptions import MqttConnectError

from utm_gcs.io.errors import BusClosed, BusRefused, BusTimeout

# CONNACK codes that say "these credentials will never do": MQTT 3.1.1 (4, 5) and 5 (134, 135)
_REFUSED = frozenset({4, 5, 134, 135})

__all__ = ["MqttSettings", "MqttTransport"]


@dataclass(frozen=True)
class MqttSettings:
    """Where (``host``, ``port``) and as whom (``username``, ``password``) to connect, with MQTT
    keep-alive ``keepalive_s``; :meth:`from_url` reads ``mqtt://[user[:password]@]host[:port]``."""

    host: str = "127.0.0.1"
    port: int = 1883
    username: str | None = None
    password: str | None = None
    keepalive_s: int = 10

    def __post_init__(self) -> None:
        if not self.host or not 0 < int(self.port) < 65536:
            raise ValueError(f"bad MQTT address {self.host!r}:{self.port!r}")

    @classmethod
    def from_url(cls, url: str, **overrides: object) -> MqttSettings:
        u = urllib.parse.urlsplit(url)
        if u.scheme != "mqtt" or not u.hostname:
            raise ValueError(f"expected mqtt://host[:port], got {url!r}")
        s = cls(host=u.hostname, port=u.port or 1883, username=urllib.parse.unquote(u.username) if u.username else None,
                password=urllib.parse.unquote(u.password) if u.password else None)
        return replace(s, **{k: v for k, v in overrides.items() if v is not None})  # type: ignore[arg-type]


class MqttTransport:
    """One aiomqtt connection per ``settings`` as ``client_id``, connect ``timeout`` in seconds;
    an async context manager (not re-entrant, not reusable)."""

    def __init__(self, settings: MqttSettings, *, client_id: str | None = None, timeout: float | None = 10.0) -> None:
        self.settings = settings
        self._client = aiomqtt.Client(settings.host, settings.port, username=settings.username,
                                      password=settings.password, identifier=client_id, keepalive=settings.keepalive_s,
                                      timeout=timeout, max_queued_incoming_messages=100_000,
                                      # without it Nagle's algorithm meets the peer's delayed ACK and
                                      # every QoS 1 round trip on loopback takes ~40 ms instead of ~1
                                      socket_options=((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1),))

    async def __aenter__(self) -> MqttTransport:
        try:
            await self._client.__aenter__()
        except MqttConnectError as exc:
            where = f"mqtt://{self.settings.host}:{self.settings.port}"
            if getattr(exc.rc, "value", exc.rc) in _REFUSED:
                raise BusRefused(f"the broker {where} refused user {self.settings.username!r}: {exc}") from exc
            raise BusClosed(f"cannot connect to {where}: {exc}") from exc
        except aiomqtt.MqttError as exc:
            raise BusClosed(f"cannot connect to mqtt://{self.settings.host}:{self.settings.port}: {exc}") from exc
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            await self._client.__aexit__(None, None, None)
        except aiomqtt.MqttError:
            pass  # already gone: nothing left to close

    async def publish(self, topic: str, payload: bytes, *, retain: bool = False, timeout: float | None = 10.0) -> None:
        """Publish ``payload`` to ``topic`` at QoS 1 (``retain`` for the snapshot); returns after the
        broker's PUBACK or raises :class:`BusTimeout` past ``timeout``, :class:`BusClosed` on link loss."""
        try:
            await self._client.publish(topic, payload, qos=1, retain=retain, timeout=timeout)
        except aiomqtt.MqttError as exc:
            if "timed out" in str(exc).lower():
                raise BusTimeout(f"publish to {topic} timed out after {timeout} s") from exc
            raise BusClosed(f"publish to {topic} failed: {exc}") from exc

    async def subscribe(self, *topics: str, timeout: float | None = 10.0) -> None:
        """Subscribe to the filters ``topics`` at QoS 1 within ``timeout``."""
        try:
            await self._client.subscribe([(t, 1) for t in topics], timeout=timeout)
        except aiomqtt.MqttError as exc:
            raise BusClosed(f"subscribe to {topics} failed: {exc}") from exc

    async def messages(self, *, with_retain: bool = False) -> AsyncIterator[tuple]:
        """``(topic, payload)`` as they arrive, or ``(topic, payload, retained)`` ``with_retain``."""
        try:
            async for m in self._client.messages:
                payload = m.payload if isinstance(m.payload, (bytes, bytearray)) else str(m.payload).encode()
                yield (
                    (m.topic.value, bytes(payload), bool(m.retain)) if with_retain else (m.topic.value, bytes(payload))
                )
        except aiomqtt.MqttError as exc:
            raise BusClosed(f"MQTT connection lost: {exc}") from exc
        raise BusClosed("MQTT message stream ended")
