"""ANSP and operators through a real mosquitto: concurrency across processes, access control,
malformed payloads, SIGKILL of the ANSP, and a broker restart."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mission.metrics import airspace_metrics
from utm_gcs.ansp import Ansp, EventStore, PlanRejected, checksum, fingerprint
from utm_gcs.ansp.audit import sequential_replay
from utm_gcs.io.errors import BusClosed
from utm_gcs.io import MqttSettings, MqttTransport, OperatorClient, Topics

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def _connect(broker, user: str, password: str | None = None):
    s = MqttSettings("127.0.0.1", broker.port, user, password or _password())
    return lambda: MqttTransport(s, client_id=f"test-{user}-{time.monotonic_ns()}")


def _password() -> str:
    return "utm-test-password"


def _cli(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "utm_gcs", *args], cwd=ROOT, env=env, **kw)


def _start_ansp(broker, store: Path, airspace: str, scenario: str = "fig2") -> subprocess.Popen:
    pw = store.parent / "pw"
    pw.write_text(_password() + "\n")
    proc = _cli("ansp", "--mqtt", f"mqtt://ansp@127.0.0.1:{broker.port}", "--password-file", str(pw),
                "--airspace", airspace, "--scenario", scenario, "--store", str(store), stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line.startswith("ansp ready"):
        proc.kill()
        raise AssertionError(f"ANSP did not start: {line!r} {_finish(proc, 10)[1][-2000:]}")
    return proc


def _start_operators(broker, tmp: Path, airspace: str, prefix: str, ops: str, until: int) -> subprocess.Popen:
    pw = tmp / "pw"
    pw.write_text(_password() + "\n")
    with open(tmp / f"{prefix}.log", "w") as log:  # the child keeps its own copy of the descriptor
        return _cli("operator", "--mqtt", f"mqtt://127.0.0.1:{broker.port}", "--password-file", str(pw), "--airspace",
                    airspace, "--scenario", "fig2", "--name", prefix, "--clients", "10", "--ops", ops, "--until-seq",
                    str(until), "--out", str(tmp / f"{prefix}.json"), stdout=subprocess.DEVNULL, stderr=log)


def _finish(proc: subprocess.Popen, timeout: float) -> tuple[int, str]:
    """Wait for a process, read what is left of its pipes and close them; returns (rc, stderr or log)."""
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    log = Path(proc.args[proc.args.index("--out") + 1]).with_suffix(".log") if "--out" in proc.args else None
    return proc.returncode, err or (log.read_text() if log and log.exists() else "")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    _finish(proc, 20)


def _ansp_from_store(sc, store: Path, airspace: str) -> Ansp:
    with EventStore(store, airspace, fingerprint(sc)) as st:
        return Ansp(sc, events=list(st.events()))


def _replay_matches(sc, ansp: Ansp, n_ops: int) -> None:
    """The sequential run in acceptance order gives the very same plans, d and overload."""
    report = sequential_replay(sc, ansp.ledger, sc.operations)
    assert len(report.order) == n_ops and report.ok, report


def test_twenty_operators_in_two_processes_plan_fig2(mosquitto, fig2, tmp_path) -> None:
    store = tmp_path / "store"
    ansp = _start_ansp(mosquitto, store, "two-proc")
    try:
        procs = [_start_operators(mosquitto, tmp_path, "two-proc", f"p{n + 1}", f"{n}::2", 100) for n in range(2)]
        for p in procs:
            rc, err = _finish(p, 150)
            assert rc == 0, err
    finally:
        _stop(ansp)
    results = [json.loads((tmp_path / f"p{n}.json").read_text()) for n in (1, 2)]
    state = _ansp_from_store(fig2, store, "two-proc")
    assert state.seq == 100
    mine = checksum(state.ledger.d, state.ledger.q)
    for r in results:
        assert len(r["accepted"]) == 50 and r["failed"] == []
        assert r["replica_checksums"] == [mine] and r["replica_seq"] == 100  # all 10 replicas bit-identical
    assert sum(r["stale_rejections"] for r in results) > 0  # they really raced
    assert {a["seq"] for r in results for a in r["accepted"]} == set(range(1, 101))
    _replay_matches(fig2, state, 100)
    assert results[0]["overload"] == airspace_metrics(state.ledger.airspace).overload


@pytest.mark.parametrize("kill_at", [2, 15, 40])
def test_sigkill_of_the_ansp_mid_run_loses_no_acknowledged_event(mosquitto, fig2, tmp_path, kill_at) -> None:
    store = tmp_path / "store"
    airspace = f"kill{kill_at}"
    ansp = _start_ansp(mosquitto, store, airspace)
    ops = _start_operators(mosquitto, tmp_path, airspace, "p1", ":60", 60)
    try:
        db = store / f"{airspace}.sqlite"
        deadline = time.monotonic() + 60
        seen = 0
        while seen < kill_at and time.monotonic() < deadline:
            time.sleep(0.02)
            seen = sqlite3.connect(db).execute("SELECT COALESCE(MAX(seq), 0) FROM events").fetchone()[0]
        assert seen >= kill_at
        ansp.send_signal(signal.SIGKILL)
        _finish(ansp, 10)
        assert ops.poll() is None  # the operators are still at work, now without an ANSP
        time.sleep(0.5)
        ansp = _start_ansp(mosquitto, store, airspace)
        rc, err = _finish(ops, 120)
        assert rc == 0, err
    finally:
        _stop(ansp)
        if ops.poll() is None:
            ops.kill()
            _finish(ops, 10)
    result = json.loads((tmp_path / "p1.json").read_text())
    state = _ansp_from_store(fig2, store, airspace)
    assert len(result["accepted"]) == 60 and state.seq == 60
    with EventStore(store, airspace, fingerprint(fig2)) as st:
        logged = {e.op_id: (e.seq, e.cells.tolist()) for e in st.events()}
    for a in result["accepted"]:  # every acknowledged plan is on disk with its seq and cells
        assert logged[a["op"]] == (a["seq"], a["cells"])
    assert result["replica_checksums"] == [checksum(state.ledger.d, state.ledger.q)]
    _replay_matches(fig2, state, 60)


@contextlib.asynccontextmanager
async def _alice_and_bob(broker, sc, topics: Topics):
    async with OperatorClient(_connect(broker, "alice"), sc, "alice", topics) as alice, \
            OperatorClient(_connect(broker, "bob"), sc, "bob", topics) as bob:
        yield alice, bob


async def test_broker_restart_is_survived(own_mosquitto, small, tmp_path, run_ansp) -> None:
    t = Topics("restart")
    async with run_ansp(small, _connect(own_mosquitto, "ansp"), tmp_path, airspace="restart") as runner:
        async with _alice_and_bob(own_mosquitto, small, t) as (alice, bob):
            await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=20)
            await asyncio.to_thread(own_mosquitto.restart)
            await bob.plan((0, 0), (4, 0), 0, op_id="b1", timeout=30)  # planned after the broker came back
            await alice.plan((0, 4), (6, 4), 3, op_id="a2", timeout=30)
            seq = runner.service.seq
            assert seq == 3
            for c in (alice, bob):
                await c.wait_synced(seq, timeout=20)
                assert c.replica.ledger.d.tobytes() == runner.service.ansp.ledger.d.tobytes()
                assert c.connections >= 2
            assert runner.connections >= 2


async def test_a_cannot_release_bs_operation_by_either_route(mosquitto, small, tmp_path, run_ansp) -> None:
    t = Topics("acl")
    async with run_ansp(small, _connect(mosquitto, "ansp"), tmp_path, airspace="acl") as runner:
        async with _alice_and_bob(mosquitto, small, t) as (alice, bob):
            await bob.plan((0, 0), (4, 0), 0, op_id="b1", timeout=20)
            # route 1: alice writes into bob's request topic; the broker ACL drops it
            await alice.send_raw(b'{"kind":"release","req":"x1","op":"b1","reason":"aborted"}',
                                 topic=t.requests("bob"))
            # route 2: alice asks on her own topic; the ANSP's owner check refuses
            with pytest.raises(PlanRejected) as info:
                await alice.release("b1", "aborted", timeout=20)
            assert info.value.reason == "not-owner"
            await alice.plan((0, 4), (3, 4), 0, op_id="a1", timeout=20)  # the ANSP has seen all of it by now
            assert "b1" in runner.service.ansp.ledger.ops and runner.service.seq == 2
            assert await bob.release("b1", timeout=20) == 3
    with pytest.raises(BusClosed):
        async with _connect(mosquitto, "mallory", "wrong-password")():
            pass


async def test_malformed_payloads_get_an_error_reply_and_change_nothing(mosquitto, small, tmp_path, run_ansp) -> None:
    t = Topics("bad")
    async with run_ansp(small, _connect(mosquitto, "ansp"), tmp_path, airspace="bad") as runner:
        async with OperatorClient(_connect(mosquitto, "alice"), small, "alice", t) as alice:
            await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=20)
            before = (runner.service.seq, checksum(runner.service.ansp.ledger.d, runner.service.ansp.ledger.q))
            bad = [b"\x00\xff garbage", b"[1,2,3]", b'{"kind":"plan"}', b'{"kind":"warp","req":"r"}',
                   json.dumps({"kind": "plan", "req": "r5", "op": "x", "based_on": "1", "t0": 0,
                               "xy": [0, 0]}).encode(),
                   b'{"kind":"plan","req":"r6","op":"x","based_on":0,"t0":0,"xy":[0,0]}' + b" " * 400_000]
            for payload in bad:
                await alice.send_raw(payload)
            codes = [(await asyncio.wait_for(alice.errors.get(), 10)).code for _ in bad]
            assert codes == ["malformed", "malformed", "schema", "unknown-kind", "schema", "too-large"]
            assert (runner.service.seq, checksum(runner.service.ansp.ledger.d, runner.service.ansp.ledger.q)) == before
            assert runner.errors == len(bad)
            await alice.plan((0, 4), (3, 4), 0, op_id="a2", timeout=20)  # still serving
            assert runner.service.seq == before[0] + 1


async def test_a_duplicated_request_is_accepted_once(mosquitto, small, tmp_path, run_ansp) -> None:
    from utm_gcs.ansp import PlanRequest, encode

    t = Topics("dup")
    async with run_ansp(small, _connect(mosquitto, "ansp"), tmp_path, airspace="dup") as runner:
        async with OperatorClient(_connect(mosquitto, "alice"), small, "alice", t) as alice:
            await alice.wait_synced(0, timeout=20)
            request = encode(PlanRequest("dup-1", "d1", 0, np.array([[0, 0, 0], [1, 1, 0]])))
            for _ in range(3):  # what a QoS 1 redelivery or a re-send after a reconnect looks like
                await alice.send_raw(request)
            await alice.plan((0, 4), (3, 4), 0, op_id="a1", timeout=20)  # processed after the three
            assert runner.messages_in >= 4 and runner.service.seq == 2
            assert runner.service.ansp.ledger.ops["d1"].seq == 1
            await alice.wait_synced(2, timeout=20)
            assert alice.replica.ledger.d.tobytes() == runner.service.ansp.ledger.d.tobytes()


async def test_an_operator_cannot_kick_the_ansp_off_with_its_client_id(mosquitto, small, tmp_path, run_ansp) -> None:
    import aiomqtt

    from utm_gcs.io.serve import mqtt_connector

    ansp_connect = mqtt_connector(MqttSettings("127.0.0.1", mosquitto.port), _password())("ansp")
    async with run_ansp(small, ansp_connect, tmp_path, airspace="kick") as runner:
        # mallory takes the client id the ANSP had before (utm-<user>), and holds it
        async with aiomqtt.Client("127.0.0.1", mosquitto.port, username="mallory", password=_password(),
                                  identifier="utm-ansp"):
            async with OperatorClient(_connect(mosquitto, "alice"), small, "alice", Topics("kick")) as alice:
                await alice.plan((0, 0), (4, 0), 0, op_id="a1", timeout=20)
        assert runner.connections == 1 and runner.service.seq == 1


def _run_cli(*args: str, timeout: float = 60) -> tuple[int, str]:
    proc = _cli(*args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return _finish(proc, timeout)


def test_refused_credentials_and_a_missing_ansp_are_one_sentence_and_exit_1(mosquitto, tmp_path) -> None:
    bad = tmp_path / "bad"
    bad.write_text("not-the-password\n")
    good = tmp_path / "pw"
    good.write_text(_password() + "\n")
    url = f"mqtt://127.0.0.1:{mosquitto.port}"
    runs = {
        "ansp, wrong password": ("ansp", "--mqtt", url, "--password-file", str(bad), "--scenario", "fig1",
                                 "--store", str(tmp_path / "s")),
        "operator not in the password file": ("operator", "--mqtt", url, "--password-file", str(good),
                                              "--scenario", "fig1", "--name", "nobody", "--ops", ":1"),
        "no ANSP on the airspace": ("operator", "--mqtt", url, "--password-file", str(good), "--airspace", "empty",
                                    "--scenario", "fig1", "--name", "alice", "--ops", ":1", "--connect-timeout", "2"),
    }
    for what, argv in runs.items():
        rc, err = _run_cli(*argv)
        lines = err.strip().splitlines()
        assert rc == 1 and len(lines) == 1 and "Traceback" not in err, (what, err)
        assert ("refused" in err) if "no ANSP" not in what else ("no ANSP answered" in err), (what, err)


def test_the_ansp_exits_non_zero_at_once_when_its_store_fails(mosquitto, small, tmp_path) -> None:
    store = tmp_path / "store"
    ansp = _start_ansp(mosquitto, store, "diskfail", scenario="fig1")
    try:
        db = sqlite3.connect(store / "diskfail.sqlite")
        db.execute("DROP TABLE events")  # the disk loses the log under the running ANSP
        db.commit()
        db.close()

        async def ask() -> None:
            from utm_gcs.io.serve import mqtt_connector

            with contextlib.suppress(Exception):
                async with mqtt_connector(MqttSettings("127.0.0.1", mosquitto.port), _password())("alice")() as bus:
                    await bus.publish(Topics("diskfail").requests("alice"),
                                      b'{"kind":"plan","req":"r1","op":"a1","based_on":0,"t0":0,"xy":[0,0,1,0]}')
        asyncio.run(ask())
        rc, err = _finish(ansp, 20)
    finally:
        if ansp.poll() is None:
            ansp.kill()
            _finish(ansp, 10)
    assert rc == 1 and "cannot append events 1..1" in err and "Traceback" not in err, err
