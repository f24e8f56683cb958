"""The migration matches the models; SQLite runs in WAL mode with foreign keys."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import inspect, text
from sqlalchemy.exc import IntegrityError

from server.db import make_engine, table_names, upgrade_head
from server.models import Base


def test_migration_creates_exactly_the_model_tables(tmp_path: Path) -> None:
    eng = make_engine(f"sqlite:///{tmp_path / 'm.db'}")
    upgrade_head(eng)
    assert table_names(eng) == set(Base.metadata.tables)
    insp = inspect(eng)
    for name, table in Base.metadata.tables.items():
        db_cols = {c["name"] for c in insp.get_columns(name)}
        assert db_cols == {c.name for c in table.columns}, name
    eng.dispose()


def test_migration_is_idempotent_and_autogenerate_finds_no_drift(tmp_path: Path) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    eng = make_engine(f"sqlite:///{tmp_path / 'm.db'}")
    upgrade_head(eng)
    upgrade_head(eng)
    with eng.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert diff == []
    eng.dispose()


@pytest.mark.sqlite_only
def test_sqlite_is_wal_with_foreign_keys(engine) -> None:
    with engine.connect() as conn:
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        with pytest.raises(IntegrityError):
            conn.execute(
                text("INSERT INTO events (trial_id, tick, t_s, kind, unix_ms) VALUES ('nope', 0, 0.0, 'start', 0.0)")
            )


def test_default_database_is_in_repo_data_folder() -> None:
    from server.settings import REPO_ROOT, Settings

    s = Settings(_env_file=None)
    assert s.database_url == f"sqlite:///{REPO_ROOT / 'data' / 'tgld.db'}"
    assert (REPO_ROOT / "server" / "settings.py").is_file()


def test_migration_renders_for_postgresql() -> None:
    import io

    from alembic import command

    from server.db import alembic_config

    cfg = alembic_config("postgresql://tgld:pw@localhost/tgld")
    buf = io.StringIO()
    cfg.output_buffer = buf
    command.upgrade(cfg, "head", sql=True)
    ddl = buf.getvalue()
    for name in Base.metadata.tables:
        assert f"CREATE TABLE {name} (" in ddl
    samples = ddl[ddl.index("CREATE TABLE samples (") :]
    assert samples.splitlines()[1].strip().startswith("id BIGSERIAL"), "64-bit sample keys on PostgreSQL"


def test_migration_0008_adds_the_trust_evidence_columns_and_downgrades(tmp_path: Path) -> None:
    from alembic import command

    from server.db import alembic_config

    eng = make_engine(f"sqlite:///{tmp_path / 'm.db'}")
    cfg = alembic_config(eng.url.render_as_string(hide_password=False))
    parts = {"final_trust_evidence_mean", "final_trust_steadiness", "final_trust_updates"}

    def migrate(fn, rev: str) -> set[str]:
        with eng.begin() as conn:
            cfg.attributes["connection"] = conn
            fn(cfg, rev)
        return {c["name"] for c in inspect(eng).get_columns("trial_metrics")}

    assert not parts & migrate(command.upgrade, "0006_input_connections")
    with eng.begin() as conn:
        conn.execute(text("PRAGMA foreign_keys = OFF"))  # a metrics row alone, without its trial
        conn.execute(
            text(
                "INSERT INTO trial_metrics (trial_id, metrics, final_p_j, final_p_j_raw, end_tick, computed_at) "
                "VALUES ('t1', '{}', 0.5, 0.6, 10, '2026-01-01')"
            )
        )
    assert parts <= migrate(command.upgrade, "head")
    with eng.connect() as conn:
        row = conn.execute(text("SELECT final_p_j_raw, final_trust_evidence_mean FROM trial_metrics")).one()
    assert tuple(row) == (0.6, None), "older trials keep their raw p_j and have no parts"
    assert not parts & migrate(command.downgrade, "0006_input_connections")
    with eng.connect() as conn:
        assert conn.execute(text("SELECT final_p_j_raw FROM trial_metrics")).scalar_one() == 0.6
    assert parts <= migrate(command.upgrade, "head")
    eng.dispose()
