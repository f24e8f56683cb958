"""The participant socket closes once when its worker dies, whichever task notices first.

CI caught the race (tests/server/test_workers.py, the crashed-worker test, 2026-12-25): the state
pusher closed with 1012, then the receive loop's close raised out of the handler ("Cannot call send
once a close message has been sent"), and the client lost the close code.
"""

from __future__ import annotations

import asyncio

import pytest
from fastapi import FastAPI, WebSocket
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.api.participant_ws import WS_CLOSE_RESTART, close_for_restart


def _app(concurrent: bool) -> FastAPI:
    app = FastAPI()

    @app.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        await websocket.accept()
        if concurrent:  # the pusher and the receive loop at once
            await asyncio.gather(close_for_restart(websocket), close_for_restart(websocket))
        else:  # one after the other
            await close_for_restart(websocket)
            await close_for_restart(websocket)

    return app


@pytest.mark.parametrize("concurrent", [False, True])
def test_two_closes_send_one_restart_close_and_raise_nothing(concurrent: bool) -> None:
    with TestClient(_app(concurrent)) as client, client.websocket_connect("/ws") as ws:
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
        assert closed.value.code == WS_CLOSE_RESTART
