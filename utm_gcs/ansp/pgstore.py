"""The event log on PostgreSQL (or CockroachDB), shared by several ANSP processes: one leads.

The same log as :class:`~utm_gcs.ansp.store.EventStore` (events by seq, snapshots, the airspace,
configuration fingerprint and incarnation), in tables keyed by airspace, so one database serves
many airspaces::

    ansp_meta      (airspace, key, value)                    PRIMARY KEY (airspace, key)
    ansp_events    (airspace, seq, term, body BYTEA)         PRIMARY KEY (airspace, seq)
    ansp_snapshots (airspace, seq, body BYTEA)               PRIMARY KEY (airspace, seq)
    ansp_lease     (airspace, holder, term, expires)         PRIMARY KEY (airspace)
    ansp_terms     (airspace, term, holder, after_seq)       PRIMARY KEY (airspace, term)

**Leadership** is the lease row: :meth:`PgEventStore.acquire` takes it only when it has lapsed
(``expires < now()``, the database's clock, so the ANSP hosts' clocks do not matter) and raises its
``term`` by one; :meth:`PgEventStore.renew` extends it only while holder and term are still ours
(a conditional UPDATE: 0 rows means deposed). Each new term is written to ``ansp_terms`` with the
log's last seq when it began.

**Fencing**: every event row carries the term it was appended in, and an append is one transaction
that first locks the lease row with ``SELECT … FOR UPDATE`` *where holder and term are still ours*
and inserts only if that row was found. A deposed leader's append finds no row and fails with
:class:`Fenced` instead of forking the log; a takeover's UPDATE of the lease row waits for an append
in flight, so the new leader reads the log only after the old term's last append committed or
failed. The seq primary key is a second wall: no seq is ever written twice.

**A lost connection** (the server restarting, a network cut) raises :class:`StoreUnavailable`,
after which the next call reconnects. An append whose COMMIT was cut off is in doubt; the next
append of the same events first looks whether they are there (same bodies: it committed) and
only inserts them if not, so a retry never writes an event twice nor loses one.

Every statement in the hot path (append, lease renew, reading the log) is plain SQL that
CockroachDB also runs: INSERT/SELECT/UPDATE/DELETE with ``ON CONFLICT``, ``SELECT … FOR UPDATE``,
``now()`` and interval arithmetic, ``BYTEA``/``BIGINT``/``TEXT``/``TIMESTAMPTZ`` columns
(docs/scaling.md lists them). No LISTEN/NOTIFY and no advisory locks: a standby polls the log.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import secrets
import threading
from collections.abc import Iterator

import psycopg

from utm_gcs.ansp.errors import Fenced, StoreError, StoreUnavailable
from utm_gcs.ansp.messages import Event, check_rows, encode

__all__ = ["PgEventStore", "Fenced", "StoreUnavailable", "holder_id"]


def holder_id() -> str:
    """An id of this process for the lease: host, pid and a random part (a restarted process is new)."""
    return f"{os.uname().nodename}-{os.getpid()}-{secrets.token_hex(4)}"


_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS ansp_meta (airspace TEXT NOT NULL, key TEXT NOT NULL, value TEXT NOT NULL, "
    "PRIMARY KEY (airspace, key))",
    "CREATE TABLE IF NOT EXISTS ansp_events (airspace TEXT NOT NULL, seq BIGINT NOT NULL, term BIGINT NOT NULL, "
    "body BYTEA NOT NULL, PRIMARY KEY (airspace, seq))",
    "CREATE TABLE IF NOT EXISTS ansp_snapshots (airspace TEXT NOT NULL, seq BIGINT NOT NULL, body BYTEA NOT NULL, "
    "PRIMARY KEY (airspace, seq))",
    "CREATE TABLE IF NOT EXISTS ansp_lease (airspace TEXT NOT NULL PRIMARY KEY, holder TEXT NOT NULL, "
    "term BIGINT NOT NULL, expires TIMESTAMPTZ NOT NULL)",
    "CREATE TABLE IF NOT EXISTS ansp_terms (airspace TEXT NOT NULL, term BIGINT NOT NULL, holder TEXT NOT NULL, "
    "after_seq BIGINT NOT NULL, PRIMARY KEY (airspace, term))",
)


class _Conn:
    """One autocommit connection, reconnected on the next use after it broke; a lock, since the
    commit worker thread and the event loop's thread both read."""

    def __init__(self, url: str, timeout_s: float, idle_in_transaction_s: float | None = None) -> None:
        self.url = url
        self.timeout_s = timeout_s
        self.idle_in_transaction_s = idle_in_transaction_s
        self.lock = threading.Lock()
        self.conn: psycopg.Connection | None = None

    def get(self) -> psycopg.Connection:
        if self.conn is None or self.conn.closed or self.conn.broken:
            if self.conn is not None:
                self.conn.close()
            self.conn = None
            conn = psycopg.connect(self.url, autocommit=True, connect_timeout=max(1, round(self.timeout_s)),
                                   application_name="utm-gcs-ansp")
            try:
                if self.idle_in_transaction_s is not None:
                    conn.execute(f"SET idle_in_transaction_session_timeout = {int(self.idle_in_transaction_s * 1000)}")
            except BaseException:
                conn.close()
                raise
            self.conn = conn
        return self.conn

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


