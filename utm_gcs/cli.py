"""The ``utm-gcs`` command line.

``main(argv, env)`` returns an :class:`ExitStatus`; all exception-to-exit-code mapping happens
in :func:`main`, and ``_program`` is "main without error handling". Each sub-command is declared
by one ``_add_*`` function that registers its parser and its handler.
"""

from __future__ import annotations

import argparse
import enum
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TextIO

__all__ = ["Environment", "ExitStatus", "main", "run"]


class ExitStatus(enum.IntEnum):
    """Process exit codes of ``utm-gcs``."""

    SUCCESS = 0
    ERROR = 1
    USAGE = 2
    BAD_INPUT = 3
    INFEASIBLE = 4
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


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message}")


Handler = Callable[[argparse.Namespace, Environment], ExitStatus]
_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


def _command(fn: Callable[[argparse._SubParsersAction], None]) -> Callable[[argparse._SubParsersAction], None]:
    _COMMANDS.append(fn)
    return fn


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="utm-gcs", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for add in _COMMANDS:
        add(sub)
    return parser


# -- sub-commands ---------------------------------------------------------------------------------
# Each registers itself with @_command; handlers import their modules lazily so `--help` is fast.


def _program(argv: Sequence[str], env: Environment) -> ExitStatus:
    args = build_parser().parse_args(list(argv))
    handler: Handler = args.handler
    return handler(args, env)


def main(argv: Sequence[str] | None = None, env: Environment | None = None) -> ExitStatus:
    """Run ``utm-gcs`` with ``argv`` (without the program name); never raises for user errors."""
    env = env or Environment()
    argv = sys.argv[1:] if argv is None else argv
    from mission.errors import InfeasiblePlan, MissionError, PlanningError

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
    except (MissionError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"utm-gcs: {exc}", file=env.stderr)
        return ExitStatus.BAD_INPUT
    except KeyboardInterrupt:
        print("utm-gcs: interrupted", file=env.stderr)
        return ExitStatus.INTERRUPTED


def run() -> None:
    """Console-script entry point."""
    sys.exit(int(main()))
