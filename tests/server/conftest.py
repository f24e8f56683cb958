"""Fixtures of the server tests: settings on a tmp path, an isolated migrated engine, a fake clock."""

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
def db_url(tmp_path: Path) -> str:
    """A fresh SQLite file per test."""
    return f"sqlite:///{tmp_path / 'tgld.db'}"


@pytest.fixture
def settings(db_url: str) -> Settings:
    """Settings on the tmp DB, without viser views and with a fixed admin password."""
    return Settings(
        _env_file=None,
        database_url=db_url,
        admin_password=ADMIN_PASSWORD,
        enable_view=False,
        conditions=("gap_acceptance", "gap_acceptance"),
        flush_interval_s=0.2,
        trust_model="constant",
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
def admin_auth() -> tuple[str, str]:
    """HTTP Basic credentials of the admin in ``settings``."""
    return ("admin", ADMIN_PASSWORD)
