"""Helpers shared by the server's API tests (not fixtures: plain functions on a TestClient or a websocket)."""

from __future__ import annotations

import json

from fastapi.testclient import TestClient
from sqlalchemy.orm import Session


def db_session(client: TestClient) -> Session:
    """A DB session of the app behind ``client``, after flushing the writer so every buffered row is there."""
    state = client.app.state.tgld
    state.writer.flush()
    return state.sessions()


def until_pong(ws, data: str = "x") -> list[dict]:
    """Send a ping and return every message up to its pong: a barrier behind all earlier messages."""
    ws.send_text(json.dumps({"type": "ping", "data": data}))
    seen = []
    while True:
        m = ws.receive_json()
        seen.append(m)
        if m["type"] == "pong" and m["data"] == data:
            return seen
