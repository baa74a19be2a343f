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
from utm_gcs.io.broker import LocalMosquitto, mosquitto_binary  # noqa: E402

PASSWORD = "utm-test-password"
USERS = ["ansp", "sdsp", "alice", "bob", "mallory"] + [f"p{p}-{n}" for p in (1, 2) for n in range(10)]


@pytest.fixture(scope="session")
def mosquitto(tmp_path_factory):
    if mosquitto_binary() is None:
        pytest.skip("mosquitto is not installed (apt-get install mosquitto mosquitto-clients)")
    with LocalMosquitto(tmp_path_factory.mktemp("mosquitto"), USERS, PASSWORD) as broker:
        yield broker


@pytest.fixture
def own_mosquitto(tmp_path):
    """A broker of this test alone (for restarts)."""
    if mosquitto_binary() is None:
        pytest.skip("mosquitto is not installed")
    with LocalMosquitto(tmp_path / "broker", USERS, PASSWORD) as broker:
        yield broker
