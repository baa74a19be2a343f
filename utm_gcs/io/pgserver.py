"""A local PostgreSQL for tests, benchmarks and single-machine runs (never the system service).

:class:`LocalPostgres` runs ``initdb`` in a folder of its own and ``postgres`` on a free port on
127.0.0.1 (its unix socket in that folder too), like :class:`~utm_gcs.io.broker.LocalMosquitto`
does for the broker. The binaries are looked up in ``/usr/lib/postgresql/<version>/bin`` (Debian's
``postgresql`` package) or on PATH. initdb and postgres refuse to run as root: as root the server
runs as the ``postgres`` user (which Debian's package creates), and its folder is given to it.

``fsync`` is on by default. Turning it off (``fsync=False``, for quick tests) keeps what a
*process* crash tests: a commit still returns only after its WAL was written to the kernel, and a
SIGKILL of the server loses nothing the kernel holds; only a crash of the whole machine would.
``synchronous_commit`` always stays on, since without it a commit returns before its WAL is written.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import signal
import subprocess
import time
from pathlib import Path

from utm_gcs.io.broker import free_port

__all__ = ["LocalPostgres", "postgres_bin_dir"]


def postgres_bin_dir() -> Path | None:
    """The folder holding ``initdb`` and ``postgres`` (the newest Debian version first), or None."""
    for d in sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(Path(p).parent.name)
                    if Path(p).parent.name.isdigit() else 0, reverse=True):
        if (Path(d) / "initdb").exists() and (Path(d) / "postgres").exists():
            return Path(d)
    found = shutil.which("initdb")
    return Path(found).parent if found and (Path(found).parent / "postgres").exists() else None


class LocalPostgres:
    """A PostgreSQL cluster in ``folder`` on a free loopback port; :attr:`url` connects as the
    superuser to database ``postgres`` (no password: trust on loopback and the folder's socket).
    ``fsync`` as the module notes say (off only where a machine crash is not what is tested)."""

    def __init__(self, folder: str | Path, *, fsync: bool = True) -> None:
        bindir = postgres_bin_dir()
        if bindir is None:
            raise FileNotFoundError("PostgreSQL is not installed (apt-get install postgresql)")
        self.bindir = bindir
        self.folder = Path(folder)
        self.data = self.folder / "data"
        self.port = free_port()
        self.fsync = fsync
        self.proc: subprocess.Popen | None = None
        self._log = None
        self.folder.mkdir(parents=True, exist_ok=True)
        self._user = None
        if os.geteuid() == 0:
            try:
                self._user = pwd.getpwnam("postgres")
            except KeyError:
                raise RuntimeError("running as root, PostgreSQL needs an unprivileged user: no 'postgres' user "
                                   "(Debian's postgresql package creates it)") from None
            os.chown(self.folder, self._user.pw_uid, self._user.pw_gid)
        self.superuser = self._user.pw_name if self._user else pwd.getpwuid(os.geteuid()).pw_name
        self._run([str(bindir / "initdb"), "-D", str(self.data), "-A", "trust", "-U", self.superuser,
                   "-E", "UTF8", "--no-sync"])

    @property
    def url(self) -> str:
        return f"postgresql://{self.superuser}@127.0.0.1:{self.port}/postgres"

    def create_database(self, name: str) -> str:
        """Create the empty database ``name`` on this server; its URL."""
        import psycopg

        with psycopg.connect(self.url, autocommit=True) as db:
            db.execute(f"CREATE DATABASE {name}")
        return self.url.rsplit("/", 1)[0] + f"/{name}"

    def _demote(self):
        if self._user is None:
            return None
        uid, gid = self._user.pw_uid, self._user.pw_gid

        def preexec() -> None:
            os.setgid(gid)
            os.setuid(uid)
        return preexec

    def _run(self, argv: list[str]) -> None:
        done = subprocess.run(argv, capture_output=True, text=True, preexec_fn=self._demote(), cwd=self.folder)
        if done.returncode != 0:
            raise RuntimeError(f"{Path(argv[0]).name} failed ({done.returncode}): {done.stderr[-2000:]}")

    def start(self, timeout_s: float = 30.0) -> None:
        """Start the server and wait (at most ``timeout_s``) until it accepts connections."""
        self._log = open(self.folder / "postgres.log", "ab")
        argv = [str(self.bindir / "postgres"), "-D", str(self.data), "-p", str(self.port), "-h", "127.0.0.1",
                "-k", str(self.folder), "-c", f"fsync={'on' if self.fsync else 'off'}", "-c", "synchronous_commit=on",
                "-c", "max_connections=50", "-c", "shared_buffers=32MB"]
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT, preexec_fn=self._demote(),
                                     cwd=self.folder, start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"postgres exited: {(self.folder / 'postgres.log').read_text()[-2000:]}")
            ready = subprocess.run([str(self.bindir / "pg_isready"), "-q", "-h", "127.0.0.1", "-p", str(self.port)],
                                   capture_output=True)
            if ready.returncode == 0:
                return
            time.sleep(0.1)
        raise RuntimeError(f"postgres did not accept connections on 127.0.0.1:{self.port} within {timeout_s} s")

    def stop(self) -> None:
        """A fast shutdown (SIGINT: roll back the open transactions, checkpoint, exit)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.kill()
        self.proc = None
        if self._log is not None:
            self._log.close()
            self._log = None

    def kill(self) -> None:
        """SIGKILL the whole server, postmaster and every backend (a crash: the next start recovers
        from the WAL), and wait until it is gone."""
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)  # its own session: the backends are in the group
            self.proc.wait()
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:  # backends die a moment after the postmaster
                try:
                    os.killpg(self.proc.pid, 0)
                except ProcessLookupError:
                    break
                time.sleep(0.02)
        self.stop()

    def __enter__(self) -> LocalPostgres:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
