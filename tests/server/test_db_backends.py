"""The database fixture itself: each variant runs on its backend, and each PostgreSQL test has a fresh database."""

from __future__ import annotations

from sqlalchemy import Engine, func, insert, select, text

from server.db import make_engine, table_names
from server.models import Study


def test_each_variant_runs_on_its_backend_migrated_and_empty(engine: Engine, db_backend: str) -> None:
    assert engine.dialect.name == db_backend
    assert {"studies", "sessions", "trials", "samples"} <= table_names(engine)
    with engine.connect() as c:
        assert c.scalar(select(func.count()).select_from(Study)) == 0


def test_each_postgresql_test_gets_a_database_of_its_own(pg_server) -> None:
    a, b = pg_server.fresh_database(), pg_server.fresh_database()
    assert a != b
    eng_a, eng_b = make_engine(pg_server.url_of(a)), make_engine(pg_server.url_of(b))
    try:
        with eng_a.begin() as c:
            c.execute(insert(Study).values(name="only-in-a"))
        with eng_b.connect() as c:
            assert c.scalar(select(func.count()).select_from(Study)) == 0, "copied from the template, not from a"
    finally:
        eng_a.dispose()
        eng_b.dispose()
        pg_server.drop(a)
        pg_server.drop(b)
    maintenance = make_engine(pg_server.url_of("postgres"))
    try:
        with maintenance.connect() as c:
            left = c.scalar(text("SELECT count(*) FROM pg_database WHERE datname IN (:a, :b)"), {"a": a, "b": b})
    finally:
        maintenance.dispose()
    assert left == 0, "dropped after the test"
