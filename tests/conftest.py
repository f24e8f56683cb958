"""Shared fixtures: a seeded RNG, the default scenario, a fake clock, and the database backends.

Database backends: every test that asks for ``db_backend`` (the server tests do through ``db_url``)
runs once on SQLite and once on PostgreSQL, unless it is marked ``sqlite_only`` (it tests something
only SQLite has: a file, its pragmas, a read-only file). The PostgreSQL variant needs a server:
``TGLD_TEST_PG_URL`` (a SQLAlchemy URL of a role that may create databases; ``.ci/run`` starts a
throwaway cluster and sets it). Unset, the PostgreSQL variants skip, saying so; with
``TGLD_TEST_PG_REQUIRED=1`` (CI) they fail instead. Each PostgreSQL test gets its own fresh
database, copied from a template migrated to head once per run, and dropped after the test.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator

# As in the CLI entry point: one torch thread (set before anything imports torch).
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tgld.scenario import load_scenario  # noqa: E402

PG_URL_ENV = "TGLD_TEST_PG_URL"
"""The PostgreSQL server of the PostgreSQL variants (a SQLAlchemy URL; its role must be able to create databases)."""
PG_REQUIRED_ENV = "TGLD_TEST_PG_REQUIRED"
"""Set to 1 (``.ci/run`` does): a missing or unreachable PostgreSQL fails the tests instead of skipping them."""
BACKENDS = ("sqlite", "postgresql")


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: tests never depend on global random state."""
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def scenario():
    """The shipped default scenario."""
    return load_scenario()


class FakeClock:
    """A clock that only moves when told to: timing tests never sleep."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.t_s = start_s

    def now(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s

    def sleep_until(self, t_s: float) -> None:
        self.t_s = max(self.t_s, t_s)


@pytest.fixture
def fake_clock() -> FakeClock:
    """A fake clock starting at 0 s."""
    return FakeClock()


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """Every test that uses ``db_backend`` (directly or through ``db_url``) runs on each backend."""
    if "db_backend" in metafunc.fixturenames:
        only = metafunc.definition.get_closest_marker("sqlite_only") is not None
        metafunc.parametrize("db_backend", BACKENDS[:1] if only else BACKENDS, indirect=True)


@pytest.fixture
def db_backend(request: pytest.FixtureRequest) -> str:
    """``sqlite`` or ``postgresql``: the backend of this variant of the test."""
    return str(request.param)


def _pg_unavailable(reason: str) -> None:
    if os.environ.get(PG_REQUIRED_ENV) == "1":
        pytest.fail(f"PostgreSQL is required ({PG_REQUIRED_ENV}=1) but {reason}")
    pytest.skip(f"PostgreSQL variant: {reason} (.ci/run starts a throwaway server and sets {PG_URL_ENV})")


class PgServer:
    """The PostgreSQL server of this run: makes a fresh database per test from a migrated template."""

    def __init__(self, url: str) -> None:
        from sqlalchemy import create_engine, text
        from sqlalchemy.engine import make_url

        from server.db import make_engine, upgrade_head

        self._url = make_url(url)
        self._admin = create_engine(url, isolation_level="AUTOCOMMIT", pool_pre_ping=True)
        self.template = f"tgld_tpl_{os.getpid()}_{secrets.token_hex(4)}"
        with self._admin.connect() as c:
            c.execute(text(f'CREATE DATABASE "{self.template}"'))
        eng = make_engine(self.url_of(self.template))
        try:
            upgrade_head(eng)
        finally:
            eng.dispose()  # a template must have no connections when it is copied

    def url_of(self, database: str) -> str:
        return self._url.set(database=database).render_as_string(hide_password=False)

    def fresh_database(self) -> str:
        from sqlalchemy import text

        name = f"tgld_t_{secrets.token_hex(6)}"
        with self._admin.connect() as c:
            c.execute(text(f'CREATE DATABASE "{name}" TEMPLATE "{self.template}"'))
        return name

    def drop(self, database: str) -> None:
        from sqlalchemy import text

        with self._admin.connect() as c:
            # FORCE: a worker process or a pool the test left open must not keep the database alive.
            c.execute(text(f'DROP DATABASE IF EXISTS "{database}" WITH (FORCE)'))

    def close(self) -> None:
        self.drop(self.template)
        self._admin.dispose()


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PgServer]:
    """The run's PostgreSQL server (skips, or fails under ``TGLD_TEST_PG_REQUIRED=1``, when there is none)."""
    url = os.environ.get(PG_URL_ENV, "").strip()
    if not url:
        _pg_unavailable(f"{PG_URL_ENV} is not set")
    try:
        server = PgServer(url)
    except Exception as e:  # noqa: BLE001 - any failure to reach or prepare the server is reported as one
        _pg_unavailable(f"the server at {PG_URL_ENV} could not be used: {type(e).__name__}: {e}")
    yield server
    server.close()


@pytest.fixture
def pg_url(pg_server: PgServer) -> Iterator[str]:
    """A fresh PostgreSQL database of its own for this test (migrated to head), dropped after it."""
    name = pg_server.fresh_database()
    yield pg_server.url_of(name)
    pg_server.drop(name)
