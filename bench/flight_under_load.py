"""The demo (and, with --pytest-runs, the test suite) on a machine kept busy by CPU-burning processes.

Runs ``utm-gcs demo`` with no flight arguments ``--runs`` times while ``--hogs`` processes
(``python -c "while True: pass"``) burn CPU beside it, then stops them; prints one JSON document:
per run the operations completed, the share of plan steps flown in the reserved cell, the speed-up
the fleet really flew at, the p50/p99 age (vehicle seconds) of the positions the flight loop acted on,
wall and CPU time (the demo and its simulator), and the load average; then the totals.

    python bench/flight_under_load.py                      # 5 demos beside 2 hogs
    python bench/flight_under_load.py --runs 1 --hogs 0    # the idle baseline
    python bench/flight_under_load.py --runs 0 --pytest-runs 3

Every child is bounded in time (``--timeout`` per run) and the hogs are killed on any exit.
"""

from __future__ import annotations

import argparse
import json
import os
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


def _demo(out: Path, timeout_s: float, extra: list[str]) -> dict:
    cpu0, wall0, load0 = _children_cpu_s(), time.monotonic(), os.getloadavg()[0]
    cmd = [sys.executable, "-m", "utm_gcs", "demo", "--out", str(out), *extra]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
        code, tail = proc.returncode, (proc.stdout + proc.stderr).strip().splitlines()[-3:]
    except subprocess.TimeoutExpired:
        code, tail = None, [f"timed out after {timeout_s:g} s"]
    row: dict = {"exit": code, "wall_s": round(time.monotonic() - wall0, 1),
                 "cpu_s": round(_children_cpu_s() - cpu0, 1), "load_avg_1min": [round(load0, 2),
                                                                            round(os.getloadavg()[0], 2)]}
    summary = out / "summary.json"
    if summary.exists():
        s = json.loads(summary.read_text())
        t, st = s["totals"], s.get("stats", {})
        row.update(operations=t["operations"], completed=t["completed"], aborted=t["aborted"],
                   steps=t["steps"], steps_in_cell=t["steps_in_cell"], conformance=t["conformance"],
                   speedup_flight=st.get("speedup_flight"), speedup_boot=st.get("speedup_boot"),
                   data_age_p50_s=st.get("data_age_p50_s"), data_age_p99_s=st.get("data_age_p99_s"),
                   max_schedule_error_s=max((o.get("max_schedule_error_s") or 0.0 for o in s["operations"]),
                                            default=None))
    if code != 0:
        row["tail"] = tail
    return row


def _pytest(timeout_s: float) -> dict:
    cpu0, wall0 = _children_cpu_s(), time.monotonic()
    try:
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"], capture_output=True,
                              text=True, timeout=timeout_s, cwd=ROOT, env=dict(os.environ, MPLBACKEND="Agg"))
        code, last = proc.returncode, proc.stdout.strip().splitlines()[-1:]
    except subprocess.TimeoutExpired:
        code, last = None, [f"timed out after {timeout_s:g} s"]
    return {"exit": code, "summary": last, "wall_s": round(time.monotonic() - wall0, 1),
            "cpu_s": round(_children_cpu_s() - cpu0, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=5, help="demo runs (default 5)")
    p.add_argument("--hogs", type=int, default=2, help="CPU-burning processes beside them (default 2)")
    p.add_argument("--timeout", type=float, default=900.0, help="wall seconds per demo run (default 900)")
    p.add_argument("--pytest-runs", type=int, default=0, help="also run the test suite this many times")
    p.add_argument("--pytest-timeout", type=float, default=1800.0, help="wall seconds per suite run")
    p.add_argument("demo_args", nargs="*", help="extra demo arguments after --, e.g. -- --mode auto")
    args = p.parse_args()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    result: dict = {"hogs": args.hogs, "cores": os.cpu_count(), "load_avg_before": os.getloadavg(),
                    "demo_args": args.demo_args, "demo": [], "pytest": []}
    try:
        time.sleep(2.0 if hogs else 0.0)
        with tempfile.TemporaryDirectory(prefix="flight-under-load-") as tmp:
            for n in range(args.runs):
                row = _demo(Path(tmp) / f"run{n + 1}", args.timeout, args.demo_args)
                result["demo"].append(row)
                print(f"demo run {n + 1}: {row.get('completed')}/{row.get('operations')} completed, "
                      f"{row.get('steps_in_cell')}/{row.get('steps')} steps, {row['wall_s']} s", file=sys.stderr)
        for n in range(args.pytest_runs):
            row = _pytest(args.pytest_timeout)
            result["pytest"].append(row)
            print(f"pytest run {n + 1}: {row['summary']} in {row['wall_s']} s", file=sys.stderr)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    demos = result["demo"]
    result["totals"] = {
        "demo_runs": len(demos),
        "demo_runs_all_completed": sum(r.get("completed") == r.get("operations") and r["exit"] == 0 for r in demos),
        "demo_runs_conformance_ge_98pct": sum((r.get("conformance") or 0) >= 0.98 for r in demos),
        "conformance_min": min((r.get("conformance") or 0 for r in demos), default=None),
        "speedup_flight": [r.get("speedup_flight") for r in demos],
        "data_age_p99_s_max": max((r.get("data_age_p99_s") or 0 for r in demos), default=None),
        "pytest_runs_passed": sum(r["exit"] == 0 for r in result["pytest"]),
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
