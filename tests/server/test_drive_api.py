"""The participant's websocket (issue 14): inputs carry their page load's connection id, and a second tab
takes over the drive from the first."""

from __future__ import annotations

import csv
import io
import json

from fastapi.testclient import TestClient
from sqlalchemy import select
from starlette.websockets import WebSocketDisconnect

from server.api.takeover import TAKEN_OVER_MESSAGE, WS_CLOSE_SUPERSEDED
from server.models import InputMessage
from tests.server.helpers import db_session, until_pong
from tests.server.test_api import AUTH, _new_session, _ready, _to_first_drive

PAGE_A = "a" * 32
PAGE_B = "b" * 32


def _input(ws, held: list[str], seq: int) -> None:
    ws.send_text(json.dumps({"type": "input", "held": held, "throttle": None, "brake": None, "seq": seq}))


def test_inputs_are_stored_and_exported_with_their_page_loads_connection_id(client: TestClient) -> None:
    s = _new_session(client)
    token = s["token"]
    _to_first_drive(client, token)
    manager = client.app.state.tgld.manager
    with client.websocket_connect(f"/ws/p/{token}?page={PAGE_A}") as ws:
        ws.receive_json()
        _ready(ws)
        _input(ws, ["ArrowUp"], 1)
        _input(ws, [], 2)
        until_pong(ws)
        manager.get(token).run(until_s=0.2)
    # A reload: a new page load counts its seq from 1 again, under a new id.
    with client.websocket_connect(f"/ws/p/{token}?page={PAGE_B}") as ws:
        ws.receive_json()
        _input(ws, ["ArrowDown"], 1)
        until_pong(ws)
        manager.get(token).run(until_s=0.4)
    # No id, or a malformed one: the server names the connection itself.
    with client.websocket_connect(f"/ws/p/{token}?page=not-hex") as ws:
        ws.receive_json()
        _input(ws, [], 1)
        until_pong(ws)
        manager.get(token).run(until_s=0.6)
    with db_session(client) as db:
        rows = db.scalars(select(InputMessage).order_by(InputMessage.id)).all()
    assert [(r.connection_id, r.seq) for r in rows[:3]] == [(PAGE_A, 1), (PAGE_A, 2), (PAGE_B, 1)]
    own = rows[3].connection_id
    assert own is not None and own not in (PAGE_A, PAGE_B) and len(own) == 32
    keys = [(r.connection_id, r.seq) for r in rows]
    assert len(set(keys)) == len(keys), "(connection_id, seq) is unique"

    r = client.get("/api/admin/export/inputs.csv", auth=AUTH)
    assert r.status_code == 200, r.text
    exported = list(csv.DictReader(io.StringIO(r.text)))
    assert [(r["connection_id"], r["seq"]) for r in exported[:3]] == [(PAGE_A, "1"), (PAGE_A, "2"), (PAGE_B, "1")]


def test_a_second_tab_takes_over_and_the_first_tabs_heartbeats_no_longer_count(client: TestClient) -> None:
    s = _new_session(client)
    token = s["token"]
    _to_first_drive(client, token)
    manager = client.app.state.tgld.manager
    with client.websocket_connect(f"/ws/p/{token}?page={PAGE_A}") as old:
        old.receive_json()
        _ready(old)
        rt = manager.get(token)
        assert rt.phase == "driving"
        with client.websocket_connect(f"/ws/p/{token}?page={PAGE_B}") as new:
            new.receive_json()
            # The old tab hears that the drive continues elsewhere, then its socket closes.
            seen: list[dict] = []
            code = None
            try:
                for _ in range(25):  # the state is pushed at 5 Hz: 5 s at most
                    seen.append(old.receive_json())
            except WebSocketDisconnect as closed:
                code = closed.code
            assert code == WS_CLOSE_SUPERSEDED
            assert {"type": "superseded", "message": TAKEN_OVER_MESSAGE} in seen
            # The new tab resumes the drive like a start (issue 14.3): frozen until its page is ready.
            assert rt.phase == "paused" and rt.connections == 1
            _ready(new)
            _input(new, ["ArrowUp"], 1)
            until_pong(new)
            rt.run(until_s=0.3)
            assert rt.input.held == frozenset({"ArrowUp"})
            assert rt.phase == "driving" and rt.connections == 1, "the new tab drives once its page is ready"
            # The old page's heartbeat (nothing held) would release the key; its socket is closed, so it cannot.
            _input(old, [], 99)
            rt.run(until_s=0.45)
            assert rt.input.held == frozenset({"ArrowUp"}), "the new tab's key stays held"
    with db_session(client) as db:
        ids = {r.connection_id for r in db.scalars(select(InputMessage))}
    assert ids == {PAGE_B}
