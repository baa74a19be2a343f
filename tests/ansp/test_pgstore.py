"""The PostgreSQL log shared by several ANSP processes: lease, terms, fencing, reconnects (a real server)."""

from __future__ import annotations

import numpy as np
import pytest

from utm_gcs.ansp import AnspService, PlanRequest, StoreError, encode, fingerprint
from utm_gcs.ansp.errors import Fenced, StoreUnavailable
from utm_gcs.ansp.messages import OperationAccepted

psycopg = pytest.importorskip("psycopg", reason="psycopg is not installed (pip install -e '.[test]')")
from utm_gcs.ansp.pgstore import PgEventStore  # noqa: E402

pytestmark = pytest.mark.integration


def _plan(svc: AnspService, sender: str, n: int):
    cells = np.array([[n, n % 12, 0], [n + 1, n % 12, 1]])
    return svc.receive(sender, encode(PlanRequest(f"{sender}.{n}", f"{sender}-{n}", svc.seq, cells)))


def test_a_deposed_leader_is_fenced_and_the_log_records_who_appended_what(small, pg_url) -> None:
    fp = fingerprint(small)
    with PgEventStore(pg_url, "a", fp, holder="A") as a, PgEventStore(pg_url, "a", fp, holder="B") as b:
        assert a.acquire(30.0) == 1 and b.acquire(30.0) is None  # A's lease holds: B stands by
        leader = AnspService(small, a)
        for n in range(3):
            _plan(leader, "alice", n)
        standby = AnspService(small, b)
        assert standby.seq == 3
        assert a.renew(0.0)  # A's lease now lapses at once (as if A stopped renewing)
        assert b.acquire(30.0) == 2
        with pytest.raises(Fenced, match="taken over"):
            _plan(leader, "alice", 3)  # decided in A's memory, refused by the fence: never acknowledged
        assert not a.renew(30.0) and a.acquire(30.0) is None
        with pytest.raises(StoreError, match="earlier write failed"):
            _plan(leader, "alice", 4)
        assert standby.follow() == 0 and standby.seq == 3
        # the re-sent request of an acknowledged plan gets its first answer from the new leader
        again = standby.receive("alice", encode(PlanRequest("alice.1", "alice-1", 1, np.array([[1, 1, 0], [2, 1, 1]]))))
        assert again.events == [] and again.replies[0][1].seq == 2
        _plan(standby, "bob", 7)
        assert b.event_terms() == [(1, 1), (2, 1), (3, 1), (4, 2)]
        assert b.terms() == [(1, "A", 0), (2, "B", 3)]
        assert b.leader()[:2] == ("B", 2)


def test_a_leader_paused_inside_an_append_does_not_block_the_takeover(small, pg_url) -> None:
    import threading

    fp = fingerprint(small)
    with PgEventStore(pg_url, "a", fp, holder="A", idle_in_transaction_s=0.5) as a, \
            PgEventStore(pg_url, "a", fp, holder="B") as b:
        assert a.acquire(0.0) == 1  # a lease that lapses at once
        db = a._writer.get()  # A stops between the fence and its COMMIT, holding the lease row's lock
        db.execute("BEGIN")
        db.execute("SELECT term FROM ansp_lease WHERE airspace = 'a' FOR UPDATE")
        took: list[int | None] = []
        taker = threading.Thread(target=lambda: took.append(b.acquire(30.0)))
        taker.start()
        taker.join(60)  # the server ends A's idle transaction, and the takeover goes through
        assert took == [2]
        late = [OperationAccepted(1, "x", "alice", np.array([[0, 0, 0]]))]
        with pytest.raises(StoreUnavailable, match="idle-in-transaction"):  # A wakes: its session was ended
            a.append(late)
        with pytest.raises(Fenced):  # and the retry, on a new connection, finds A deposed
            a.append(late)
        assert b.event_terms() == []


def test_an_in_doubt_append_is_retried_without_a_second_copy(small, pg_url) -> None:
    fp = fingerprint(small)
    with PgEventStore(pg_url, "a", fp) as st:
        st.acquire(30.0)
        evs = [OperationAccepted(s, f"o{s}", "alice", np.array([[s, 0, 0]])) for s in (1, 2, 3)]
        st.append(evs)
        st._in_doubt = (1, 3)  # as after a COMMIT whose answer was cut off
        st.append(evs)  # it had committed: nothing is written twice, nothing raised
        assert [e.seq for e in st.events()] == [1, 2, 3]
        st._in_doubt = (1, 3)
        with pytest.raises(StoreError, match="forked"):
            st.append([OperationAccepted(s, f"x{s}", "alice", np.array([[s, 1, 0]])) for s in (1, 2, 3)])


def test_a_lost_connection_is_unavailable_once_then_reconnected(small, pg_url) -> None:
    fp = fingerprint(small)
    with PgEventStore(pg_url, "a", fp) as st:
        st.acquire(30.0)
        svc = AnspService(small, st)
        _plan(svc, "alice", 0)
        with psycopg.connect(pg_url, autocommit=True) as admin:  # the server ends our sessions
            n = admin.execute("SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
                              "WHERE application_name = 'utm-gcs-ansp'").fetchone()[0]
        assert n == 2  # the writer and the reader
        out = svc.decide("alice", encode(PlanRequest("alice.1", "alice-1", 1, np.array([[1, 1, 0]]))))
        with pytest.raises(StoreUnavailable, match="connection was lost"):
            svc.commit(out.events)
        svc.commit(out.events)  # the same batch again, on a new connection
        assert [e.seq for e in st.events()] == [1, 2] and st.last_seq() == 2


def test_an_unreachable_server_is_a_clear_error(small) -> None:
    from utm_gcs.io.broker import free_port

    with pytest.raises(StoreUnavailable, match="unreachable"):
        PgEventStore(f"postgresql://nobody@127.0.0.1:{free_port()}/x", "a", fingerprint(small), connect_timeout_s=1)
