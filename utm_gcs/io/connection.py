"""MAVLink connections over UDP, TCP and serial, written as pymavlink and MAVProxy write them.

Connection strings:

====================  =====================================================================
``udpin:HOST:PORT``   listen on HOST:PORT; replies go to the address each system last sent from
                      (``udp:`` is the same, as in pymavlink)
``udpout:HOST:PORT``  send to HOST:PORT from an ephemeral port, receive the replies there
``tcp:HOST:PORT``     connect to a TCP server (ArduPilot SITL's ``--serial0 tcp:5760``)
``tcpin:HOST:PORT``   accept TCP clients on HOST:PORT
``DEVICE[,BAUD]``     a serial device, e.g. ``/dev/ttyUSB0,57600`` (default 57600 baud)
====================  =====================================================================

One connection may carry many systems: :class:`MavlinkConnection` decodes every datagram with
:class:`~utm_gcs.protocol.MavCodec`, remembers where each system id was heard from, and sends a
message addressed to a system to that address (or to every peer when the target is 0/None).
A reader takes messages either one at a time with :meth:`MavlinkConnection.recv` (a bounded queue:
past ``max_queued`` unread messages the oldest are dropped and counted in ``dropped``), or, as the
:class:`~utm_gcs.io.session.MavRouter` does, as a *sink*: :meth:`MavlinkConnection.set_sink` hands
every decoded message to a callable in the same event-loop callback that read the datagram, so a
burst of telemetry never waits in a queue behind the ground station (no backlog to act on).

Every message in and out can be written to a telemetry log in pymavlink's tlog format (each
frame preceded by a big-endian 64-bit microsecond UNIX timestamp), which MAVExplorer and
``mavlogdump.py`` read.

MAVLink 2 signing is optional, one secret key per connection (``signing_key=``, 32 bytes; see
:func:`parse_signing_key` for the ``HEX`` / ``@FILE`` text form a command line takes). With a key,
everything sent is signed and incoming frames without a good signature are dropped (RADIO_STATUS
excepted) and counted in :attr:`MavlinkConnection.signing_counts`. The vehicle must hold the same
key: ArduPilot takes it from a GCS with MAVProxy's ``signing setup PASSPHRASE`` (the key is the
SHA-256 of the passphrase) or a SETUP_SIGNING message, and stores it across reboots.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import re
import socket
import struct
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from utm_gcs.io.errors import ConnectionError_, ConnectionStringError, IoError, IoTimeout, LinkClosed
from utm_gcs.protocol import LinkSigning, MavCodec, SigningCounts, signing_timestamp

__all__ = ["ConnectionSpec", "ConnectionError_", "ConnectionStringError", "LinkClosed", "MavlinkConnection",
           "parse_connection", "parse_signing_key", "IoError", "IoTimeout"]


_BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000)


@dataclass(frozen=True)
class ConnectionSpec:
    """A parsed connection string."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_connection(text: str) -> ConnectionSpec:
    """Parse a pymavlink/MAVProxy connection string (see the module docstring).

    Examples
    --------
    >>> parse_connection("udpin:0.0.0.0:14550")
    ConnectionSpec(kind='udpin', host='0.0.0.0', port=14550, device='', baud=57600)
    >>> str(parse_connection("/dev/ttyACM0,115200"))
    '/dev/ttyACM0,115200'
    """
    s = text.strip()
    m = re.fullmatch(r"(udpin|udp|udpout|tcp|tcpin):(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(\d+)", s)
    if m:
        kind = {"udp": "udpin"}.get(m.group(1), m.group(1))
        port = int(m.group(3))
        if not 0 <= port <= 65535:
            raise ConnectionStringError(f"{text!r}: port {port} is out of range")
        return ConnectionSpec(kind, m.group(2).strip("[]"), port)
    if ":" in s.split(",")[0] and not s.startswith("/"):
        raise ConnectionStringError(
            f"{text!r} is not a connection string: use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
            "tcpin:HOST:PORT or DEVICE[,BAUD]")
    device, _, baud = s.partition(",")
    if not device.startswith("/") and not device.upper().startswith("COM"):
        raise ConnectionStringError(f"{text!r} is not a connection string: a serial device is a path like "
                                    "/dev/ttyUSB0[,BAUD]")
    try:
        rate = int(baud) if baud else 57600
    except ValueError:
        raise ConnectionStringError(f"{text!r}: baud rate {baud!r} is not a number") from None
    if rate not in _BAUDS:
        raise ConnectionStringError(f"{text!r}: unsupported baud rate {rate}")
    return ConnectionSpec("serial", device=device, baud=rate)


