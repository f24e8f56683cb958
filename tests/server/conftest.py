"""Fixtures of the server tests: settings on a tmp path, an isolated migrated engine (SQLite and PostgreSQL), a fake clock."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import Engine

from server.clock import FakeClock
from server.db import make_engine, upgrade_head
from server.settings import Settings

ADMIN_PASSWORD = "test-admin-pw-7f3a9c"


@pytest.fixture
def db_url(tmp_path: Path, db_backend: str, request: pytest.FixtureRequest) -> str:
    """A fresh database per test: a SQLite file, or (the PostgreSQL variant) a database of its own on the
    run's PostgreSQL server, already migrated (see ``tests/conftest.py``)."""
    if db_backend == "postgresql":
        return str(request.getfixturevalue("pg_url"))
    return f"sqlite:///{tmp_path / 'tgld.db'}"


def write_protocol(path: Path, *, trials_per_condition: int = 1, policy: str = "repeat", **blocks) -> Path:
    """The default protocol with a rule-based practice drive and ``trials_per_condition`` trials per condition."""
    import yaml

    from questionnaires import DEFAULT_PROTOCOL_PATH

    data = yaml.safe_load(DEFAULT_PROTOCOL_PATH.read_text())
    for page in data["sequence"]:
        if page["kind"] == "practice":
            page["condition"] = "gap_acceptance"
    data["blocks"]["trials_per_condition"] = trials_per_condition
    data["blocks"].update(blocks)
    data["interrupted_trial"]["policy"] = policy
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture
def make_protocol(tmp_path: Path):
    """``make_protocol(name, **changes) -> Path``: a protocol file in tmp (see ``write_protocol``)."""
    return lambda name="variant.yaml", **kw: write_protocol(tmp_path / name, **kw)


@pytest.fixture
def protocol_path(tmp_path: Path) -> Path:
    """Consent, demographics, the DBQ, a gap_acceptance practice, 1 trial each of tgld and baseline, the end."""
    return write_protocol(tmp_path / "protocol.yaml")


@pytest.fixture
def settings(db_url: str, protocol_path: Path) -> Settings:
    """Settings on the tmp DB and protocol, without viser views and with a fixed admin password."""
    return Settings(
        _env_file=None,
        database_url=db_url,
        admin_password=ADMIN_PASSWORD,
        enable_view=False,
        protocol_path=protocol_path,
        flush_interval_s=0.2,
        trust_model="constant",
        session_workers="thread",  # the API tests step the loops on a fake clock, in this process
    )


@pytest.fixture
def engine(db_url: str) -> Engine:
    """A migrated engine on the tmp DB."""
    eng = make_engine(db_url)
    upgrade_head(eng)
    yield eng
    eng.dispose()


@pytest.fixture
def clock() -> FakeClock:
    """A fake clock at t = 0."""
    return FakeClock()


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator."""
    return np.random.default_rng(0)


@pytest.fixture
def admin_auth():
    """``auth=`` of the admin in ``settings`` for TestClient requests (``tests.server.helpers.admin_auth``)."""
    from tests.server.helpers import admin_auth as login

    return login("admin", ADMIN_PASSWORD)


@pytest.fixture
def client(settings: Settings):
    """The app on the test settings and a fake clock, its session loops stepped by the test (not autostarted)."""
    from fastapi.testclient import TestClient

    from server.app import create_app

    with TestClient(create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)) as c:
        yield c
