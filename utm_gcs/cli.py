"""utm-gcs: a congestion-aware UAS traffic-management ground station for MAVLink/ArduPilot fleets.

The command line. ``main(argv, env)`` returns an :class:`ExitStatus`; all exception-to-exit-code
mapping happens in :func:`main`, and ``_program`` is "main without error handling". Each
sub-command is declared by one ``_add_*`` function that registers its parser and its handler.
"""

from __future__ import annotations

import argparse
import contextlib
import enum
import math
import sys
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

__all__ = ["Environment", "ExitStatus", "main", "run"]


class ExitStatus(enum.IntEnum):
    """Process exit codes of ``utm-gcs``.

    ``ERROR`` (1): the run failed: a store that cannot be opened, read or written, a broker that
    refuses the credentials or cannot be reached, no ANSP answering, a replica that cannot follow
    the ANSP. ``USAGE`` (2): bad options. ``BAD_INPUT`` (3): an input file is missing, unreadable
    or invalid (scenario, password file). ``INFEASIBLE`` (4): some operation could not be
    planned or was refused. ``fly`` only: ``ABORTED`` (5): an operation was aborted (rule (9), a
    preparation, a clock jump), every vehicle landed; ``LINK_LOST`` (6): an operation was aborted
    on a link that faded, every vehicle landed (its own failsafe or ours); ``NOT_LANDED`` (7): a
    vehicle was not seen landed and disarmed before ``fly`` exited (its link stayed silent: its
    own GCS failsafe is what brings it down). ``INTERRUPTED`` (130): Ctrl-C.
    """

    SUCCESS = 0
    ERROR = 1
    USAGE = 2
    BAD_INPUT = 3
    INFEASIBLE = 4
    ABORTED = 5
    LINK_LOST = 6
    NOT_LANDED = 7
    INTERRUPTED = 130


@dataclass
class Environment:
    """What a command may touch of the outside world: its streams and whether they are terminals."""

    stdout: TextIO = field(default_factory=lambda: sys.stdout)
    stderr: TextIO = field(default_factory=lambda: sys.stderr)

    @property
    def stderr_isatty(self) -> bool:
        return bool(getattr(self.stderr, "isatty", lambda: False)())


class UsageError(Exception):
    """Bad command-line usage (argparse's own errors are routed here)."""


