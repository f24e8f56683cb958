"""An export refuses (503) while rows wait behind a failed flush, and warns (a header; a note in the CLI's
output) when the writer quarantined rows: never stale data without a word (issue 15)."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from server import export
from server.cli import main
from server.clock import FakeClock
from server.db import make_engine
from server.models import SessionRow
from server.persistence import QUARANTINE_AFTER_FAILURES, BatchWriter
from tests.server.helpers import admin_auth
from tests.server.test_persistence import refused_writes

AUTH = admin_auth()  # the admin of conftest.settings


def _session_id(client: TestClient) -> int:
    r = client.post("/api/admin/sessions", json={"participant_code": "P1", "study": "s"}, auth=AUTH)
    assert r.status_code == 201, r.text
    return r.json()["session_id"]


def _quarantine_one_row(writer: BatchWriter, sid: int) -> None:
    """An update no database can take (an int beyond 64 bits) through the writer's own quarantine path."""
    writer.update("sessions", sid, {"current_step": 10**20})
    for _ in range(QUARANTINE_AFTER_FAILURES + 1):
        writer.flush()
    assert writer.health().quarantined_rows == 1


@pytest.mark.parametrize("path", ["/api/admin/export/sessions.csv", "/api/admin/export.zip"])
def test_an_export_behind_a_failed_flush_is_refused_then_served_once_the_rows_are_written(
    client: TestClient, path: str
) -> None:
    state = client.app.state.tgld
    sid = _session_id(client)
    with refused_writes(state.engine, "read_only") as db:
        state.writer.update("sessions", sid, {"phase": "done"})
        r = client.get(path, auth=AUTH)
        assert r.status_code == 503, r.text
        detail = r.json()["detail"]
        # The cause is named: SQLite's "readonly database", PostgreSQL's ReadOnlySqlTransaction.
        cause_named = "readonly" in detail or "ReadOnlySqlTransaction" in detail
        assert "not yet in the database" in detail and cause_named and "/healthz" in detail
        db["on"] = False
        r = client.get(path, auth=AUTH)
    assert r.status_code == 200 and export.WARNING_HEADER.lower() not in r.headers
    with state.sessions() as s:
        assert s.scalar(select(SessionRow.phase).where(SessionRow.id == sid)) == "done", "the kept row was written"


def test_an_export_with_quarantined_rows_says_so_in_a_header(client: TestClient) -> None:
    state = client.app.state.tgld
    sid = _session_id(client)
    _quarantine_one_row(state.writer, sid)
    r = client.get("/api/admin/export/sessions.csv", auth=AUTH)
    assert r.status_code == 200
    assert "1 rows could not be stored" in r.headers[export.WARNING_HEADER]


def test_the_cli_export_notes_quarantined_rows(tmp_path: Path, monkeypatch, capsys) -> None:
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    monkeypatch.setenv("TGLD_DATABASE_URL", url)
    monkeypatch.delenv("TGLD_ADMIN_PASSWORD", raising=False)
    assert main(["session", "create", "--participant", "P1"]) == 0
    assert main(["export", "--out", str(tmp_path / "clean"), "--no-parquet"]) == 0
    assert "note:" not in capsys.readouterr().out
    engine = make_engine(url)
    writer = BatchWriter(engine, flush_interval_s=0.5, clock=FakeClock())
    with engine.connect() as c:
        sid = c.scalar(select(SessionRow.id))
    _quarantine_one_row(writer, sid)
    engine.dispose()
    assert main(["export", "--out", str(tmp_path / "out"), "--no-parquet"]) == 0
    out = capsys.readouterr().out
    assert "note: 1 rows could not be stored in their tables and are kept in the writer_quarantine table" in out