def parse_signing_key(text: str) -> bytes:
    """The 32-byte MAVLink signing key written as 64 hex digits, or ``@FILE`` holding either
    64 hex digits (surrounding whitespace ignored) or the 32 raw bytes.

    A MAVProxy passphrase becomes its key as ``hashlib.sha256(passphrase.encode()).hexdigest()``.

    Examples
    --------
    >>> parse_signing_key("00" * 31 + "ff")[-1]
    255
    """
    if text.startswith("@"):
        path = Path(text[1:])
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ValueError(f"signing key file {str(path)!r}: {exc.strerror or exc}") from None
        if len(raw) == 32:
            return raw
        try:
            return parse_signing_key(raw.decode("ascii").strip())
        except (UnicodeDecodeError, ValueError):
            raise ValueError(f"signing key file {str(path)!r}: expected 32 raw bytes or 64 hex digits, "
                             f"got {len(raw)} bytes") from None
    hexdigits = text.strip()
    if len(hexdigits) != 64 or not re.fullmatch(r"[0-9A-Fa-f]*", hexdigits):
        raise ValueError(f"a signing key is 64 hex digits (32 bytes) or @FILE, got {len(hexdigits)} characters")
    return bytes.fromhex(hexdigits)


class _Tlog:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO = path.open("ab")

    def write(self, frame: bytes) -> None:
        self._f.write(struct.pack(">Q", int(time.time() * 1e6)) + frame)

    def close(self) -> None:
        self._f.close()


class _Udp:
    """A non-blocking UDP socket read by the event loop's selector, drained whole on every wake-up:
    the datagrams that queued up in the kernel while the process was busy are all decoded before
    anything else runs, so nothing acts on an older position while a newer one waits in the socket."""

    _BATCH = 512  # datagrams at most per wake-up (other work gets its turn under a flood)

    def __init__(self, conn: MavlinkConnection) -> None:
        self.conn = conn
        self.sock: socket.socket | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.dropped_tx = 0  # datagrams the kernel would not take (send buffer full)

    async def open(self, host: str, port: int, *, connect: bool) -> Any:
        loop = self.loop = asyncio.get_running_loop()
        infos = await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        if not infos:
            raise OSError(errno.EADDRNOTAVAIL, f"cannot resolve {host}")
        family, kind, proto, _, addr = infos[0]
        sock = socket.socket(family, kind, proto)
        try:
            sock.setblocking(False)
            if connect:
                sock.connect(addr)
            else:
                sock.bind(addr)
        except OSError:
            sock.close()
            raise
        self.sock = sock
        loop.add_reader(sock.fileno(), self._drain)
        return sock.getsockname()

    def _drain(self) -> None:
        sock = self.sock
        if sock is None:
            return
        for _ in range(self._BATCH):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # ICMP port unreachable: the peer went away (for now)
                continue
            except OSError:
                self.close()
                return
            self.conn._incoming(data, addr)

    def sendto(self, frame: bytes, addr: Any = None) -> None:
        if self.sock is None:
            return
        try:
            if addr is None:
                self.sock.send(frame)
            else:
                self.sock.sendto(frame, addr)
        except (BlockingIOError, InterruptedError):
            self.dropped_tx += 1  # UDP: a full send buffer loses the datagram, as the network would
        except OSError as exc:  # the peer went away (ICMP unreachable): UDP carries on
            if exc.errno not in (errno.ECONNREFUSED, errno.ENETUNREACH, errno.EHOSTUNREACH):
                raise

    def close(self) -> None:
        if self.sock is None:
            return
        if self.loop is not None and not self.loop.is_closed():
            self.loop.remove_reader(self.sock.fileno())
        self.sock.close()
        self.sock = None
        self.conn._closed()


