"""The participant's websocket: inputs, ``ready``, ``next`` and pings in; the state, pongs and refusals out.

A token no session has is accepted, then closed with code 4404 and the reason (a browser cannot read
the body of a refused handshake). The HTTP routes of the participant are ``server.api.participant``,
which includes this router.
"""

from __future__ import annotations

import asyncio
import logging

import pydantic_core
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError
from starlette.websockets import WebSocketState

from server import crud
from server.api.origins import origin_allowed
from server.api.participant_state import _row_state, _state
from server.api.takeover import CONNECTION_ID_PARAM, SEATS, Seat, connection_id_from, hand_over
from server.deps import ManagerDep, StateDep
from server.errors import RuntimeStoppedError, SessionClosedError, UnknownSessionError
from server.logs import session_logger
from server.runtime.input_path import InputMsg
from server.runtime.interface import Runtime
from server.schemas import (
    CLIENT_MESSAGE,
    MESSAGE_TYPES,
    ClientMessage,
    InputMessage,
    NextMessage,
    PingMessage,
    ReadyMessage,
    error_responses,
)
from tgld.errors import TgldError

logger = logging.getLogger("server.api.participant")
"""The participant routes' logger (its lines kept the name they had before the websocket was split off)."""
router = APIRouter(tags=["participant"], responses=error_responses(404))

WS_CLOSE_UNKNOWN_TOKEN = 4404
"""Close code of a websocket whose token no session has."""
WS_CLOSE_CANNOT_START = 1011
"""Close code when the session's trial cannot start (a server-side configuration problem)."""
WS_CLOSE_POLICY = 1008
"""Policy violation: the websocket's Origin is not allowed (sent as HTTP 403 before the handshake)."""
WS_CLOSE_TOO_BIG = 1009
"""Message too big: a frame over ``WS_MAX_FRAME_BYTES`` (closed by the server before it is read)."""
WS_MAX_FRAME_BYTES = 16384
"""Largest websocket frame the server reads (uvicorn's ``ws_max_size``): a longer frame closes the connection
with 1009 as its header arrives, without reading it. Four bytes a character covers any frame that
``MAX_MESSAGE_CHARS`` could accept."""
WS_CLOSE_RESTART = 1012
"""Service restart: the session's worker process died; the page reconnects and the session is recovered."""
STATE_PUSH_INTERVAL_S = 0.2
"""How often the websocket pushes the state (speed for the page's HUD) [s]."""
MAX_MESSAGE_CHARS = 4096
"""Longer messages are refused unread."""


class RefusedMessage(ValueError):
    """A websocket message that is refused: ``reason`` counts it, ``message`` tells the page."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
        self.message = message


def parse_message(text: str) -> ClientMessage:
    """One websocket text frame as its message (``server.schemas.ClientMessage``); ``RefusedMessage`` otherwise.

    Every field is bounded by the schema; key codes outside the allow-list refuse the whole message.
    """
    if len(text) > MAX_MESSAGE_CHARS:
        raise RefusedMessage("too_long", "message too long")
    try:
        return CLIENT_MESSAGE.validate_json(text)
    except ValidationError as err:
        errors = err.errors(include_url=False, include_input=False)
        kind = _kind(text)
        if kind not in MESSAGE_TYPES:  # not JSON, not an object, or no type we know
            raise RefusedMessage("unknown_type", f"unknown message type {kind!r}") from None
        bad_key = any(e["loc"][1:2] == ("held",) and e["type"] == "literal_error" for e in errors)
        reason = "bad_key" if bad_key else f"bad_{kind}"
        detail = "; ".join(f"{'.'.join(str(x) for x in e['loc'][1:])}: {e['msg']}" for e in errors)
        raise RefusedMessage(reason, f"bad {kind} message: {detail}") from None


def input_msg(m: InputMessage, raw: str, connection_id: str | None = None) -> InputMsg:
    """The runtime's record of a parsed input message (stamped at receipt by ``Runtime.submit_input``)."""
    return InputMsg(
        held=frozenset(m.held),
        throttle=m.throttle,
        brake=m.brake,
        client_ts_ms=m.client_ts_ms,
        seq=m.seq,
        raw=raw,
        connection_id=connection_id,
    )


