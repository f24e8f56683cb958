"""Helpers shared by the server's tests (not fixtures: plain functions on a TestClient, a websocket, or an
engine and a fake clock for a session runtime)."""

from __future__ import annotations

import json
from collections.abc import Generator

import httpx
from fastapi.testclient import TestClient
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from questionnaires import Protocol, Step, load_protocol
from server.clock import FakeClock
from server.persistence import BatchWriter
from server.runtime.params import RuntimeParams, TrustFactory
from server.runtime.render_pump import ViewFactory
from server.runtime.session import SessionRuntime
from tgld.scenario import Scenario, load_scenario


def db_session(client: TestClient) -> Session:
    """A DB session of the app behind ``client``, after flushing the writer so every buffered row is there."""
    state = client.app.state.tgld
    state.writer.flush()
    return state.sessions()


def seed_session(engine: Engine) -> int:
    """A new session (participant P1 of study ``s``, the default protocol) in the database; its id."""
    from server import study
    from server.db import make_sessionmaker, session_scope

    with session_scope(make_sessionmaker(engine)) as db:
        return study.create_session(
            db=db, participant_code="P1", study_name="s", protocol=load_protocol(), default_gamma=0.5
        ).id


def session_runtime(
    engine: Engine,
    clock: FakeClock,
    *,
    steps: list[Step],
    scenario: Scenario | None = None,
    protocol: Protocol | None = None,
    params: RuntimeParams | None = None,
    view_factory: ViewFactory | None = None,
    trust_factory: TrustFactory | None = None,
) -> tuple[SessionRuntime, BatchWriter]:
    """A runtime of a new session (``seed_session``) over ``steps`` on ``clock``, and its writer (not started)."""
    writer = BatchWriter(engine, flush_interval_s=0.5, clock=clock)
    rt = SessionRuntime(
        session_id=seed_session(engine),
        token="tok",
        scenario=scenario or load_scenario(),
        steps=steps,
        protocol=protocol or load_protocol(),
        gamma=0.5,
        writer=writer,
        clock=clock,
        params=params or RuntimeParams(),
        view_factory=view_factory,
        trust_factory=trust_factory,
    )
    return rt, writer


def until_pong(ws, data: str = "x") -> list[dict]:
    """Send a ping and return every message up to its pong: a barrier behind all earlier messages."""
    ws.send_text(json.dumps({"type": "ping", "data": data}))
    seen = []
    while True:
        m = ws.receive_json()
        seen.append(m)
        if m["type"] == "pong" and m["data"] == data:
            return seen


class AdminLogin(httpx.Auth):
    requires_response_body = True
    """``auth=`` of a TestClient request made as the admin: logs in once per app, makes an API token, logs
    out again (so the client's cookie jar keeps no admin cookie), and sends ``Authorization: Bearer``.

    The one place the server tests log in (``admin_auth``): a refused token (a new app, a new database)
    starts the round again.
    """

    requires_response_body = True

    def __init__(self, username: str, password: str) -> None:
        self.username = username
        self.password = password
        self.token: str | None = None

    def _new_token(self, request: httpx.Request) -> Generator[httpx.Request, httpx.Response, None]:
        base = request.url.copy_with(path="/", query=None)
        login = yield httpx.Request(
            "POST", base.join("/api/auth/login"), json={"username": self.username, "password": self.password}
        )
        assert login.status_code == 200, (login.status_code, login.text)
        cookie = f"tgld_admin={login.cookies['tgld_admin']}"
        headers = {"Cookie": cookie, "X-CSRF-Token": login.json()["csrf_token"]}
        made = yield httpx.Request("POST", base.join("/api/admin/tokens"), json={"name": "tests"}, headers=headers)
        assert made.status_code == 201, (made.status_code, made.text)
        out = yield httpx.Request("POST", base.join("/api/auth/logout"), headers=headers)
        assert out.status_code == 204, (out.status_code, out.text)
        self.token = made.json()["token"]

    def auth_flow(self, request: httpx.Request) -> Generator[httpx.Request, httpx.Response, None]:
        if self.token is None:
            yield from self._new_token(request)
        request.headers["Authorization"] = f"Bearer {self.token}"
        response = yield request
        if response.status_code == 401:
            yield from self._new_token(request)
            request.headers["Authorization"] = f"Bearer {self.token}"
            yield request


def admin_auth(username: str = "admin", password: str = "test-admin-pw-7f3a9c") -> AdminLogin:
    """The admin's ``auth=`` for TestClient requests (defaults: the admin of ``tests/server/conftest.settings``)."""
    return AdminLogin(username, password)
