"""The durable event log: sqlite in WAL mode with ``synchronous=FULL``.

An event is committed (and so on disk) before :class:`~utm_gcs.ansp.service.AnspService`
returns the replies that acknowledge it, so killing the process at any moment loses no
acknowledged event: either the commit happened (the event is replayed on restart) or no reply
left the process. Snapshots are kept in the same file, every ``snapshot_every`` events, and a
restart loads the latest one and replays the events after it.

Tables: ``meta(key, value)`` (the airspace name, configuration fingerprint and ``incarnation``,
a random id made when the store is created: replicas see it in every snapshot, so an ANSP
restarted on an empty or replaced store is told apart from the one they followed),
``events(seq INTEGER PRIMARY KEY, body BLOB)`` (the JSON of :func:`~utm_gcs.ansp.messages.encode`),
``snapshots(seq INTEGER PRIMARY KEY, body BLOB)`` (the binary format of :mod:`utm_gcs.ansp.ledger`).
"""

from __future__ import annotations

import secrets
import sqlite3
from pathlib import Path
from collections.abc import Iterator

from utm_gcs.ansp.errors import StoreError
from utm_gcs.ansp.messages import Event, check_rows, encode

__all__ = ["EventStore", "open_store"]


class EventStore:
    """An append-only event log for ``airspace`` in ``directory/<airspace>.sqlite``.

    ``fingerprint`` (of :func:`~utm_gcs.ansp.ledger.fingerprint`) is stored on creation and must
    match on every later open.

    A context manager; :meth:`close` is idempotent. Raises :class:`StoreError` when the file
    belongs to another airspace configuration or cannot be read.
    """

    shared = False  # one process owns the file: no lease, no terms

    def __init__(self, directory: str | Path, airspace: str, fingerprint: str) -> None:
        path = Path(directory)
        if path.exists() and not path.is_dir():
            raise StoreError(f"the event store folder {path} is a file, not a folder")
        try:
            path.mkdir(parents=True, exist_ok=True)
            self.path = path / f"{airspace}.sqlite"
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            with self._db:
                self._db.execute("BEGIN IMMEDIATE")
                tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
                if tables and tables != {"meta", "events", "snapshots"}:
                    # never start again at seq 0 on a store that lost its log: replicas would diverge
                    raise StoreError(f"{self.path} is not a complete event store (tables {sorted(tables)}); "
                                     "restore it or start on an empty folder")
                self._db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
                self._db.execute("CREATE TABLE IF NOT EXISTS events (seq INTEGER PRIMARY KEY, body BLOB NOT NULL)")
                self._db.execute("CREATE TABLE IF NOT EXISTS snapshots (seq INTEGER PRIMARY KEY, body BLOB NOT NULL)")
                for key, value in (("airspace", airspace), ("fingerprint", fingerprint),
                                   ("incarnation", secrets.token_hex(8))):
                    row = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
                    if row is None:
                        self._db.execute("INSERT INTO meta VALUES (?, ?)", (key, value))
                    elif key == "incarnation":
                        value = row[0]
                    elif row[0] != value:
                        raise StoreError(f"{self.path} holds {key} {row[0]!r}, not {value!r}")
                self.incarnation = value
                self._db.execute("SELECT COUNT(*) FROM events").fetchone()  # reads every page of the log's b-tree
        except (sqlite3.Error, OSError) as exc:
            if isinstance(exc, StoreError):
                raise
            raise StoreError(f"cannot open the event store {path / f'{airspace}.sqlite'}: {exc}") from exc

    def __enter__(self) -> EventStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def _conn(self) -> sqlite3.Connection:
        if self._db is None:
            raise StoreError(f"the event store {self.path} is closed")
        return self._db

    def close(self) -> None:
        if self._db is not None:
            self._db.close()
            self._db = None  # type: ignore[assignment]

    def append(self, events: list[Event], *, snapshot: tuple[int, bytes] | None = None) -> None:
        """Commit ``events`` (consecutive seqs) and the optional ``(seq, snapshot)`` in one durable
        transaction (one fsync)."""
        if not events and snapshot is None:
            return
        what = f"events {events[0].seq}..{events[-1].seq}" if events else f"the snapshot at seq {snapshot[0]}"
        try:
            with self._conn:
                self._conn.execute("BEGIN IMMEDIATE")
                self._conn.executemany("INSERT INTO events VALUES (?, ?)", [(e.seq, encode(e)) for e in events])
                if snapshot is not None:
                    self._put_snapshot(*snapshot)
        except sqlite3.Error as exc:
            raise StoreError(f"cannot append {what} to {self.path}: {exc}") from exc

    def last_seq(self) -> int:
        return int(self._conn.execute("SELECT COALESCE(MAX(seq), 0) FROM events").fetchone()[0])

    def events(self, after: int = 0, limit: int | None = None) -> Iterator[Event]:
        """Events with ``seq > after`` in order (at most ``limit``)."""
        try:
            rows = self._conn.execute("SELECT seq, body FROM events WHERE seq > ? ORDER BY seq LIMIT ?",
                                      (after, -1 if limit is None else limit)).fetchall()
        except sqlite3.Error as exc:
            raise StoreError(f"cannot read the events after {after} from {self.path}: {exc}") from exc
        return check_rows(rows, after, str(self.path))

    def put_snapshot(self, seq: int, data: bytes) -> None:
        """Keep the snapshot ``data`` taken at ``seq`` (and drop older ones)."""
        self.append([], snapshot=(seq, data))

    def _put_snapshot(self, seq: int, data: bytes) -> None:
        self._conn.execute("INSERT OR REPLACE INTO snapshots VALUES (?, ?)", (seq, data))
        self._conn.execute("DELETE FROM snapshots WHERE seq < ?", (seq,))

    def latest_snapshot(self) -> tuple[int, bytes] | None:
        try:
            row = self._conn.execute("SELECT seq, body FROM snapshots ORDER BY seq DESC LIMIT 1").fetchone()
        except sqlite3.Error as exc:
            raise StoreError(f"cannot read the snapshot of {self.path}: {exc}") from exc
        return None if row is None else (int(row[0]), bytes(row[1]))


def open_store(spec: str | Path, airspace: str, fingerprint: str):
    """The event store ``spec`` names for ``airspace`` and its ``fingerprint``: a ``postgresql://``
    URL (:class:`~utm_gcs.ansp.pgstore.PgEventStore`, shared by several ANSP processes) or a folder
    (:class:`EventStore`, sqlite)."""
    if str(spec).startswith(("postgresql://", "postgres://")):
        try:
            from utm_gcs.ansp.pgstore import PgEventStore
        except ImportError as exc:
            raise StoreError(f"a postgresql:// store needs psycopg: pip install 'utm-gcs[postgres]' ({exc})") from None
        return PgEventStore(str(spec), airspace, fingerprint)
    return EventStore(spec, airspace, fingerprint)
