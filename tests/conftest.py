"""Fixtures shared by every test folder: a real PostgreSQL server in a temporary folder."""

from __future__ import annotations

import itertools
import shutil
import tempfile

import pytest

_databases = itertools.count(1)


def _postgres_or_skip():
    try:
        import psycopg  # noqa: F401
    except ImportError:
        pytest.skip("psycopg is not installed (pip install -e '.[test]')")
    from utm_gcs.io.pgserver import postgres_bin_dir

    if postgres_bin_dir() is None:
        pytest.skip("PostgreSQL is not installed (apt-get install postgresql)")


def _local_postgres():
    _postgres_or_skip()
    from utm_gcs.io.pgserver import LocalPostgres

    folder = tempfile.mkdtemp(prefix="utm-gcs-pg-")
    try:
        with LocalPostgres(folder, fsync=False) as server:
            yield server
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="session")
def postgres():
    """A PostgreSQL server of the test session on a free port on 127.0.0.1 (never the system service).

    Its folder is made under the system temp folder rather than pytest's, which is private to root
    (as root the server runs as the ``postgres`` user). fsync is off: the tests kill processes, not
    the machine, and a commit still returns only after its WAL reached the kernel (see pgserver)."""
    yield from _local_postgres()


@pytest.fixture
def pg_url(postgres) -> str:
    """A fresh database of its own for one test."""
    return postgres.create_database(f"t{next(_databases)}")


@pytest.fixture
def own_postgres():
    """A PostgreSQL server of this test alone (to kill and restart); fsync off as in :func:`postgres`."""
    yield from _local_postgres()
