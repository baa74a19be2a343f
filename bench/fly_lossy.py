"""``utm-gcs fly`` of fig1 (4 vehicles) through a lossy radio: drop, duplication and jitter each way.

For every mode (GUIDED, AUTO) and drop rate (10/20/30 % by default) runs ``--runs`` flights, each
with a fresh ``vehicle-sim --shared`` fleet and a fresh ``python -m vehicle_sim.relay`` between it
and ``utm-gcs fly`` (5 % duplication and a delay of 0..0.1 / speed-up wall seconds, 0-100 ms of
vehicle time, each way on top of the drop rate); prints one JSON document: per run the exit status,
operations completed, plan steps in the reserved cell, wall and CPU time (the three processes) and
the load average; then per mode and drop rate the runs that completed 4/4 with >= 98 % of the run's plan steps in cell.

    python bench/fly_lossy.py                          # 5 runs x 2 modes x 3 drop rates (~1 h)
    python bench/fly_lossy.py --runs 1 --drops 0.3 --modes guided
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _port(proc: subprocess.Popen, pattern: str, until: str | None = None) -> int:
    port = None
    for line in proc.stdout:  # type: ignore[union-attr]
        m = re.search(pattern, line)
        if m:
            port = int(m.group(1))
        if until is None and port is not None or until is not None and line.startswith(until):
            break
    if port is None:
        raise RuntimeError(f"{proc.args[2:4]}: printed no port")
    return port


def fly_once(plans: Path, out: Path, *, mode: str, drop: float, dup: float, jitter_s: float, speedup: float,
             seed: int, timeout_s: float) -> dict:
    """One fly run of ``plans`` through a relay; the row of the JSON document."""
    from mission.scenario import load_scenario

    g = load_scenario("fig1").grid
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cpu0, wall0, load0 = _children_cpu_s(), time.monotonic(), os.getloadavg()[0]
    sim = subprocess.Popen([sys.executable, "-m", "vehicle_sim", "--count", "4", "--udp", "127.0.0.1:0", "--shared",
                            "--home", f"{g.origin_lat_deg},{g.origin_lon_deg},10", "--speedup", str(speedup),
                            "--boot-time", "1", "--wind", "2,250", "--noise", "0.2", "--seed", str(seed)],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    relay = None
    try:
        sim_port = _port(sim, r"udp:127\.0\.0\.1:(\d+)", until="ready")
        relay = subprocess.Popen([sys.executable, "-m", "vehicle_sim.relay", "--to", f"127.0.0.1:{sim_port}",
                                  "--drop", str(drop), "--dup", str(dup), "--jitter", str(jitter_s),
                                  "--seed", str(seed)], stdout=subprocess.PIPE, text=True, env=env)
        relay_port = _port(relay, r"relay udp:127\.0\.0\.1:(\d+)")
        log = out / "flight.jsonl"
        cmd = [sys.executable, "-m", "utm_gcs", "fly", str(plans), "--connect", f"udpout:127.0.0.1:{relay_port}",
               "--mode", mode, "--log", str(log), "--tlog", str(out / "flight.tlog"), "--timeout", str(timeout_s)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s + 120, env=env)
            code, tail = proc.returncode, (proc.stdout + proc.stderr).strip().splitlines()[-3:]
        except subprocess.TimeoutExpired:
            code, tail = None, ["timed out"]
    finally:
        for p in (relay, sim):
            if p is not None:
                p.terminate()
                p.wait(timeout=10)
    counts = {}
    if relay is not None:
        last = relay.stdout.read().strip().splitlines()  # type: ignore[union-attr]
        counts = json.loads(last[-1]) if last and last[-1].startswith("{") else {}
        relay.stdout.close()  # type: ignore[union-attr]
    sim.stdout.close()  # type: ignore[union-attr]
    reports = []
    if (out / "flight.jsonl").exists():
        reports = [x["report"] for x in map(json.loads, (out / "flight.jsonl").read_text().splitlines())
                   if "report" in x]
    steps = sum(r["steps"] for r in reports)
    row = {"mode": mode, "drop": drop, "exit": code, "completed": sum(r["status"] == "completed" for r in reports),
           "operations": len(reports), "steps": steps, "steps_in_cell": sum(r["steps_in_cell"] for r in reports),
           "conformance": round(sum(r["steps_in_cell"] for r in reports) / steps, 4) if steps else None,
           "conformance_min_op": min((r["conformance"] for r in reports), default=None),
           "landed": sum(bool(r.get("landed")) for r in reports),
           "wall_s": round(time.monotonic() - wall0, 1), "cpu_s": round(_children_cpu_s() - cpu0, 1),
           "load_avg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)], "relay": counts}
    if code != 0:
        row["tail"] = tail
        row["reasons"] = [r["reason"] for r in reports if r["status"] != "completed"]
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=5, help="runs per mode and drop rate (default 5)")
    p.add_argument("--modes", default="guided,auto", help="comma-separated (default guided,auto)")
    p.add_argument("--drops", default="0.1,0.2,0.3", help="drop rates each way (default 0.1,0.2,0.3)")
    p.add_argument("--dup", type=float, default=0.05, help="duplication probability each way (default 0.05)")
    p.add_argument("--jitter", type=float, default=None,
                   help="delay 0..JITTER wall s each way (default 0.1 / speed-up: 0-100 ms of vehicle time, as "
                        "0-50 ms at speed-up 2 in the issue)")
    p.add_argument("--speedup", type=float, default=8.0, help="simulator speed-up (default 8)")
    p.add_argument("--timeout", type=float, default=300.0, help="utm-gcs fly --timeout (default 300)")
    args = p.parse_args()
    if args.jitter is None:
        args.jitter = 0.1 / args.speedup
    result: dict = {"cores": os.cpu_count(), "load_avg_before": os.getloadavg(), "speedup": args.speedup,
                    "dup": args.dup, "jitter_s": args.jitter, "runs": [], "totals": {}}
    with tempfile.TemporaryDirectory(prefix="fly-lossy-") as tmp:
        plans = Path(tmp) / "plans.json"
        subprocess.run([sys.executable, "-m", "utm_gcs", "plan", "fig1", "--out", str(plans)], check=True,
                       capture_output=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        for mode in args.modes.split(","):
            for drop in (float(d) for d in args.drops.split(",")):
                ok = 0
                for n in range(args.runs):
                    out = Path(tmp) / f"{mode}-{drop}-{n}"
                    out.mkdir()
                    row = fly_once(plans, out, mode=mode, drop=drop, dup=args.dup, jitter_s=args.jitter,
                                   speedup=args.speedup, seed=n, timeout_s=args.timeout)
                    result["runs"].append(row)
                    good = row["exit"] == 0 and row["completed"] == 4 and (row["conformance"] or 0) >= 0.98
                    ok += good
                    print(f"{mode} drop {drop:.0%} run {n + 1}: exit {row['exit']}, {row['completed']}/4, "
                          f"{row['steps_in_cell']}/{row['steps']} steps, {row['wall_s']} s", file=sys.stderr)
                result["totals"][f"{mode} {drop:.0%}"] = f"{ok}/{args.runs}"
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
