"""A database that refuses writes: no 2xx for a change that is not stored (the commit runs before the
response), a 503 with a clear message instead, and the same request stored once the database is back."""

from __future__ import annotations

import sqlite3

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event, func, select
from sqlalchemy.exc import OperationalError

from server.app import create_app
from server.clock import FakeClock
from server.models import SessionRow
from tests.server.conftest import ADMIN_PASSWORD
from tests.server.helpers import admin_auth
from tests.server.test_persistence import refused_writes

AUTH = admin_auth("admin", ADMIN_PASSWORD)


@pytest.fixture
def client(settings):
    app = create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app) as c:
        assert c.get("/api/admin/export", auth=AUTH).status_code == 200  # log in before the database refuses
        yield c


def _n_sessions(client: TestClient) -> int:
    with client.app.state.tgld.engine.connect() as c:
        return c.execute(select(func.count()).select_from(SessionRow)).scalar_one()


def test_a_refused_commit_is_a_503_never_a_201_for_a_session_that_is_not_stored(client: TestClient) -> None:
    """The issue's probe: with a full disk the admin got 201s and links to sessions that were never stored,
    because ``get_db`` committed after the response had gone out. Here the database refuses the COMMIT."""
    engine = client.app.state.tgld.engine
    refusing = {"on": True}

    def refuse_commit(_conn) -> None:  # noqa: ANN001 - a SQLAlchemy connection
        if refusing["on"]:
            raise OperationalError("COMMIT", {}, sqlite3.OperationalError("database or disk is full"))

    event.listen(engine, "commit", refuse_commit)
    try:
        r = client.post("/api/admin/sessions", json={"participant_code": "P1", "study": "s"}, auth=AUTH)
        assert r.status_code == 503, r.text
        assert "did not store" in r.json()["detail"] and "disk is full" in r.json()["detail"]
        assert r.headers["retry-after"] == "5"
        refusing["on"] = False
        assert _n_sessions(client) == 0
        r = client.post("/api/admin/sessions", json={"participant_code": "P1", "study": "s"}, auth=AUTH)
        assert r.status_code == 201, r.text
        assert _n_sessions(client) == 1
    finally:
        event.remove(engine, "commit", refuse_commit)


@pytest.mark.parametrize("how", ["read_only", "full"])
def test_a_read_only_or_full_database_answers_503_and_stores_nothing(client: TestClient, how: str) -> None:
    engine = client.app.state.tgld.engine
    codes = []
    with refused_writes(engine, how) as db:
        for i in range(30):  # a full database takes a few rows into its free pages before it refuses
            r = client.post("/api/admin/sessions", json={"participant_code": f"P{i}", "study": "s"}, auth=AUTH)
            codes.append(r.status_code)
            if r.status_code == 503:
                assert "did not store" in r.json()["detail"]
                break
        stored = _n_sessions(client)
        db["on"] = False
        r = client.post("/api/admin/sessions", json={"participant_code": "Pz", "study": "s"}, auth=AUTH)
        assert r.status_code == 201
    assert codes[-1] == 503 and set(codes) <= {201, 503}, codes
    assert stored == codes.count(201), "every 201 is a stored session, and only those"