class BadInput(Exception):
    """An input file the user named is unusable (the message says which and why)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message}")


Handler = Callable[[argparse.Namespace, Environment], ExitStatus]
_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


def _command(fn: Callable[[argparse._SubParsersAction], None]) -> Callable[[argparse._SubParsersAction], None]:
    _COMMANDS.append(fn)
    return fn


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("utm-gcs")
    except PackageNotFoundError:  # run from a source tree that is not installed
        from utm_gcs import __version__

        return __version__


def shipped_scenarios() -> list[str]:
    """The names of the scenarios shipped with the package (found without importing numpy, so ``--help`` is fast)."""
    from importlib.util import find_spec

    spec = find_spec("mission")
    roots = list(spec.submodule_search_locations or ()) if spec else []
    return sorted({p.stem for root in roots for p in (Path(root) / "scenarios").glob("*.toml")})


def _scenario_help(what: str = "a shipped scenario") -> str:
    return f"{what} ({', '.join(shipped_scenarios())}) or a .toml/.json scenario file"


_EPILOG = "Run 'utm-gcs COMMAND --help' for a command's options. Exit statuses: 0 success, 1 link or vehicle " \
          "error, 2 usage, 3 bad input, 4 an operation could not be planned."


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="utm-gcs", description="A congestion-aware UAS traffic-management ground station for "
                                                 "MAVLink/ArduPilot fleets.", epilog=_EPILOG)
    parser.add_argument("--version", action="version", version=f"utm-gcs {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser, title="commands")
    sub.required = True
    for add in _COMMANDS:
        add(sub)
    return parser


# -- sub-commands ---------------------------------------------------------------------------------
# Each registers itself with @_command; handlers import their modules lazily so `--help` is fast.


class _Progress:
    """A rich progress bar on stderr (a plain final line when stderr is not a terminal)."""

    def __init__(self, env: Environment, description: str) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self._progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                  TimeElapsedColumn(), console=Console(file=env.stderr), transient=False,
                                  disable=not env.stderr_isatty)
        self._task = self._progress.add_task(description, total=None)

    def __enter__(self) -> _Progress:
        self._progress.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.__exit__(*exc)

    def update(self, label: str, done: int, total: int) -> None:
        self._progress.update(self._task, description=label, completed=done, total=total)


@_command
def _add_plan(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="plan every operation of a scenario in order on the RFTT cost map",
                       description="Plan every operation of SCENARIO in order, each on the map updated with the "
                                   "plans before it, and write the plans as JSON.")
    p.add_argument("scenario", help=_scenario_help())
    p.add_argument("--planner", choices=("exact", "greedy"), default="exact", help="(6) exact or (7) greedy")
    p.add_argument("--mode", choices=("rftt", "zones-only", "time-collapsed"), default="rftt",
                   help="cost-map mode: RFTT (5) as written, or one of the two RFTT-off baselines")
    p.add_argument("--fallback", choices=("exact", "none"), default="none",
                   help="plan with the exact planner when the greedy rule stalls (default: report the stall)")
    p.add_argument("--seed", type=int, default=None, help="re-seed the scenario's random operations")
    p.add_argument("--out", type=Path, required=True, help="plans.json to write")
    p.add_argument("--maps", type=Path, default=None, help="also write the final q, d, kappa, c_rep arrays (.npz)")
    p.set_defaults(handler=_plan)


def _plan(args: argparse.Namespace, env: Environment) -> ExitStatus:
    import json

    import numpy as np

    from mission.planners import Plan, plan_sequence
    from mission.scenario import load_scenario
    from utm_gcs.fly import operation_entry, plans_document, scenario_ref

    sc = load_scenario(args.scenario, seed=args.seed)
    cm = sc.costmap(args.mode)
    ops = sc.operations
    with _Progress(env, f"planning {sc.name}") as bar:
        done = 0

        def tick(_result: object) -> None:
            nonlocal done
            done += 1
            bar.update(f"planning {sc.name}", done, len(ops))

        results = plan_sequence(cm, ops, planner=args.planner, pp=sc.planner,
                                fallback=None if args.fallback == "none" else args.fallback, on_result=tick)
    entries = [operation_entry(op, **r.to_dict()) for op, r in zip(ops, results)]
    doc = plans_document(sc, scenario_ref(args.scenario, sc), entries, planner=args.planner, mode=args.mode,
                         seed=args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1))
    if args.maps is not None:
        a = cm.airspace
        args.maps.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.maps, q=a.q, d=a.d, kappa=a.kappa(), c_rep=cm.c_rep, zones=a.zones)
    failed = [r for r in results if not isinstance(r, Plan)]
    planned = len(results) - len(failed)
    print(f"planned {planned} of {len(results)} operations of {sc.name} ({args.planner}, {args.mode}) -> {args.out}",
          file=env.stdout)
    if failed:
        print(f"utm-gcs: {len(failed)} operation(s) could not be planned; first: {failed[0].op_id}: "
              f"{failed[0].reason}", file=env.stderr)
        return ExitStatus.INFEASIBLE
    return ExitStatus.SUCCESS


@_command
def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole system end to end: ANSP, operators, a simulated fleet, flight, report",
                       description="Start the ANSP and operators, plan every operation of SCENARIO on the RFTT cost "
                                   "map through the ANSP, fly the plans on a vehicle-sim fleet over loopback UDP (or "
                                   "the vehicles at --connect) with the time-critical outer loop, and write "
                                   "OUT/report.html with figures, summary.json, plans.json, tlogs, QGC .plan files "
                                   "and GeoJSON.")
    p.add_argument("--scenario", default="city", help=_scenario_help("a shipped scenario") + " (default city)")
    p.add_argument("--vehicles", type=int, default=None, help="fly the first N operations, one vehicle each "
                                                               "(default: all of the scenario's)")
    p.add_argument("--speedup", type=_speedup, default=None, metavar="auto|S",
                   help="built-in fleet: simulated seconds per wall second at most; auto (the default) runs as "
                        "fast as this machine holds, up to 10; the simulator paces itself on the ground station")
    p.add_argument("--mode", choices=("guided", "auto"), default="guided",
                   help="GUIDED setpoints or AUTO missions under the outer loop (default guided)")
    p.add_argument(
        "--mqtt",
        default=None,
        metavar="URL",
        help="run the ANSP and operators on this MQTT broker "
        "(mqtt://[user:password@]host[:port]) instead of in-process",
    )
    p.add_argument("--password-file", type=Path, default=None, help="broker password for every identity")
    p.add_argument("--connect", action="append", default=[], metavar="URL",
                   help="fly external vehicles (e.g. ArduPilot SITL: tcp:127.0.0.1:5760) instead of the built-in "
                        "fleet; repeatable, one link per vehicle or one link carrying several")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set this vehicle parameter on every vehicle before flying (e.g. WPNAV_ACCEL=500 for "
                        "the 5 s steps of fig2), named in either ArduPilot naming: WPNAV_ACCEL=500 and "
                        "WP_ACC=5 (2026 firmware, SI units) are the same, translated for each vehicle; "
                        "repeatable")
    _signing_arg(p)
    p.add_argument("--operators", type=int, default=3, help="number of operator clients (default 3)")
    p.add_argument("--planner", choices=("exact", "greedy"), default="exact")
    p.add_argument("--seed", type=int, default=None, help="re-seed the scenario's random operations")
    p.add_argument("--wind", type=float, default=3.0, help="built-in fleet: mean wind, m/s (default 3)")
    p.add_argument("--noise", type=float, default=0.3, help="built-in fleet: control noise, m/s² (default 0.3)")
    p.add_argument("--timeout", type=float, default=None, help="give up flying after this many wall seconds")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    _watch_args(p)
    p.set_defaults(handler=_demo)


def _web_address(text: str) -> str:
    from utm_gcs.web.server import parse_address

    try:
        parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _watch_args(p: argparse.ArgumentParser, *, forward: bool = True) -> None:
    """--web, --tiles and --forward (demo and fly)."""
    p.add_argument("--web", nargs="?", const="", default=None, metavar="HOST:PORT", type=_web_address,
                   help="serve a live map of the flight (read-only) at this address (default 127.0.0.1 and a free "
                        "port; the URL is printed)")
    p.add_argument("--tiles", default=None, metavar="URL",
                   help="with --web: a basemap tile server, e.g. http://127.0.0.1:8080/{z}/{x}/{y}.png")
    if forward:
        p.add_argument("--forward", action="append", default=[], metavar="URL",
                       help="also send every vehicle's MAVLink to this endpoint and what it sends back to the "
                            "vehicle, as MAVProxy's --out (e.g. udpout:127.0.0.1:14550 for QGroundControl); "
                            "repeatable")


def _demo(args: argparse.Namespace, env: Environment) -> ExitStatus:
    import asyncio

    from utm_gcs.demo import DemoOptions, run_demo
    from utm_gcs.io.connection import parse_connection

    for url in [*args.connect, *args.forward]:
        parse_connection(url)  # bad input (exit 3) before the fleet or the ANSP starts

    password = args.password_file.read_text().splitlines()[0] if args.password_file else None
    params = []
    for text in args.param:
        name, sep, value = text.partition("=")
        try:
            params.append((name.strip().upper(), float(value)))
        except ValueError:
            sep = ""
        if not sep or not name.strip():
            raise UsageError(f"utm-gcs demo: --param wants NAME=VALUE with a number, got {text!r}")
    options = DemoOptions(
        scenario=args.scenario,
        vehicles=args.vehicles,
        speedup=args.speedup,
        mode=args.mode,
        params=tuple(params),
        signing_key=args.signing_key,
        mqtt=args.mqtt,
        password=password,
        connect=tuple(args.connect),
        out=args.out,
        operators=args.operators,
        planner=args.planner,
        seed=args.seed,
        wind_m_s=args.wind,
        noise_m_s2=args.noise,
        timeout_s=args.timeout,
        web=args.web,
        tiles=args.tiles,
        forward=tuple(args.forward),
    )
    run = asyncio.run(run_demo(options, err=env.stderr, live=env.stderr_isatty))
    done = sum(o.status == "completed" for o in run.ops)
    print(f"demo {run.scenario.name}: {len(run.ops)} operations, {done} completed, "
          f"{sum(o.status == 'aborted' for o in run.ops)} aborted, {sum(o.status == 'rejected' for o in run.ops)} "
          f"rejected -> {args.out / 'report.html'}", file=env.stdout)
    return ExitStatus.SUCCESS


def _speedup(text: str) -> float | None:
    if text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected auto or a positive number, got {text!r}")
    return value


def _signing_key(text: str) -> bytes:
    from utm_gcs.io.connection import parse_signing_key

    try:
        return parse_signing_key(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _signing_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--signing-key", type=_signing_key, default=None, metavar="HEX|@FILE",
                   help="MAVLink 2 signing key of the vehicle links: 64 hex digits, or @FILE holding them "
                        "(or the 32 raw bytes); unsigned frames are then dropped")


@_command
def _add_fly(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fly", help="fly planned operations on connected vehicles with the time-critical outer loop",
                       description="Fly the planned operations of PLANS on the vehicles at --connect, operation k "
                                   "on system id k+1 unless --sysid says otherwise: in GUIDED, streaming setpoints "
                                   "(default), or with --mode auto as uploaded AUTO missions whose speed the outer "
                                   "loop corrects. PLANS is a plans.json written by 'utm-gcs plan --out' or by "
                                   "'utm-gcs demo' (OUT/plans.json). Events and one report per flight go to --log "
                                   "(JSON lines, default out/flight.jsonl), every MAVLink message to --tlog "
                                   "(default out/flight.tlog).")
    p.add_argument("plans", type=Path, help="plans.json written by utm-gcs plan or utm-gcs demo")
    p.add_argument("--connect", required=True,
                   help="MAVLink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or DEVICE[,BAUD]")
    p.add_argument("--op", action="append", help="fly only this operation id (repeatable)")
    p.add_argument("--sysid", type=int, action="append", help="system id for each flown operation, in order")
    p.add_argument("--log", type=Path, default=Path("out/flight.jsonl"),
                   help="flight log, JSON lines (default out/flight.jsonl)")
    p.add_argument("--tlog", type=Path, default=Path("out/flight.tlog"),
                   help="MAVLink telemetry log, MAVExplorer reads it (default out/flight.tlog)")
    p.add_argument("--timeout", type=float, default=None, help="give up after this many seconds of flying")
    p.add_argument("--mode", choices=("guided", "auto"), default="guided",
                   help="guided: stream position setpoints (default); auto: upload AUTO missions and correct "
                        "their speed with DO_CHANGE_SPEED")
    _signing_arg(p)
    _watch_args(p)
    p.set_defaults(handler=_fly)


def _fly(args: argparse.Namespace, env: Environment) -> ExitStatus:
    from utm_gcs.fly import run_fly
    from utm_gcs.io.connection import parse_connection

    for url in [args.connect, *args.forward]:
        parse_connection(url)  # bad input (exit 3) before anything is read or opened
    reports = run_fly(args, env.stdout, env.stderr, live=env.stderr_isatty)
    return fly_status(reports)


@_command
def _add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="the live map of a finished demo, with play/pause and the time slider",
                       description="Serve the web page of 'utm-gcs demo --web' over the output folder of a finished "
                                   "run (its replay.json): zones, plans, tracks, κ(t, x) by step, the event log; "
                                   "until Ctrl-C.")
    p.add_argument("dir", type=Path, help="the demo's output folder (default of demo: out/demo)")
    p.add_argument("--web", default="", metavar="HOST:PORT", type=_web_address,
                   help="address (default 127.0.0.1 and a free port)")
    p.add_argument("--tiles", default=None, metavar="URL", help="a basemap tile server")
    p.set_defaults(handler=_replay)


def _replay(args: argparse.Namespace, env: Environment) -> ExitStatus:
    import asyncio
    import signal

    from utm_gcs.web import ReplaySource
    from utm_gcs.web.server import WebServer, parse_address

    source = ReplaySource(args.dir)
    address = parse_address(args.web)

    async def serve() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        loop.add_signal_handler(signal.SIGTERM, stop.set)
        async with WebServer(source, address, tiles=args.tiles) as web:
            print(f"web: {web.url} (replay of {args.dir}; Ctrl-C stops)", file=env.stdout, flush=True)
            await stop.wait()

    try:
        asyncio.run(serve())
    except OSError as exc:
        print(f"utm-gcs: {exc}", file=env.stderr)
        return ExitStatus.ERROR
    return ExitStatus.SUCCESS


def fly_status(reports: Sequence[dict]) -> ExitStatus:
    """The exit status of a flight from its reports (the most serious ending wins)."""
    if any(r.get("landed") is False for r in reports):
        return ExitStatus.NOT_LANDED
    ended = [r for r in reports if r["status"] != "completed"]
    if any(r.get("link_fades") or r["reason"].startswith("link lost") for r in ended):
        return ExitStatus.LINK_LOST
    return ExitStatus.ABORTED if ended else ExitStatus.SUCCESS


@_command
def _add_experiment(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="run one of the paper's experiments and write summary.json and figures",
                       description="A shipped scenario or a scenario file: every planner × cost-map mode × "
                                   "seed, with the congestion metrics, in OUT/summary.json and PNG figures. "
                                   "robustness: the closed-loop time-critical control experiment on the fig2 plans. "
                                   "sweep: congestion against traffic density on the fig2 map (N = 100 to 1,000, two "
                                   "capacities, both planners, the cost-map modes) and its sensitivity to m and "
                                   "red_repulsion; a few minutes with --seeds 2.")
    p.add_argument("name", help=_scenario_help("robustness, sweep, a shipped scenario"))
    p.add_argument("--seeds", type=int, default=1, help="number of seeds of the random operations (default 1)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default out/NAME)")
    p.add_argument("--planner", choices=("exact", "greedy", "both"), default="both")
    p.add_argument("--no-fallback", action="store_true",
                   help="with greedy, report stalls instead of planning them with the exact planner")
    p.set_defaults(handler=_experiment)


def _experiment(args: argparse.Namespace, env: Environment) -> ExitStatus:
    from utm_gcs.experiments.paper import PLANNERS, run_paper_experiment

    if args.seeds < 1:
        raise UsageError("utm-gcs experiment: --seeds must be at least 1")
    out = args.out or Path("out") / Path(args.name).stem
    if args.name == "sweep":
        from utm_gcs.experiments.sweep import SweepConfig, markdown_tables, run_sweep

        cfg = SweepConfig(seeds=args.seeds, planners=PLANNERS if args.planner == "both" else (args.planner,))
        with _Progress(env, "sweep") as bar:
            summary = run_sweep(cfg, out, on_progress=bar.update)
        print(markdown_tables(summary), file=env.stdout)
        print(f"wrote {out / 'summary.json'} and {out / 'sweep.png'}", file=env.stdout)
        return ExitStatus.SUCCESS
    if args.name == "robustness":
        from utm_gcs.experiments.robustness import markdown_table, run_robustness

        with _Progress(env, "robustness") as bar:
            summary = run_robustness(seeds=args.seeds, out_dir=out, progress=bar.update)
        print(markdown_table(summary["rows"]), file=env.stdout)
        print(f"wrote {out / 'summary.json'} and figures", file=env.stdout)
        return ExitStatus.SUCCESS
    planners = PLANNERS if args.planner == "both" else (args.planner,)
    with _Progress(env, f"experiment {args.name}") as bar:
        result = run_paper_experiment(args.name, seeds=args.seeds, out_dir=out, planners=planners,
                                      fallback=None if args.no_fallback else "exact", on_progress=bar.update)
    print(_means_table(result.summary["means"]), file=env.stdout)
    for name, verdict in result.summary["checks"].items():
        print(f"{name}: " + ", ".join(f"{k}={'yes' if v else 'no'}" for k, v in verdict.items()), file=env.stdout)
    print(f"wrote {out / 'summary.json'} and {len(result.figures)} figures", file=env.stdout)
    return ExitStatus.SUCCESS


def _means_table(means: list[dict]) -> str:
    head = f"{'planner':8} {'mode':15} {'seeds':>5} {'cumulative':>11} {'maximum':>8} {'overload':>9} " \
           f"{'path(m)':>8} {'plan(s)':>8} {'failed':>6} {'fallback':>8}"
    lines = [head]
    for m in means:
        lines.append(f"{m['planner']:8} {m['mode']:15} {m['seeds']:5d} {m['cumulative']:11.1f} {m['maximum']:8.3f} "
                     f"{m['overload']:9.1f} {m['mean_path_m']:8.0f} {m['planning_s']:8.2f} {m['failed']:6.1f} "
                     f"{m['fallbacks']:8.1f}")
    return "\n".join(lines)


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mqtt", default=None, metavar="URL",
                   help="broker, mqtt://host[:port] (user and password may be in the URL)")
    p.add_argument("--password-file", type=Path, default=None,
                   help="file whose first line is the broker password (instead of putting it in the URL)")
    p.add_argument(
        "--airspace", default="default", help="airspace name: the topics are utm/NAME/... (default: default)"
    )
    p.add_argument("--scenario", required=True, help=_scenario_help())


def _mqtt(args: argparse.Namespace):
    from utm_gcs.io.mqtt import MqttSettings
    from utm_gcs.io.serve import mqtt_connector
    from utm_gcs.io.topics import Topics

    try:
        settings = MqttSettings.from_url(args.mqtt)
    except ValueError as exc:
        raise UsageError(f"utm-gcs: --mqtt: {exc}") from None
    password = None
    if args.password_file is not None:
        lines = args.password_file.read_text().splitlines()
        if not lines or not lines[0]:
            raise BadInput(f"utm-gcs: --password-file {args.password_file}: the first line (the password) is empty")
        password = lines[0]
    try:
        Topics(args.airspace)
    except ValueError as exc:
        raise UsageError(f"utm-gcs: --airspace: {exc}") from None
    return settings, mqtt_connector(settings, password)


@_command
def _add_ansp(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ansp", help="run the ANSP service (Algorithm 1) on an MQTT broker",
                       description="Serve plan, release, sync and zone requests for one airspace; the event log "
                                   "is kept in STORE/AIRSPACE.sqlite (or in PostgreSQL) and survives restarts. "
                                   "Stops on SIGINT/SIGTERM.")
    _bus_args(p)
    p.add_argument("--store", required=True,
                   help="folder of the durable event log (sqlite), or postgresql://USER@HOST:PORT/DB: a log that "
                        "several `utm-gcs ansp` processes share, one leading and the others standing by")
    p.add_argument("--store-retry-s", type=float, default=30.0, metavar="S",
                   help="retry an unreachable database for this long before stopping (default 30)")
    p.add_argument("--username", default=None, help="broker user of the ANSP (default: from the URL, else ansp)")
    p.add_argument("--operators", default=None,
                   help="comma-separated known operators (default: any the broker lets in)")
    p.add_argument("--sdsp", default="sdsp", help="the identity allowed to send zone updates (default sdsp)")
    p.add_argument("--checksum-every", type=int, default=10, help="every N-th event carries a d/q checksum")
    p.add_argument("--snapshot-every", type=int, default=200, help="refresh the retained snapshot every N events")
    p.add_argument("--plan-clock-offset-s", type=float, default=None, metavar="S",
                   help="release operations that ended, with plan-clock seconds = unix time - S "
                        "(default: never expire; step k is at the grid's epoch_s + k * dt_s)")
    _watch_args(p, forward=False)
    p.set_defaults(handler=_ansp)


def _ansp(args: argparse.Namespace, env: Environment) -> ExitStatus:
    import asyncio

    from mission.scenario import load_scenario
    from utm_gcs.ansp.machine import AnspConfig
    from utm_gcs.io.serve import serve_ansp

    if args.mqtt is None:
        raise UsageError("utm-gcs ansp: --mqtt is required (without a broker, `utm-gcs operator` embeds the ANSP)")
    sc = load_scenario(args.scenario)
    settings, connect = _mqtt(args)
    ops = frozenset(o for o in args.operators.split(",") if o) if args.operators else None
    try:
        config = AnspConfig(operators=ops, sdsp=args.sdsp, checksum_every=args.checksum_every)
    except ValueError as exc:
        raise UsageError(f"utm-gcs ansp: {exc}") from None
    if args.snapshot_every < 1:
        raise UsageError(f"utm-gcs ansp: --snapshot-every must be >= 1, got {args.snapshot_every}")
    import time

    offset = args.plan_clock_offset_s
    plan_clock = None if offset is None else (lambda: time.time() - offset)
    service: list = [None]  # the ANSP's newest service (a new one when a standby takes over), for --web

    async def serve() -> int:
        async with contextlib.AsyncExitStack() as stack:
            if args.web is not None:
                await stack.enter_async_context(_ansp_page(args, env, sc, service, plan_clock))
            return await serve_ansp(sc, connect, airspace=args.airspace, store_dir=str(args.store), config=config,
                                    user=args.username or settings.username or "ansp", out=env.stdout,
                                    snapshot_every=args.snapshot_every, store_retry_s=args.store_retry_s,
                                    plan_clock=plan_clock, on_service=lambda s: service.__setitem__(0, s))

    seq = asyncio.run(serve())
    print(f"ansp stopped at seq={seq}", file=env.stdout)
    return ExitStatus.SUCCESS


@contextlib.asynccontextmanager
async def _ansp_page(args: argparse.Namespace, env: Environment, sc: Any, service: list,
                     plan_clock: Callable[[], float] | None) -> AsyncIterator[Any]:
    """ansp --web: the page of the ANSP's airspace (its reservations and κ), the URL said once."""
    from utm_gcs.web.server import WebServer, parse_address
    from utm_gcs.web.state import AnspSource

    source = AnspSource(sc, lambda: service[0].ansp.ledger if service[0] is not None else None, plan_clock)
    async with WebServer(source, parse_address(args.web), tiles=args.tiles) as web:
        print(f"web: {web.url} (the airspace of {args.airspace}; read-only)", file=env.stdout, flush=True)
        yield web