class PgEventStore:
    """The event log of ``airspace`` in the PostgreSQL database at ``url`` (a libpq URL,
    ``postgresql://user@host:port/db``); ``fingerprint`` must match the one stored on creation.
    ``holder`` names this process in the lease (default: :func:`holder_id`).

    Without a lease (:meth:`acquire`) nothing can be appended: several processes may open the
    same log and follow it (:meth:`events`), one appends. Raises :class:`StoreError` when the log
    belongs to another airspace configuration, :class:`StoreUnavailable` when the server cannot
    be reached within ``connect_timeout_s``. A transaction of ours left open for
    ``idle_in_transaction_s`` (a paused process) is ended by the server, so it cannot hold the
    lease row's lock against a takeover.
    """

    shared = True  # several processes share this log: leadership through the lease

    def __init__(self, url: str, airspace: str, fingerprint: str, *, holder: str | None = None,
                 connect_timeout_s: float = 3.0, idle_in_transaction_s: float = 5.0) -> None:
        self.url = url
        self.path = f"{_redact(url)} (airspace {airspace})"  # what errors name
        self.airspace = airspace
        self.holder = holder or holder_id()
        self.term: int | None = None  # the lease term this process appends in, once it leads
        # A leader paused inside an append (SIGSTOP, a swapped-out host) holds the lease row's lock,
        # and a takeover would wait for it forever: the server ends such a transaction after
        # idle_in_transaction_s (its session too; this process reconnects when it wakes).
        self._writer = _Conn(url, connect_timeout_s, idle_in_transaction_s)
        self._reader = _Conn(url, connect_timeout_s)
        self._in_doubt: tuple[int, int] | None = None
        try:
            self._open(fingerprint)
        except BaseException:
            self.close()
            raise

    def _open(self, fingerprint: str) -> None:
        airspace = self.airspace
        with self._use(self._writer, "open") as db:
            for _ in range(3):  # two processes creating the tables at once: one loses; look again
                try:
                    with db.transaction():
                        for stmt in _SCHEMA:
                            db.execute(stmt)
                    break
                except (psycopg.errors.UniqueViolation, psycopg.errors.DuplicateTable):
                    continue
            with db.transaction():
                stored = {}
                for key, value in (("fingerprint", fingerprint), ("incarnation", secrets.token_hex(8))):
                    db.execute("INSERT INTO ansp_meta (airspace, key, value) VALUES (%s, %s, %s) "
                               "ON CONFLICT (airspace, key) DO NOTHING", (airspace, key, value))
                    stored[key] = db.execute("SELECT value FROM ansp_meta WHERE airspace = %s AND key = %s",
                                             (airspace, key)).fetchone()[0]
                if stored["fingerprint"] != fingerprint:
                    raise StoreError(f"{self.path} holds fingerprint {stored['fingerprint']!r}, not {fingerprint!r}")
                self.incarnation = stored["incarnation"]
                db.execute("INSERT INTO ansp_lease (airspace, holder, term, expires) VALUES (%s, '', 0, now()) "
                           "ON CONFLICT (airspace) DO NOTHING", (airspace,))

    # -- connections ------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _use(self, c: _Conn, what: str) -> Iterator[psycopg.Connection]:
        """``c``'s connection, held alone; psycopg's errors become the store's (a lost connection,
        closed for the next use to open afresh: :class:`StoreUnavailable`)."""
        with c.lock:
            try:
                db = c.get()
            except psycopg.Error as exc:
                raise StoreUnavailable(f"cannot {what} {self.path}: the database is unreachable: "
                                       f"{_first_line(exc)}") from exc
            try:
                yield db
            except Exception as exc:
                if isinstance(exc, psycopg.OperationalError) or (c.conn is not None and c.conn.broken):
                    c.close()
                    raise StoreUnavailable(f"cannot {what} {self.path}: the database connection was "
                                           f"lost: {_first_line(exc)}") from exc
                if isinstance(exc, psycopg.Error):
                    raise StoreError(f"cannot {what} {self.path}: {_first_line(exc)}") from exc
                raise

    def __enter__(self) -> PgEventStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for c in (self._writer, self._reader):
            with c.lock:
                c.close()

    # -- leadership -------------------------------------------------------------------------------
    def acquire(self, duration_s: float) -> int | None:
        """Take the lease for ``duration_s`` seconds if it lapsed (or is ours): returns the new term,
        else None. The new term and the log's last seq are recorded in ``ansp_terms``."""
        with self._use(self._writer, "take the lease of") as db, db.transaction():
            row = db.execute("UPDATE ansp_lease SET holder = %s, term = term + 1, expires = now() + %s "
                             "WHERE airspace = %s AND (expires < now() OR holder = %s) RETURNING term",
                             (self.holder, datetime.timedelta(seconds=duration_s), self.airspace,
                              self.holder)).fetchone()
            if row is None:
                return None
            term = int(row[0])
            db.execute("INSERT INTO ansp_terms (airspace, term, holder, after_seq) SELECT %s, %s, %s, "
                       "COALESCE(MAX(seq), 0) FROM ansp_events WHERE airspace = %s",
                       (self.airspace, term, self.holder, self.airspace))
        self.term = term
        self._in_doubt = None  # a batch in doubt from an earlier term was either committed or fenced
        return term

    def renew(self, duration_s: float) -> bool:
        """Extend our lease by ``duration_s`` from now; False when it is no longer ours (deposed)."""
        if self.term is None:
            return False
        with self._use(self._writer, "renew the lease of") as db:
            cur = db.execute("UPDATE ansp_lease SET expires = now() + %s WHERE airspace = %s AND holder = %s "
                             "AND term = %s", (datetime.timedelta(seconds=duration_s), self.airspace, self.holder,
                                               self.term))
            return cur.rowcount == 1

    def resign(self) -> None:
        """Let the lease lapse at once (a clean stop), so a standby need not wait for it."""
        if self.term is None:
            return
        with self._use(self._writer, "give up the lease of") as db:
            db.execute("UPDATE ansp_lease SET expires = now() - INTERVAL '1 second' WHERE airspace = %s AND "
                       "holder = %s AND term = %s", (self.airspace, self.holder, self.term))
        self.term = None

    def leader(self) -> tuple[str, int, bool]:
        """``(holder, term, lapsed)`` of the lease now."""
        holder, term, lapsed = self._read("read the lease of", "SELECT holder, term, expires < now() FROM ansp_lease "
                                          "WHERE airspace = %s", (self.airspace,))[0]
        return holder, int(term), bool(lapsed)

    def terms(self) -> list[tuple[int, str, int]]:
        """Every term so far: ``(term, holder, last seq when it began)``."""
        rows = self._read("read the terms of", "SELECT term, holder, after_seq FROM ansp_terms WHERE airspace = %s "
                          "ORDER BY term", (self.airspace,))
        return [(int(t), h, int(s)) for t, h, s in rows]

    def event_terms(self) -> list[tuple[int, int]]:
        """``(seq, term)`` of every event, in seq order (who appended what: the audit of fencing)."""
        rows = self._read("read the event terms of", "SELECT seq, term FROM ansp_events WHERE airspace = %s "
                          "ORDER BY seq", (self.airspace,))
        return [(int(s), int(t)) for s, t in rows]

    # -- the log ----------------------------------------------------------------------------------
    def append(self, events: list[Event], *, snapshot: tuple[int, bytes] | None = None) -> None:
        """Commit ``events`` (consecutive seqs) and the optional ``(seq, snapshot)`` in one transaction,
        fenced by the lease term. Raises :class:`Fenced` when deposed, :class:`StoreUnavailable` when
        the database is unreachable (then the same call may be retried: see the module notes)."""
        if not events and snapshot is None:
            return
        if self.term is None:
            raise Fenced(f"cannot append to {self.path}: this ANSP does not hold the lease")
        rows = [(self.airspace, e.seq, self.term, encode(e)) for e in events]
        what = f"append events {events[0].seq}..{events[-1].seq} to" if events else "store a snapshot in"
        span = (events[0].seq, events[-1].seq) if events else None
        try:
            with self._use(self._writer, what) as db, db.transaction():
                if db.execute("SELECT term FROM ansp_lease WHERE airspace = %s AND holder = %s AND term = %s "
                              "FOR UPDATE", (self.airspace, self.holder, self.term)).fetchone() is None:
                    raise Fenced(f"cannot append to {self.path}: the lease of term {self.term} was taken over "
                                 "by another ANSP")
                if rows and self._in_doubt is not None and self._in_doubt[0] == span[0]:
                    if self._committed_before(db, rows):
                        rows = []
                if rows:
                    with db.cursor() as cur:
                        cur.executemany("INSERT INTO ansp_events (airspace, seq, term, body) VALUES (%s, %s, %s, %s)",
                                        rows)
                if snapshot is not None:
                    db.execute("INSERT INTO ansp_snapshots (airspace, seq, body) VALUES (%s, %s, %s) "
                               "ON CONFLICT (airspace, seq) DO UPDATE SET body = excluded.body",
                               (self.airspace, snapshot[0], snapshot[1]))
                    db.execute("DELETE FROM ansp_snapshots WHERE airspace = %s AND seq < %s",
                               (self.airspace, snapshot[0]))
        except StoreUnavailable:
            if span is not None:
                self._in_doubt = span  # the COMMIT may have happened: look before inserting again
            raise
        self._in_doubt = None

    def _committed_before(self, db: psycopg.Connection, rows: list[tuple]) -> bool:
        """Whether the in-doubt append of ``rows`` committed (all there with these bodies) or not (none)."""
        found = dict(db.execute("SELECT seq, body FROM ansp_events WHERE airspace = %s AND seq >= %s AND seq <= %s",
                                (self.airspace, rows[0][1], rows[-1][1])).fetchall())
        if not found:
            return False
        if len(found) == len(rows) and all(bytes(found[r[1]]) == r[3] for r in rows):
            return True
        raise StoreError(f"{self.path}: events {rows[0][1]}..{rows[-1][1]} in the database are not the ones this "
                         "ANSP appended: another writer forked the log")

    def last_seq(self) -> int:
        return int(self._read("read the last seq of", "SELECT COALESCE(MAX(seq), 0) FROM ansp_events "
                              "WHERE airspace = %s", (self.airspace,))[0][0])

    def events(self, after: int = 0, limit: int | None = None) -> Iterator[Event]:
        """Events with ``seq > after`` in order (at most ``limit``)."""
        rows = self._read(f"read the events after {after} from",
                          "SELECT seq, body FROM ansp_events WHERE airspace = %s AND seq > %s ORDER BY seq"
                          + ("" if limit is None else " LIMIT %s"),
                          (self.airspace, after) if limit is None else (self.airspace, after, limit))
        return check_rows(rows, after, self.path)

    def put_snapshot(self, seq: int, data: bytes) -> None:
        """Keep the snapshot ``data`` taken at ``seq`` (and drop older ones), fenced like an append."""
        self.append([], snapshot=(seq, data))

    def latest_snapshot(self) -> tuple[int, bytes] | None:
        rows = self._read("read the snapshot of", "SELECT seq, body FROM ansp_snapshots WHERE airspace = %s "
                          "ORDER BY seq DESC LIMIT 1", (self.airspace,))
        return None if not rows else (int(rows[0][0]), bytes(rows[0][1]))

    def _read(self, what: str, sql: str, params: tuple) -> list[tuple]:
        """The rows of a query on the reader connection; a read is safe to repeat, so a connection
        found lost is replaced once before :class:`StoreUnavailable` is raised."""
        for attempt in (1, 2):
            try:
                with self._use(self._reader, what) as db:
                    return db.execute(sql, params).fetchall()
            except StoreUnavailable:
                if attempt == 2:
                    raise
        raise AssertionError("unreachable")


def _first_line(exc: BaseException | None) -> str:
    return str(exc).strip().splitlines()[0] if exc is not None and str(exc).strip() else type(exc).__name__


def _redact(url: str) -> str:
    """``url`` without a password."""
    try:
        info = psycopg.conninfo.conninfo_to_dict(url)
    except psycopg.ProgrammingError:
        return "postgresql://?"
    g = info.get
    return f"postgresql://{g('user', '')}@{g('host', '')}:{g('port', '5432')}/{g('dbname', '')}"
