"""Several ANSP processes on one PostgreSQL log through a real mosquitto: SIGKILL of the leader (a
standby takes over), SIGKILL of PostgreSQL itself (a bounded retry, nothing lost)."""

from __future__ import annotations

import asyncio
import os
import signal
import sys
import time
from pathlib import Path

import pytest

from utm_gcs.ansp import Ansp, PlanRejected, checksum, fingerprint
from utm_gcs.ansp.messages import OperationAccepted, OperationReleased
from utm_gcs.io import MqttSettings, MqttTransport, OperatorClient, Topics

pytest.importorskip("psycopg", reason="psycopg is not installed (pip install -e '.[test]')")
from utm_gcs.ansp.pgstore import PgEventStore  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
PASSWORD = "utm-test-password"


class AnspProcess:
    """``utm-gcs ansp`` on a PostgreSQL store; its stdout lines are collected as they come."""

    def __init__(self, proc: asyncio.subprocess.Process, name: str) -> None:
        self.proc, self.name = proc, name
        self.lines: list[tuple[float, str]] = []
        self._new = asyncio.Event()
        self._reader = asyncio.create_task(self._read())

    @classmethod
    async def start(cls, broker, url: str, airspace: str, folder: Path, name: str, *extra: str) -> AnspProcess:
        pw = folder / "pw"
        pw.write_text(PASSWORD + "\n")
        err = open(folder / f"{name}.err", "wb")
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "utm_gcs", "ansp", "--mqtt", f"mqtt://ansp@127.0.0.1:{broker.port}",
            "--password-file", str(pw), "--airspace", airspace, "--scenario", "fig2", "--store", url, *extra,
            cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=asyncio.subprocess.PIPE, stderr=err)
        err.close()
        return cls(proc, name)

    async def _read(self) -> None:
        while line := await self.proc.stdout.readline():
            self.lines.append((time.monotonic(), line.decode().strip()))
            self._new.set()

    async def line(self, prefix: str, timeout: float = 60.0) -> tuple[float, str]:
        """The first line starting with ``prefix`` (waiting for it); its arrival time and text."""
        async with asyncio.timeout(timeout):
            while True:
                for t, text in self.lines:
                    if text.startswith(prefix):
                        return t, text
                if self._reader.done():
                    raise AssertionError(f"{self.name} ended (rc {self.proc.returncode}) without {prefix!r}: "
                                         f"{self.lines}")
                self._new.clear()
                await self._new.wait()

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)

    async def stop(self) -> None:
        if self.proc.returncode is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                async with asyncio.timeout(20):
                    await self.proc.wait()
            except TimeoutError:
                self.proc.kill()
                await self.proc.wait()
        await self._reader


def _connect(broker, user: str):
    s = MqttSettings("127.0.0.1", broker.port, user, PASSWORD)
    return lambda: MqttTransport(s, client_id=f"test-{user}-{time.monotonic_ns()}")


class Traffic:
    """Operators planning fig2's operations and releasing each one, over and over: every
    acknowledged acceptance and release is kept with the seq it was acknowledged at."""

    def __init__(self, clients: list[OperatorClient], sc) -> None:
        self.clients, self.sc = clients, sc
        self.accepted: dict[str, int] = {}
        self.released: dict[str, int] = {}
        self.rejected: list[str] = []
        self.stop = asyncio.Event()
        self.progress = asyncio.Condition()

    async def run(self, c: OperatorClient, first: int) -> None:
        ops = self.sc.operations
        k = first
        while not self.stop.is_set():
            op = ops[k % len(ops)]
            op_id = f"{c.name}-{k}"
            k += len(self.clients)
            try:
                await c.plan(op.start, op.goal, op.t0, op_id=op_id, timeout=40)
            except PlanRejected as exc:
                self.rejected.append(f"{op_id}: {exc.reason}")
                continue
            self.accepted[op_id] = c.replica.ledger.ops[op_id].seq
            self.released[op_id] = await c.release(op_id, timeout=40)
            async with self.progress:
                self.progress.notify_all()

    async def acknowledged(self, n: int, timeout: float = 60.0) -> None:
        """Wait until ``n`` more operations were accepted and released."""
        goal = len(self.released) + n
        async with asyncio.timeout(timeout), self.progress:
            await self.progress.wait_for(lambda: len(self.released) >= goal)


async def _operators(broker, sc, airspace: str, n: int):
    import contextlib

    stack = contextlib.AsyncExitStack()
    clients = [await stack.enter_async_context(OperatorClient(_connect(broker, f"p1-{i}"), sc, f"p1-{i}",
                                                              Topics(airspace))) for i in range(n)]
    return stack, clients


def _audit(sc, url: str, airspace: str, traffic: Traffic, clients: list[OperatorClient]) -> tuple[list, list]:
    """Every acknowledged acceptance and release is in the log once, at its seq; returns the log's
    terms and the (seq, term) of every event."""
    with PgEventStore(url, airspace, fingerprint(sc)) as st:
        events = list(st.events())
        terms, event_terms = st.terms(), st.event_terms()
    accepted = [e for e in events if isinstance(e, OperationAccepted)]
    assert len({e.op_id for e in accepted}) == len(accepted)  # no operation accepted twice
    at = {e.op_id: e.seq for e in accepted}
    released = {e.op_id: e.seq for e in events if isinstance(e, OperationReleased)}
    assert traffic.accepted and all(at.get(op) == seq for op, seq in traffic.accepted.items())
    assert all(released.get(op) == seq for op, seq in traffic.released.items())
    # what the log holds beyond the acknowledgements: only plans that gave up and were released
    assert set(at) - set(traffic.accepted) <= set(released)
    state = Ansp(sc, events=events)
    for c in clients:
        assert c.replica.seq == state.seq
        assert checksum(c.replica.ledger.d, c.replica.ledger.q) == checksum(state.ledger.d, state.ledger.q)
    return terms, event_terms