@router.websocket("/ws/p/{token}")
async def participant_ws(websocket: WebSocket, token: str, manager: ManagerDep, state: StateDep) -> None:
    """In ``input``, ``ready`` (the page's view has loaded), ``next``, ``ping`` (``server.schemas.ClientMessage``);
    out ``state`` (on every change and at 5 Hz), ``pong``, ``error`` (a refused message, counted), and
    ``superseded`` before a close with 4409 when a newer tab takes over (``server.api.takeover``).

    ``?page=<id>`` names the page load (16-64 hex digits); its inputs are stored with it.
    """
    refused = state.refused_messages
    origin = websocket.headers.get("origin")
    if not origin_allowed(origin, websocket, state.settings):
        # Refused before the handshake completes (HTTP 403): a page of another site cannot drive a session.
        refused["bad_origin"] += 1
        logger.warning("websocket refused: origin %r is not this server's", origin)
        await websocket.close(code=WS_CLOSE_POLICY)
        return
    seat = Seat(connection_id_from(websocket.query_params.get(CONNECTION_ID_PARAM)), websocket)
    await websocket.accept()
    try:
        rt = await asyncio.to_thread(manager.load, token)
    except UnknownSessionError as err:
        await websocket.close(code=WS_CLOSE_UNKNOWN_TOKEN, reason=_close_reason(str(err)))
        return
    except SessionClosedError:  # the study is done: its state from the row, and no worker for it
        await _serve_closed(websocket, token, state)
        return
    except RuntimeStoppedError as err:  # its worker process could not start
        logger.error("session %s cannot start: %s", token[:6], err)
        await websocket.close(code=WS_CLOSE_CANNOT_START, reason=_close_reason(f"cannot start the session: {err}"))
        return
    try:
        try:
            await asyncio.to_thread(rt.connect)
        except RuntimeStoppedError:
            # Retired as idle between the load and the connect: its state is in the database; load it again.
            rt = await asyncio.to_thread(manager.load, token)
            await asyncio.to_thread(rt.connect)
    except TgldError as err:
        session_logger(logger, rt.session_id).error("cannot start its trial: %s", err)
        await websocket.close(code=WS_CLOSE_CANNOT_START, reason=_close_reason(f"cannot start the drive: {err}"))
        return
    # The newest connection drives: an older tab of this session is told so and closed.
    prev = SEATS.claim(token, seat)
    if prev is not None:
        session_logger(logger, rt.session_id).info("a newer tab took over the drive")
        await hand_over(prev)
    pusher = asyncio.create_task(_push_state(websocket, rt))
    try:
        while True:
            frame = await seat.receive()
            if frame is None or seat.superseded:
                break  # taken over: this tab's keys and heartbeats no longer count
            if frame["type"] == "websocket.disconnect":
                if frame.get("code") == WS_CLOSE_TOO_BIG:  # over WS_MAX_FRAME_BYTES: refused by the server unread
                    refused["too_large"] += 1
                raise WebSocketDisconnect(frame.get("code", 1000), frame.get("reason"))
            text = frame.get("text")
            try:
                if text is None:
                    raise RefusedMessage("binary", "binary frames are not accepted; send JSON text")
                msg = parse_message(text)
            except RefusedMessage as err:
                refused[err.reason] += 1
                session_logger(logger, rt.session_id).debug("refused a message (%s)", err.reason)
                await websocket.send_json({"type": "error", "message": err.message})
                continue
            if isinstance(msg, InputMessage):
                rt.submit_input(input_msg(msg, text, seat.connection_id))
            elif isinstance(msg, ReadyMessage):
                await asyncio.to_thread(rt.page_ready)
            elif isinstance(msg, NextMessage):
                accepted = await asyncio.to_thread(rt.request_next)
                if not accepted:
                    await websocket.send_json({"type": "error", "message": f"nothing to continue ({rt.phase})"})
            elif isinstance(msg, PingMessage):
                # Answered after every earlier message is handled: a client can use it as a barrier or for RTT.
                await websocket.send_json({"type": "pong", "data": msg.data})
    except WebSocketDisconnect:
        pass  # the normal end of a connection; the runtime hears of it below
    except RuntimeStoppedError as err:
        # The session's worker died: the page reconnects, and the new connection recovers the session.
        session_logger(logger, rt.session_id).error("%s", err)
        await close_for_restart(websocket)
    finally:
        pusher.cancel()
        SEATS.release(token, seat)
        # Called directly, not in a worker thread: a cancelled handler could not await it. It only
        # waits for the session lock, which a tick holds for about a millisecond.
        rt.disconnect()


async def close_for_restart(websocket: WebSocket) -> None:
    """Close with WS_CLOSE_RESTART (the page reconnects and the new connection recovers the session), once.

    Both the state pusher (``rt.dead``) and the receive loop (``RuntimeStoppedError`` on the next input)
    notice a dead worker, in either order; a second close would raise out of the handler ("Cannot call
    send once a close message has been sent") and lose the first close's code for the client. Starlette
    marks the socket disconnected before its close message is awaited, so the check and the close do
    not interleave with the other task's.
    """
    if websocket.application_state == WebSocketState.DISCONNECTED:
        return
    await websocket.close(code=WS_CLOSE_RESTART, reason=_close_reason("the session restarts"))


def _close_reason(text: str) -> str:
    """A close reason within the protocol's 123 bytes."""
    raw = text.encode()
    return text if len(raw) <= 123 else raw[:120].decode(errors="ignore") + "..."


def _kind(text: str) -> object:
    """The ``type`` of a JSON object message; None for anything else (pydantic's parser: a bounded depth,
    so 1000 nested brackets are a ValueError here, not a RecursionError)."""
    try:
        data = pydantic_core.from_json(text)
    except ValueError:
        return None
    return data.get("type") if isinstance(data, dict) else None


async def _serve_closed(websocket: WebSocket, token: str, state) -> None:
    """A finished session's websocket: its state once, pongs to pings, until the page goes."""
    with state.sessions() as db:
        row = crud.get_session_by_token(db=db, token=token)
        snap = _row_state(row, state)
    try:
        await websocket.send_json({"type": "state", **snap})
        while True:
            frame = await websocket.receive()
            if frame["type"] == "websocket.disconnect":
                return
            try:
                msg = parse_message(frame["text"]) if frame.get("text") is not None else None
            except RefusedMessage:
                continue
            if isinstance(msg, PingMessage):
                await websocket.send_json({"type": "pong", "data": msg.data})
    except WebSocketDisconnect:
        pass


async def _push_state(websocket: WebSocket, rt: Runtime) -> None:
    last_version = -1
    last_push = 0.0
    loop = asyncio.get_running_loop()
    while True:
        if rt.dead is not None:
            # The worker died (its pipe reached EOF) and the manager is recovering the session: close, so the
            # page reconnects and gets the recovered state instead of a frozen drive.
            await close_for_restart(websocket)
            return
        now = loop.time()
        version = rt.version
        if version != last_version or now - last_push >= STATE_PUSH_INTERVAL_S:
            try:
                await websocket.send_json({"type": "state", **_state(rt)})
            except (WebSocketDisconnect, RuntimeError):
                return  # closed under us; the receive side ends the connection
            last_version, last_push = version, now
        await asyncio.sleep(0.05)
