"""Closed doors of the participant routes, on a real uvicorn on 127.0.0.1: frames over the limit refused as
their header arrives, binary and deeply nested frames refused cleanly (and counted), a foreign or ``null``
Origin refused, and an answers body over the limit refused before it is read whole."""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest
import uvicorn
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from server.api.participant import MAX_ANSWERS_BYTES, WS_CLOSE_TOO_BIG, WS_MAX_FRAME_BYTES
from server.app import create_app
from server.settings import Settings

AUTH = ("admin", "test-admin-pw-7f3a9c")  # conftest.ADMIN_PASSWORD
SOCKET_TIMEOUT_S = 10.0
"""Bound of every read in these tests: an old server that waited for a whole 300 MB body fails by it."""


@dataclass(frozen=True)
class Live:
    base: str
    port: int
    token: str

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/p/{self.token}"


@pytest.fixture
def live(settings: Settings) -> Iterator[Live]:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    s = settings.model_copy(update={"port": port, "allowed_origins": ["https://lab.example.org"]})
    app = create_app(s)
    config = uvicorn.Config(
        app, host="127.0.0.1", port=port, log_level="warning", lifespan="on", ws_max_size=WS_MAX_FRAME_BYTES
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    ready = threading.Event()
    for _ in range(500):  # bounded: about 10 s
        if server.started or not thread.is_alive():
            break
        ready.wait(0.02)
    assert server.started, "uvicorn did not start"
    base = f"http://127.0.0.1:{port}"
    try:
        r = httpx.post(f"{base}/api/admin/sessions", json={"participant_code": "P1", "study": "s"}, auth=AUTH)
        assert r.status_code == 201, r.text
        yield Live(base, port, r.json()["token"])
    finally:
        server.should_exit = True
        thread.join(30.0)
        sock.close()


def _refused(live: Live) -> dict:
    return httpx.get(f"{live.base}/healthz").json()["refused_messages"]


def _pong(ws, data: str = "x") -> list[dict]:
    ws.send(json.dumps({"type": "ping", "data": data}))
    seen = []
    while True:
        m = json.loads(ws.recv(timeout=SOCKET_TIMEOUT_S))
        seen.append(m)
        if m["type"] == "pong" and m["data"] == data:
            return seen


def test_a_frame_over_the_limit_closes_the_connection_unread_and_is_counted(live: Live) -> None:
    before = _refused(live)
    with connect(live.ws_url, max_size=None, open_timeout=SOCKET_TIMEOUT_S) as ws:
        _pong(ws)
        ws.send(json.dumps({"type": "ping", "data": "x" * (WS_MAX_FRAME_BYTES + 1)}))
        with pytest.raises(ConnectionClosed) as info:
            ws.recv(timeout=SOCKET_TIMEOUT_S)
            ws.recv(timeout=SOCKET_TIMEOUT_S)
    assert info.value.rcvd is not None and info.value.rcvd.code == WS_CLOSE_TOO_BIG
    assert _refused(live) == before + 1


def test_binary_and_deeply_nested_frames_are_refused_and_the_connection_goes_on(live: Live) -> None:
    before = _refused(live)
    with connect(live.ws_url, open_timeout=SOCKET_TIMEOUT_S) as ws:
        ws.send(b'{"type": "ping", "data": "binary"}')
        ws.send("[" * 1000)
        ws.send('{"type": "input", "held": ' + "[" * 1000 + "]" * 1000 + "}")
        ws.send('{"type": "input", "seq": 100000000000000000000}')
        ws.send('{"type": "input", "throttle": NaN}')
        msgs = _pong(ws)
    errors = [m["message"] for m in msgs if m["type"] == "error"]
    assert len(errors) == 5 and "binary frames are not accepted" in errors[0], errors
    assert _refused(live) == before + 5


@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://127.0.0.1:1"])
def test_a_foreign_or_null_origin_is_refused_before_the_handshake(live: Live, origin: str) -> None:
    before = _refused(live)
    with pytest.raises(InvalidStatus) as info:
        with connect(live.ws_url, origin=origin, open_timeout=SOCKET_TIMEOUT_S):  # type: ignore[arg-type]
            pass
    assert info.value.response.status_code == 403
    assert _refused(live) == before + 1


@pytest.mark.parametrize("origin", ["own", "https://lab.example.org", None])
def test_the_servers_own_and_configured_origins_connect(live: Live, origin: str | None) -> None:
    value = live.base if origin == "own" else origin
    with connect(live.ws_url, origin=value, open_timeout=SOCKET_TIMEOUT_S) as ws:  # type: ignore[arg-type]
        assert _pong(ws)[-1]["type"] == "pong"


def _raw_request(live: Live, head: str, body: bytes = b"") -> bytes:
    with socket.create_connection(("127.0.0.1", live.port), timeout=SOCKET_TIMEOUT_S) as s:
        s.sendall(head.encode() + b"\r\n" + body)
        return s.recv(65536)


def test_a_300_mb_answers_body_is_refused_from_its_content_length_before_it_is_read(live: Live) -> None:
    """Only the headers and 1 KiB are sent: a server that read the body whole would wait for the rest."""
    head = (
        "POST /api/p/bogus-token/steps/0/answers HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        "Content-Type: application/json\r\nContent-Length: 300000000\r\n"
    )
    reply = _raw_request(live, head, b"x" * 1024)
    assert reply.startswith(b"HTTP/1.1 413"), reply[:200]


def test_a_chunked_answers_body_is_refused_once_it_passes_the_limit(live: Live) -> None:
    """No Content-Length: the body streams in, and the refusal comes once the limit is passed."""
    chunk = b"x" * 8192
    body = b"".join(b"%x\r\n%s\r\n" % (len(chunk), chunk) for _ in range(MAX_ANSWERS_BYTES // len(chunk) + 2))
    head = (
        f"POST /api/p/{live.token}/steps/0/answers HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n"
    )
    reply = _raw_request(live, head, body)  # the terminating chunk is never sent
    assert reply.startswith(b"HTTP/1.1 413"), reply[:200]


def test_answers_of_nested_json_or_out_of_range_numbers_get_a_422_not_a_500(live: Live) -> None:
    url = f"{live.base}/api/p/{live.token}/steps/0/answers"
    r = httpx.post(url, content=b"[" * 5000, headers={"content-type": "application/json"})
    assert r.status_code == 422 and "could not be read" in r.json()["errors"]["_form"]
    r = httpx.post(url, json={"answers": {"agree": 10**30}})
    assert r.status_code == 422 and "agree" in r.json()["errors"]
    r = httpx.post(f"{live.base}/api/p/{live.token}/steps/{10**20}/answers", json={"answers": {}})
    assert r.status_code == 422
