"""Fixtures of the bus tests: the small airspace, fig2, and a helper that runs an ANSP on a bus."""

from __future__ import annotations

import asyncio
import contextlib

import pytest

from mission.scenario import Scenario, load_scenario, parse_scenario
from utm_gcs.ansp import AnspConfig, AnspService, EventStore, fingerprint
from utm_gcs.io import AnspRunner, Topics

SMALL = {
    "grid": {"nx": 12, "ny": 6, "n_steps": 30, "cell_m": 10.0, "dt_s": 5.0},
    "zones": {"rows": ["GGGGGGRGGGGG", "GGGGGGGGGGGG", "GGGGGGGGGGGG", "YYYYYYYYYYYY", "GGGGGGGGGGGG",
                       "GGGGGGGGGGGG"]},
    "capacity": {"rho": 1, "q_max": 2},
    "operations": [{"id": "o1", "t0": 0, "start": [0, 0], "goal": [11, 0]}],
}


@pytest.fixture(scope="session")
def small() -> Scenario:
    return parse_scenario(SMALL, name="small")


@pytest.fixture(scope="session")
def fig2() -> Scenario:
    return load_scenario("fig2")


@contextlib.asynccontextmanager
async def running_ansp(scenario: Scenario, connect, store_dir, *, airspace: str = "test", config=None):
    """An :class:`AnspRunner` serving in a task; yields the runner once it is subscribed."""
    store = EventStore(store_dir, airspace, fingerprint(scenario))
    runner = AnspRunner(AnspService(scenario, store, config or AnspConfig()), connect, Topics(airspace),
                        snapshot_every=25)
    task = asyncio.create_task(runner.run())
    try:
        await asyncio.wait_for(runner.ready.wait(), 10)
        yield runner
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        store.close()


@pytest.fixture
def run_ansp():
    """:func:`running_ansp`, as a fixture (test modules do not import conftest)."""
    return running_ansp


# -- a real mosquitto -------------------------------------------------------------------------------
import os  # noqa: E402
import shutil  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from utm_gcs.io.topics import mosquitto_acl  # noqa: E402

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
PASSWORD = "utm-test-password"
USERS = (["ansp", "sdsp", "alice", "bob", "mallory"] + [f"p{p}-{n}" for p in (1, 2) for n in range(10)]
         + [f"bench-{n}" for n in range(20)])


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Mosquitto:
    """A mosquitto on a free 127.0.0.1 port with a generated config, password file and ACL."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.port = free_port()
        self.proc: subprocess.Popen | None = None
        folder.mkdir(parents=True, exist_ok=True)
        passwd = folder / "passwd"
        passwd.write_text("".join(f"{u}:{PASSWORD}\n" for u in USERS))
        subprocess.run(["mosquitto_passwd", "-U", str(passwd)], check=True, capture_output=True)
        (folder / "acl").write_text(mosquitto_acl(ansp_user="ansp"))
        self.conf = folder / "mosquitto.conf"
        self.conf.write_text("\n".join([
            "per_listener_settings false", f"listener {self.port} 127.0.0.1", "allow_anonymous false",
            f"password_file {passwd}", f"acl_file {folder / 'acl'}", "persistence false", "user root",
            "max_queued_messages 100000", "log_dest stderr", "log_type error", "log_type warning", ""]))

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        self.log = open(self.folder / "mosquitto.log", "ab")
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)], stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited: {(self.folder / 'mosquitto.log').read_text()[-2000:]}")
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
                return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not start listening")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None
        if getattr(self, "log", None):
            self.log.close()
            self.log = None

    def restart(self) -> None:
        self.stop()
        self.start()


@pytest.fixture(scope="session")
def mosquitto(tmp_path_factory):
    if not os.path.exists(MOSQUITTO):
        pytest.skip("mosquitto is not installed (apt-get install mosquitto mosquitto-clients)")
    broker = Mosquitto(tmp_path_factory.mktemp("mosquitto"))
    broker.start()
    yield broker
    broker.stop()


@pytest.fixture
def own_mosquitto(tmp_path):
    """A broker of this test alone (for restarts)."""
    broker = Mosquitto(tmp_path / "broker")
    broker.start()
    yield broker
    broker.stop()
