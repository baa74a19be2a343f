"""Bytes on the wire per accepted operation, and accepted operations per second through mosquitto.

Part 1 (deterministic, no broker): the fig2 operations planned one after another through the
ANSP machine. For each accepted operation we count what our wire sends — the plan request,
the reply, and the ``OperationAccepted`` event every operator receives — against what the
paper's Algorithm 1 sends: the whole κ(Ω) array after every report (line 14), |Ω| float64
values, also given zlib-compressed for fairness. Both are per receiving operator; both
scale the same way with the number of operators, so their ratio is the figure.

Part 2 (a real mosquitto on a free loopback port): ``utm-gcs ansp`` in one process and 20
operator clients in two ``utm-gcs operator`` processes plan the scenario concurrently. We
report accepted operations per second (first plan request to last acceptance) and the bytes
the ANSP actually received and published per accepted operation, stale retries and snapshot
refreshes included.

Usage: ``python bench/wire.py [--scenario fig2] [--skip-mqtt]``; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mission.planners import plan_operation  # noqa: E402
from mission.scenario import load_scenario  # noqa: E402
from utm_gcs.ansp import Ansp, PlanRequest, Replica, encode  # noqa: E402
from utm_gcs.io.broker import LocalMosquitto  # noqa: E402
from utm_gcs.io.topics import Topics  # noqa: E402


def mqtt_publish_bytes(topic: str, payload_len: int) -> int:
    """Size of an MQTT 3.1.1 QoS 1 PUBLISH packet: header, remaining length, topic, packet id, payload."""
    rest = 2 + len(topic.encode()) + 2 + payload_len
    varint = 1 if rest < 128 else 2 if rest < 16384 else 3 if rest < 2097152 else 4
    return 1 + varint + rest


def wire_sizes(name: str) -> dict:
    sc = load_scenario(name)
    ansp, rep, topics = Ansp(sc), Replica(sc), Topics(name)
    event_b, request_b, reply_b, kappa_z = [], [], [], []
    for n, op in enumerate(sc.operations):
        plan = plan_operation(rep.ledger.costmap, op, "exact", sc.planner)
        req = encode(PlanRequest(f"op.{n}", op.op_id, rep.seq, plan.cells))
        out = ansp.receive("op", req)
        (ev,) = out.events
        body = encode(ev)
        rep.receive_event(body)
        event_b.append(mqtt_publish_bytes(topics.events, len(body)))
        request_b.append(mqtt_publish_bytes(topics.requests("op"), len(req)))
        reply_b.append(mqtt_publish_bytes(topics.replies("op"), len(encode(out.replies[0][1]))))
        if n % 10 == 0:
            kappa_z.append(len(zlib.compress(ansp.ledger.airspace.kappa().tobytes(), 6)))
    omega = sc.grid.size
    kappa_raw = mqtt_publish_bytes("kappa", omega * 8)
    ev_mean = float(np.mean(event_b))
    return {
        "scenario": name, "grid": list(sc.grid.shape), "omega": omega, "operations": len(event_b),
        "event_bytes_per_op": round(ev_mean, 1),
        "request_bytes_per_op": round(float(np.mean(request_b)), 1),
        "reply_bytes_per_op": round(float(np.mean(reply_b)), 1),
        "kappa_broadcast_bytes_float64": kappa_raw,
        "kappa_broadcast_bytes_zlib": round(float(np.mean(kappa_z)), 1),
        "ratio_vs_float64": round(kappa_raw / ev_mean, 1),
        "ratio_vs_zlib": round(float(np.mean(kappa_z)) / ev_mean, 1),
        "snapshot_bytes_final": len(ansp.ledger.snapshot()),
        "note": "per receiving operator and accepted operation, MQTT framing included; the paper sends κ(Ω) "
                "after every report, we send one OperationAccepted event",
    }


def _cli(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "utm_gcs", *args], cwd=ROOT, env=env, **kw)


def through_mosquitto(name: str, n_operators: int = 20, n_processes: int = 2) -> dict:
    sc = load_scenario(name)
    n_ops = len(sc.operations)
    per = n_operators // n_processes
    users = ["ansp"] + [f"b{p}-{n}" for p in range(n_processes) for n in range(per)]
    with tempfile.TemporaryDirectory() as tmp, LocalMosquitto(Path(tmp) / "broker", users, "bench-pw") as broker:
        pw = Path(tmp) / "pw"
        pw.write_text("bench-pw\n")
        ansp = _cli("ansp", "--mqtt", f"mqtt://ansp@127.0.0.1:{broker.port}", "--password-file", str(pw),
                    "--airspace", "bench", "--scenario", name, "--store", str(Path(tmp) / "store"),
                    stdout=subprocess.PIPE, text=True)
        assert ansp.stdout.readline().startswith("ansp ready")
        procs = [_cli("operator", "--mqtt", f"mqtt://127.0.0.1:{broker.port}", "--password-file", str(pw),
                      "--airspace", "bench", "--scenario", name, "--name", f"b{p}", "--clients", str(per),
                      "--ops", f"{p}::{n_processes}", "--out", str(Path(tmp) / f"b{p}.json"),
                      stdout=subprocess.DEVNULL, stderr=open(Path(tmp) / f"b{p}.log", "w")) for p in range(n_processes)]
        codes = [p.wait(600) for p in procs]
        ansp.send_signal(signal.SIGTERM)
        out, _ = ansp.communicate(timeout=30)
        stats = json.loads(next(line for line in out.splitlines() if line.startswith("{")))
        for p in range(n_processes):
            if codes[p] not in (0, 4) or not (Path(tmp) / f"b{p}.json").exists():
                raise RuntimeError(f"operator process {p} failed: {(Path(tmp) / f'b{p}.log').read_text()[-3000:]}")
        results = [json.loads((Path(tmp) / f"b{p}.json").read_text()) for p in range(n_processes)]
    accepted = sum(len(r["accepted"]) for r in results)
    elapsed = max(r["t_end"] for r in results) - min(r["t_start"] for r in results)
    bytes_out = sum(stats["bytes_out"].values())
    return {
        "scenario": name, "operators": n_operators, "processes": n_processes, "exit_codes": codes,
        "accepted": accepted, "failed": sum(len(r["failed"]) for r in results),
        "stale_replans": sum(r["stale_rejections"] for r in results),
        "elapsed_s": round(elapsed, 3), "accepted_per_s": round(accepted / elapsed, 1),
        "ansp_payload_bytes_in_per_op": round(stats["bytes_in"] / accepted, 1),
        "ansp_payload_bytes_out_per_op": round(bytes_out / accepted, 1),
        "ansp_bytes_out_by_kind": stats["bytes_out"],
        "failure_reasons": sorted({f["reason"] for r in results for f in r["failed"]}),
        "operations": n_ops,
        "note": "payload bytes as published once by the ANSP (the broker fans events out to each subscriber)",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="fig2")
    ap.add_argument("--mqtt-scenario", action="append", default=None,
                    help="scenario(s) for the mosquitto run (default: fig2 and fig2-dense)")
    ap.add_argument("--skip-mqtt", action="store_true")
    args = ap.parse_args()
    t0 = time.time()
    report = {"wire": wire_sizes(args.scenario)}
    if not args.skip_mqtt:
        report["mosquitto"] = [through_mosquitto(s) for s in (args.mqtt_scenario or ["fig2", "fig2-dense"])]
    report["bench_s"] = round(time.time() - t0, 1)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
