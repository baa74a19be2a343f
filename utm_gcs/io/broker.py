"""A local mosquitto for tests, benchmarks and single-machine runs (never the system service).

:class:`LocalMosquitto` writes a config that binds 127.0.0.1 only, a password file (hashed with
``mosquitto_passwd -U``) and the ACL of :func:`utm_gcs.io.topics.mosquitto_acl`, and starts
``mosquitto -c`` on a free port. Debian's ``mosquitto`` package provides both programs.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from collections.abc import Iterable
from pathlib import Path

from utm_gcs.io.topics import mosquitto_acl

__all__ = ["LocalMosquitto", "free_port", "mosquitto_binary"]


def mosquitto_binary() -> str | None:
    """Path of the mosquitto broker, or None when it is not installed."""
    found = shutil.which("mosquitto")
    if found:
        return found
    return "/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").exists() else None


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LocalMosquitto:
    """A mosquitto on a free loopback port, its files in ``folder``, with ``users`` (all with
    ``password``); ``ansp_user`` gets the ANSP's rights in the ACL."""

    def __init__(self, folder: str | Path, users: Iterable[str], password: str, *, ansp_user: str = "ansp") -> None:
        binary = mosquitto_binary()
        if binary is None:
            raise FileNotFoundError("mosquitto is not installed (apt-get install mosquitto mosquitto-clients)")
        self.binary = binary
        self.folder = Path(folder)
        self.port = free_port()
        self.password = password
        self.proc: subprocess.Popen | None = None
        self._log = None
        self.folder.mkdir(parents=True, exist_ok=True)
        passwd = self.folder / "passwd"
        passwd.write_text("".join(f"{u}:{password}\n" for u in users))
        subprocess.run(["mosquitto_passwd", "-U", str(passwd)], check=True, capture_output=True)
        acl = self.folder / "acl"
        acl.write_text(mosquitto_acl(ansp_user=ansp_user))
        self.conf = self.folder / "mosquitto.conf"
        self.conf.write_text(
            "\n".join(
                [
                    "per_listener_settings false",
                    f"listener {self.port} 127.0.0.1",
                    "allow_anonymous false",
                    f"password_file {passwd}",
                    f"acl_file {acl}",
                    "persistence false",
                    "user root",
                    "max_queued_messages 100000",
                    "set_tcp_nodelay true",
                    "log_dest stderr",
                    "log_type error",
                    "log_type warning",
                    "",
                ]
            )
        )

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 10.0) -> None:
        """Start the broker and wait (at most ``timeout_s``) until it accepts connections."""
        self._log = open(self.folder / "mosquitto.log", "ab")
        self.proc = subprocess.Popen([self.binary, "-c", str(self.conf)], stdout=self._log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited: {(self.folder / 'mosquitto.log').read_text()[-2000:]}")
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
                return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError(f"mosquitto did not listen on 127.0.0.1:{self.port} within {timeout_s} s")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None
        if self._log is not None:
            self._log.close()
            self._log = None

    def restart(self) -> None:
        self.stop()
        self.start()

    def kill(self) -> None:
        """SIGKILL the broker (a crash: no goodbye to its clients) and wait for it to be gone."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.stop()

    def __enter__(self) -> LocalMosquitto:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