@_command
def _add_operator(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("operator", help="plan a scenario's operations as one or more operators through the ANSP",
                       description="Operators NAME-0 … NAME-(K-1) plan the selected operations of SCENARIO "
                                   "concurrently on their replicas and have the ANSP accept them. Without --mqtt "
                                   "an ANSP is embedded on the in-process bus (its log in --store).")
    _bus_args(p)
    p.add_argument("--name", required=True, help="operator identity (with --clients K > 1, the prefix of NAME-i)")
    p.add_argument("--clients", type=int, default=1, help="concurrent operator clients in this process")
    p.add_argument("--ops", default="::", metavar="START:STOP:STEP",
                   help="which of the scenario's operations to plan, as a Python slice (default all)")
    p.add_argument("--planner", choices=("exact", "greedy"), default="exact")
    p.add_argument("--until-seq", type=int, default=None, help="afterwards wait until the replicas reach this seq")
    p.add_argument("--store", type=Path, default=Path("out/ansp"), help="event log of the embedded ANSP")
    p.add_argument("--out", type=Path, default=None, help="write the result JSON here (default stdout)")
    p.add_argument("--connect-timeout", type=float, default=15.0, metavar="S",
                   help="fail (exit 1) when no ANSP answers within S seconds (default 15)")
    p.add_argument("--plan-timeout", type=float, default=300.0, metavar="S",
                   help="one deadline per operation, re-sends and stale replans included (default 300)")
    p.set_defaults(handler=_operator)


def _operator(args: argparse.Namespace, env: Environment) -> ExitStatus:
    import asyncio
    import json

    from mission.scenario import load_scenario
    from utm_gcs.io.serve import run_embedded, run_operators

    sc = load_scenario(args.scenario)
    try:
        sl = slice(*(int(x) if x else None for x in args.ops.split(":")))
    except ValueError:
        raise UsageError(f"utm-gcs operator: --ops must look like START:STOP:STEP, got {args.ops!r}") from None
    if args.clients < 1:
        raise UsageError("utm-gcs operator: --clients must be at least 1")
    names = [args.name] if args.clients == 1 else [f"{args.name}-{n}" for n in range(args.clients)]
    ops = sc.operations[sl]
    if args.mqtt is None:
        result = asyncio.run(run_embedded(sc, names, ops, store_dir=str(args.store), planner=args.planner))
    else:
        _, connect = _mqtt(args)
        result = asyncio.run(run_operators(sc, connect, names, ops, airspace=args.airspace, planner=args.planner,
                                           until_seq=args.until_seq, timeout_s=args.plan_timeout,
                                           connect_timeout_s=args.connect_timeout))
    text = json.dumps(result.to_dict(), separators=(",", ":"))
    if args.out is None:
        print(text, file=env.stdout)
    else:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(f"utm-gcs operator: {len(result.accepted)} accepted, {len(result.failed)} failed, "
          f"{result.stale_rejections} stale replans", file=env.stderr)
    return ExitStatus.INFEASIBLE if result.failed else ExitStatus.SUCCESS


def _program(argv: Sequence[str], env: Environment) -> ExitStatus:
    import contextlib

    parser = build_parser()
    if not argv:  # bare `utm-gcs`: what there is to run
        parser.print_help(env.stdout)
        return ExitStatus.SUCCESS
    try:
        with contextlib.redirect_stdout(env.stdout):  # --help and --version print to sys.stdout
            args = parser.parse_args(list(argv))
    except SystemExit as exc:  # argparse after --help / --version
        return ExitStatus(exc.code or 0)
    handler: Handler = args.handler
    return handler(args, env)


def main(argv: Sequence[str] | None = None, env: Environment | None = None) -> ExitStatus:
    """Run ``utm-gcs`` with ``argv`` (without the program name); never raises for user errors."""
    env = env or Environment()
    argv = sys.argv[1:] if argv is None else argv
    from mission.errors import InfeasiblePlan, MissionError, PlanningError
    from utm_gcs.ansp.errors import AnspError
    from utm_gcs.io.errors import ConnectionStringError, IoError
    from utm_gcs.protocol.errors import ProtocolError

    try:
        return _program(argv, env)
    except UsageError as exc:
        print(str(exc), file=env.stderr)
        return ExitStatus.USAGE
    except InfeasiblePlan as exc:
        print(f"utm-gcs: infeasible plan ({exc.cause}): {exc}", file=env.stderr)
        return ExitStatus.INFEASIBLE
    except PlanningError as exc:
        print(f"utm-gcs: planning failed: {exc}", file=env.stderr)
        return ExitStatus.INFEASIBLE
    except BadInput as exc:
        print(str(exc), file=env.stderr)
        return ExitStatus.BAD_INPUT
    except ConnectionStringError as exc:  # before IoError: a malformed --connect is bad input
        print(f"utm-gcs: {exc}", file=env.stderr)
        return ExitStatus.BAD_INPUT
    except (AnspError, IoError, ProtocolError) as exc:  # before OSError and PermissionError, which some are too
        print(f"utm-gcs: {exc}", file=env.stderr)
        return ExitStatus.ERROR
    except (MissionError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"utm-gcs: {exc}", file=env.stderr)
        return ExitStatus.BAD_INPUT
    except OSError as exc:  # a socket, a device or a disk that failed under us
        print(f"utm-gcs: {exc}", file=env.stderr)
        return ExitStatus.ERROR
    except KeyboardInterrupt:
        print("utm-gcs: interrupted", file=env.stderr)
        return ExitStatus.INTERRUPTED


def run() -> None:
    """Console-script entry point."""
    sys.exit(int(main()))
