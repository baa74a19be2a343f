"""A small hand-checkable airspace: 12 × 6 cells, 30 steps, one red cell at (6, 5), m = 3, λ = 10."""

from __future__ import annotations

import pytest

from mission.scenario import Scenario, parse_scenario

SMALL = {
    "grid": {"nx": 12, "ny": 6, "n_steps": 30, "cell_m": 10.0, "dt_s": 5.0},
    # north row first: the top row is j = 5, so the R is cell (6, 5)
    "zones": {"rows": ["GGGGGGRGGGGG", "GGGGGGGGGGGG", "GGGGGGGGGGGG", "YYYYYYYYYYYY", "GGGGGGGGGGGG",
                       "GGGGGGGGGGGG"]},
    "capacity": {"rho": 1, "q_max": 2},
    # pinned, so the stale-rule boundaries below stay hand-checkable whatever the defaults become:
    # the RFTT kernel reaches m = 3 steps and λ = 10 cells² around each plan cell
    "params": {"m": 3, "lam": 10.0},
    "operations": [{"id": "o1", "t0": 0, "start": [0, 0], "goal": [11, 0]},
                   {"id": "o2", "t0": 0, "start": [0, 1], "goal": [11, 1]},
                   {"id": "o3", "t0": 1, "start": [11, 4], "goal": [0, 4]}],
}


@pytest.fixture(scope="session")
def small() -> Scenario:
    return parse_scenario(SMALL, name="small")


@pytest.fixture(params=["sqlite", "postgresql"])
def open_log(request, tmp_path):
    """``open_log(airspace, fingerprint)``: an event store of the parametrised backend, a new
    connection to the same log at every call; a PostgreSQL one holds the lease, as a leader does,
    unless ``lead=False`` (a reader)."""
    if request.param == "sqlite":
        from utm_gcs.ansp import EventStore

        return lambda airspace, fp, lead=True: EventStore(tmp_path, airspace, fp)
    url = request.getfixturevalue("pg_url")  # skips when PostgreSQL or psycopg is missing
    from utm_gcs.ansp.pgstore import PgEventStore

    class Leader(PgEventStore):
        def close(self) -> None:  # a clean stop gives the lease up, so the next open leads at once
            if self.term is not None:
                self.resign()
            super().close()

    def open_pg(airspace: str, fp: str, lead: bool = True) -> PgEventStore:
        store = Leader(url, airspace, fp)
        assert not lead or store.acquire(30.0) is not None
        return store
    return open_pg