async def test_sigkill_of_the_leader_five_times_a_standby_leads_and_nothing_is_lost(mosquitto, fig2, pg_url,
                                                                                  tmp_path) -> None:
    airspace = "failover"
    leader = await AnspProcess.start(mosquitto, pg_url, airspace, tmp_path, "ansp-0")
    await leader.line("ansp ready")
    standby = await AnspProcess.start(mosquitto, pg_url, airspace, tmp_path, "ansp-1")
    await standby.line("ansp standby")
    stack, clients = await _operators(mosquitto, fig2, airspace, 4)
    traffic = Traffic(clients, fig2)
    procs = [leader, standby]
    takeovers = []
    try:
        async with stack:
            workers = [asyncio.create_task(traffic.run(c, i)) for i, c in enumerate(clients)]
            await traffic.acknowledged(4)
            for n in range(5):
                await traffic.acknowledged(3)  # the operators plan through every takeover
                leader.kill()
                killed = time.monotonic()
                # a fresh standby starts at once; whichever standby takes the lease leads
                fresh = await AnspProcess.start(mosquitto, pg_url, airspace, tmp_path, f"ansp-{n + 2}")
                procs.append(fresh)
                ready = {asyncio.ensure_future(p.line("ansp ready", timeout=30)): p for p in (standby, fresh)}
                done, waiting = await asyncio.wait(ready, return_when=asyncio.FIRST_COMPLETED)
                for w in waiting:
                    w.cancel()
                first = done.pop()
                t_ready, text = first.result()
                takeovers.append((round(t_ready - killed, 2), text))
                await leader.proc.wait()
                leader = ready[first]
                standby = fresh if leader is standby else standby
                await standby.line("ansp standby")
            await traffic.acknowledged(3)
            traffic.stop.set()
            await asyncio.gather(*workers)
            with PgEventStore(pg_url, airspace, fingerprint(fig2)) as st:
                last = st.last_seq()
            for c in clients:
                await c.wait_synced(last, timeout=30)
            terms, event_terms = _audit(fig2, pg_url, airspace, traffic, clients)
    finally:
        for p in procs:
            await p.stop()
    print("takeovers (s after SIGKILL):", [dt for dt, _ in takeovers], "load", os.getloadavg())
    assert all(dt < 3.0 for dt, _ in takeovers), takeovers  # a standby led within 3 s every time
    assert [int(text.rsplit("term=", 1)[1]) for _, text in takeovers] == [t for t, _, _ in terms[1:6]]
    assert len(terms) == 6 and len({h for _, h, _ in terms}) == 6  # six leaders, one per term
    # no two leaders ever appended: terms only rise along the log, and no event of a term lies
    # after the seq at which a later term began
    seqs_terms = [t for _, t in event_terms]
    assert seqs_terms == sorted(seqs_terms) and set(seqs_terms) == {t for t, _, _ in terms}
    for seq, term in event_terms:
        assert all(seq <= after for t, _, after in terms if t > term)
    assert [s for s, _ in event_terms] == list(range(1, len(event_terms) + 1))


async def _said(path: Path, text: str, timeout: float = 30.0) -> str:
    """Wait until the file ``path`` (a process's stderr) contains ``text``; returns its contents."""
    async with asyncio.timeout(timeout):
        while text not in (found := path.read_text(errors="replace")):
            await asyncio.sleep(0.05)
    return found


async def test_sigkill_of_postgresql_is_retried_within_a_bound_and_loses_nothing(mosquitto, fig2, own_postgres,
                                                                                tmp_path) -> None:
    airspace, url = "pgkill", own_postgres.url
    ansp = await AnspProcess.start(mosquitto, url, airspace, tmp_path, "ansp-0", "--store-retry-s", "8")
    procs = [ansp]
    await ansp.line("ansp ready")
    stack, clients = await _operators(mosquitto, fig2, airspace, 3)
    traffic = Traffic(clients, fig2)
    try:
        async with stack:
            workers = [asyncio.create_task(traffic.run(c, i)) for i, c in enumerate(clients)]
            await traffic.acknowledged(4)
            # 1. the database dies mid-run and comes back within the bound: the ANSP says so, waits, goes on
            await asyncio.to_thread(own_postgres.kill)
            err = await _said(tmp_path / "ansp-0.err", "retrying for up to 8 s")
            assert "the database connection was lost" in err or "the database is unreachable" in err
            await asyncio.to_thread(own_postgres.start)
            await _said(tmp_path / "ansp-0.err", "the event store is back")
            await traffic.acknowledged(4)
            assert ansp.proc.returncode is None
            # 2. it stays away: the ANSP stops after the bound, with a clear error, having answered
            # nothing it did not store
            await asyncio.to_thread(own_postgres.kill)
            async with asyncio.timeout(60):
                rc = await ansp.proc.wait()
            assert rc != 0
            assert "still unreachable after 8 s of retries" in (tmp_path / "ansp-0.err").read_text()
            traffic.stop.set()
            # 3. once it is back, a restarted ANSP answers what was left waiting; nothing was lost
            await asyncio.to_thread(own_postgres.start)
            ansp = await AnspProcess.start(mosquitto, url, airspace, tmp_path, "ansp-1")
            procs.append(ansp)
            await ansp.line("ansp ready")
            await asyncio.gather(*workers)
            with PgEventStore(url, airspace, fingerprint(fig2)) as st:
                last = st.last_seq()
            for c in clients:
                await c.wait_synced(last, timeout=30)
            _audit(fig2, url, airspace, traffic, clients)
    finally:
        for p in procs:
            await p.stop()