class MavlinkConnection:
    """One MAVLink link as an async context manager, carrying any number of systems.

    Parameters
    ----------
    spec : ConnectionSpec or str
    system_id, component_id : int
        The ids this end stamps on what it sends (a GCS is 255/190 by convention).
    tlog : path or None
        Append every frame in and out to this tlog.
    signing_key : bytes or None
        32-byte MAVLink 2 signing key: sign what is sent, drop what arrives without a good
        signature (see the module docstring). None: no signing.
    signing_link_id : int
        Link id stamped on this end's signatures (0..255).
    max_queued : int
        Unread messages :meth:`recv` keeps before it drops the oldest (no sink set).
    """

    def __init__(self, spec: ConnectionSpec | str, *, system_id: int = 255, component_id: int = 190,
                 tlog: str | Path | None = None, signing_key: bytes | None = None,
                 signing_link_id: int = 0, max_queued: int = 10_000) -> None:
        self.spec = parse_connection(spec) if isinstance(spec, str) else spec
        self._signing = (None if signing_key is None else
                         LinkSigning(signing_key, link_id=signing_link_id,
                                     initial_timestamp=signing_timestamp(time.time())))
        self._tx = MavCodec(system_id, component_id, signing=self._signing)
        self._pending: deque[Any] = deque()  # for recv(); None marks the end of the link
        self._readable: asyncio.Event | None = None
        self._max_queued = int(max_queued)
        self._sink: Callable[[Any], None] | None = None
        self._on_close: Callable[[], None] | None = None
        self._taps: list[Callable[[Any], None]] = []  # see add_tap (MAVLink forwarding)
        self.dropped = 0  # messages recv() never saw: the queue was full
        self._peers: dict[int, Any] = {}
        self._tlog_path = Path(tlog) if tlog is not None else None
        self._tlog: _Tlog | None = None
        self._udp: _Udp | None = None
        self._remote: Any = None
        self._writers: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self._server: asyncio.base_events.Server | None = None
        self._fd: int | None = None
        self._stream_codecs: dict[int, MavCodec] = {}
        self._open = False
        self._entered = False
        self.local_address: Any = None

    # -- lifecycle --------------------------------------------------------------------------
    async def __aenter__(self) -> MavlinkConnection:
        if self._entered:
            raise IoError(f"{self.spec}: the connection is already open (not re-entrant)")
        self._entered = True
        loop = asyncio.get_running_loop()
        s = self.spec
        try:
            if s.kind in ("udpin", "udpout"):
                self._udp = _Udp(self)
                self.local_address = await self._udp.open(s.host, s.port, connect=s.kind == "udpout")
                if s.kind == "udpout":
                    self._remote = (s.host, s.port)
            elif s.kind == "tcp":
                reader, writer = await asyncio.wait_for(asyncio.open_connection(s.host, s.port), 10.0)
                self._adopt(reader, writer)
                self.local_address = writer.get_extra_info("sockname")
            elif s.kind == "tcpin":
                self._server = await asyncio.start_server(self._adopt, s.host, s.port)
                self.local_address = self._server.sockets[0].getsockname()
            else:
                self._open_serial(loop)
        except OSError as exc:
            self._entered = False
            reason = "port in use" if exc.errno == errno.EADDRINUSE else (exc.strerror or str(exc))
            raise ConnectionError_(exc.errno or 0, f"{s}: {reason}") from exc
        except TimeoutError as exc:
            self._entered = False
            raise ConnectionError_(errno.ETIMEDOUT, f"{s}: connection timed out") from exc
        if self._tlog_path is not None:
            self._tlog = _Tlog(self._tlog_path)
        self._open = True
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        if not self._entered:
            return
        self._entered = False
        self._open = False
        if self._udp is not None:
            self._udp.close()
        for w in list(self._writers):
            w.close()
        if self._server is not None:
            self._server.close()
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        if self._fd is not None:
            asyncio.get_running_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
        self._end()

    # -- serial -------------------------------------------------------------------------------
    def _open_serial(self, loop: asyncio.AbstractEventLoop) -> None:
        import termios
        import tty

        fd = os.open(self.spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.spec.baud}")
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, AttributeError) as exc:
            os.close(fd)
            raise OSError(errno.EINVAL, f"cannot configure serial port: {exc}") from exc
        self._fd = fd
        codec = MavCodec(255, 0, datagram_mode=False, signing=self._signing)

        def readable() -> None:
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                return
            except OSError:
                loop.remove_reader(fd)
                self._closed()
                return
            if data:
                self._incoming(data, None, codec)

        loop.add_reader(fd, readable)

    # -- TCP ------------------------------------------------------------------------------------
    def _adopt(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.add(writer)
        codec = MavCodec(255, 0, datagram_mode=False, signing=self._signing)

        async def pump() -> None:
            try:
                while data := await reader.read(4096):
                    self._incoming(data, writer, codec)
            except (ConnectionError, OSError):
                pass
            finally:
                self._writers.discard(writer)
                writer.close()
                if self.spec.kind == "tcp":
                    self._closed()

        task = asyncio.get_running_loop().create_task(pump())
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # -- data in ------------------------------------------------------------------------------
    def _incoming(self, data: bytes, addr: Any, codec: MavCodec | None = None) -> None:
        codec = codec or self._rx_codec()
        for msg in codec.decode(data):
            self._peers[msg.get_srcSystem()] = addr
            if self._tlog is not None:
                self._tlog.write(bytes(msg.get_msgbuf()))
            for tap in self._taps:
                tap(msg)
            if self._sink is not None:
                self._sink(msg)
            else:
                self._put(msg)

    def _put(self, item: Any) -> None:
        if item is not None and len(self._pending) >= self._max_queued:
            self._pending.popleft()
            self.dropped += 1
        self._pending.append(item)
        if self._readable is not None:
            self._readable.set()

    def _end(self) -> None:
        if self._sink is not None:
            if self._on_close is not None:
                self._on_close()
        else:
            self._put(None)

    def _rx_codec(self) -> MavCodec:
        codec = self._stream_codecs.get(0)
        if codec is None:
            codec = self._stream_codecs[0] = MavCodec(255, 0, signing=self._signing)
        return codec

    def _closed(self) -> None:
        if self._open:
            self._open = False
            self._end()

    # -- public API ---------------------------------------------------------------------------
    @property
    def systems(self) -> list[int]:
        """System ids heard on this connection, in the order first heard."""
        return list(self._peers)

    @property
    def signing_counts(self) -> SigningCounts | None:
        """Signing outcomes so far (frames rejected, unsigned accepted...), None without a key."""
        return None if self._signing is None else self._signing.counts

    def send(self, msg: Any, target_system: int | None = None) -> None:
        """Encode and send ``msg`` to ``target_system`` (or to every peer when None or 0)."""
        if not self._open:
            raise LinkClosed(f"{self.spec}: connection is closed")
        if self._signing is not None:  # keep the signing clock near wall time, as MAVLink asks
            self._signing.advance(signing_timestamp(time.time()))
        frame = self._tx.encode(msg)
        if self._tlog is not None:
            self._tlog.write(frame)
        self.send_bytes(frame, target_system)

    def send_bytes(self, frame: bytes, target_system: int | None = None) -> None:
        s = self.spec
        if s.kind in ("udpin", "udpout"):
            assert self._udp is not None
            if s.kind == "udpout":
                self._udp.sendto(frame)
                return
            addrs = ({self._peers[target_system]} if target_system and target_system in self._peers
                     else set(self._peers.values()))
            for addr in addrs:
                if addr is not None:
                    self._udp.sendto(frame, addr)
        elif s.kind == "serial":
            assert self._fd is not None
            os.write(self._fd, frame)
        else:
            if target_system and target_system in self._peers and self._peers[target_system] in self._writers:
                self._peers[target_system].write(frame)
            else:
                for w in list(self._writers):
                    w.write(frame)

    def set_sink(self, on_message: Callable[[Any], None] | None, on_close: Callable[[], None] | None = None) -> None:
        """Hand every message to ``on_message`` as it is decoded (and call ``on_close`` when the
        link closes) instead of queueing it for :meth:`recv`; None goes back to queueing."""
        self._sink, self._on_close = on_message, (on_close if on_message is not None else None)

    def add_tap(self, fn: Callable[[Any], None]) -> None:
        """Also hand every decoded message to ``fn`` (before the sink or queue), e.g. to forward it."""
        self._taps.append(fn)

    def remove_tap(self, fn: Callable[[Any], None]) -> None:
        with contextlib.suppress(ValueError):
            self._taps.remove(fn)

    @property
    def signing_key(self) -> bytes | None:
        """The link's signing key (None: unsigned)."""
        return None if self._signing is None else bytes(self._signing.state.secret_key)

    async def recv(self, *, timeout: float | None = None) -> Any:
        """The next message (any system); raises :class:`LinkClosed` or :class:`IoTimeout`."""
        if self._sink is not None:
            raise IoError(f"{self.spec}: messages go to a sink (set_sink), not to recv()")
        if not self._open and not self._pending:
            raise LinkClosed(f"{self.spec}: connection is closed")
        if self._readable is None:
            self._readable = asyncio.Event()
        try:
            async with asyncio.timeout(timeout):  # not wait_for: see VehicleSession.positions
                while not self._pending:
                    self._readable.clear()
                    await self._readable.wait()
        except TimeoutError:
            raise IoTimeout(f"{self.spec}: nothing received within {timeout:g} s") from None
        msg = self._pending.popleft()
        if msg is None:
            raise LinkClosed(f"{self.spec}: connection closed")
        return msg

    async def messages(self) -> AsyncIterator[Any]:
        """Every message as it arrives; the iteration raises :class:`LinkClosed` when the link closes."""
        while True:
            yield await self.recv()
