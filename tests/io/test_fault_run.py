"""The fault run of issue 12: during one 600-operation run (fig2-dense, ten operator clients in
another process) the ANSP is SIGKILLed 10 times and the broker 3 times. Nothing acknowledged is
lost, nothing is accepted twice, nothing is reserved without its owner knowing, and the run goes
on soon after the broker is back."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.scenario import load_scenario
from utm_gcs.ansp import EventStore, checksum, fingerprint
from utm_gcs.ansp.ledger import Ledger
from utm_gcs.ansp.messages import OperationAccepted, OperationReleased
from utm_gcs.io.broker import LocalMosquitto, mosquitto_binary

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
PASSWORD = "utm-fault-password"
N_OPS = 600
ANSP_KILLS = [40 + 50 * n for n in range(10)]  # at these seqs on disk
BROKER_KILLS = [120, 270, 420]


def _cli(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "utm_gcs", *args], cwd=ROOT, env=env, **kw)


def _last_seq(db: Path) -> int:
    try:
        with sqlite3.connect(db, timeout=5) as c:
            return int(c.execute("SELECT COALESCE(MAX(seq), 0) FROM events").fetchone()[0])
    except sqlite3.Error:
        return 0  # not created yet


def test_kills_of_the_ansp_and_the_broker_lose_nothing(tmp_path) -> None:
    if mosquitto_binary() is None:
        pytest.skip("mosquitto is not installed")
    users = ["ansp"] + [f"f-{n}" for n in range(10)]
    pw = tmp_path / "pw"
    pw.write_text(PASSWORD + "\n")
    store, db = tmp_path / "store", tmp_path / "store" / "fault.sqlite"
    with LocalMosquitto(tmp_path / "broker", users, PASSWORD) as broker:
        url = f"mqtt://127.0.0.1:{broker.port}"

        def start_ansp() -> subprocess.Popen:
            with open(tmp_path / "ansp.log", "a") as log:  # the child keeps its own copy of the descriptor
                return _cli("ansp", "--mqtt", url.replace("//", "//ansp@"), "--password-file", str(pw), "--airspace",
                            "fault", "--scenario", "fig2-dense", "--store", str(store), stdout=subprocess.DEVNULL,
                            stderr=log)

        ansp = start_ansp()
        with open(tmp_path / "operators.log", "w") as log:
            ops = _cli("operator", "--mqtt", url, "--password-file", str(pw), "--airspace", "fault", "--scenario",
                       "fig2-dense", "--name", "f", "--clients", "10", "--ops", f":{N_OPS}", "--connect-timeout", "60",
                       "--out", str(tmp_path / "result.json"), stdout=subprocess.DEVNULL, stderr=log)
        recoveries, kills = [], sorted([(s, "ansp") for s in ANSP_KILLS] + [(s, "broker") for s in BROKER_KILLS])
        deadline = time.monotonic() + 240  # a bound on the whole run, far above what it needs
        try:
            for at, what in kills:
                while _last_seq(db) < at and ops.poll() is None and time.monotonic() < deadline:
                    time.sleep(0.02)
                assert ops.poll() is None, (tmp_path / "operators.log").read_text()[-3000:]
                if what == "ansp":
                    ansp.send_signal(signal.SIGKILL)
                    ansp.wait()
                    ansp = start_ansp()
                else:
                    broker.kill()
                    broker.start()
                    back, seq = time.monotonic(), _last_seq(db)
                    while _last_seq(db) == seq and time.monotonic() < deadline:
                        time.sleep(0.01)
                    recoveries.append(time.monotonic() - back)
            rc = ops.wait(max(1.0, deadline - time.monotonic()))
        finally:
            for p in (ops, ansp):
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
                    try:
                        p.wait(20)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait()
    assert rc == 0, (tmp_path / "operators.log").read_text()[-3000:]
    result = json.loads((tmp_path / "result.json").read_text())
    sc = load_scenario("fig2-dense")
    with EventStore(store, "fault", fingerprint(sc)) as st:
        events = list(st.events())
    accepted = [e for e in events if isinstance(e, OperationAccepted)]
    released = {e.op_id for e in events if isinstance(e, OperationReleased)}
    told = {a["op"]: (a["seq"], a["cells"]) for a in result["accepted"]}
    assert len(told) == N_OPS and result["failed"] == []
    assert len({e.op_id for e in accepted}) == len(accepted)  # none accepted twice
    on_disk = {e.op_id: (e.seq, e.cells.tolist()) for e in accepted}
    assert all(on_disk[op] == v for op, v in told.items())  # every acknowledged plan, with its seq and cells
    assert set(on_disk) - set(told) <= released  # anything else was released by its owner
    ledger = Ledger(sc)
    for e in events:
        ledger.apply(e)
    assert result["replica_checksums"] == [checksum(ledger.d, ledger.q)]
    print(json.dumps({"broker_recovery_s": [round(r, 2) for r in recoveries], "seq": ledger.seq}))
    assert len(recoveries) == 3 and max(recoveries) < 2.0, recoveries
