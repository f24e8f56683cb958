"""Participant routes: the page, its state and current step, answers, the continue action and the websocket.

A participant reaches only their own session: every route takes the link's
token, and a token no session has gets a 404 refusal: an HTML page for
``/p/{token}`` (what a person opens), JSON elsewhere (the websocket is
accepted, then closed with code 4404 and the reason, because a browser cannot
read the body of a refused handshake).

Blinding: no participant route or message names a drive's condition.
"""

from __future__ import annotations

import asyncio
import html
import logging
from functools import partial
from typing import Annotated, Any

import pydantic_core
from fastapi import APIRouter, HTTPException, Path, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from pydantic import ValidationError
from sqlalchemy.exc import SQLAlchemyError

from questionnaires import FORM_ERROR_KEY, AnswerValidationError
from server import crud, study
from server.api.origins import origin_allowed
from server.api.takeover import CONNECTION_ID_PARAM, SEATS, Seat, connection_id_from, hand_over
from server.deps import AdminDep, ManagerDep, SessionDep, StateDep, db_unavailable
from server.errors import RuntimeStoppedError, SessionClosedError, SessionStateError, UnknownSessionError
from server.logs import session_logger
from server.manager import PHASE_MESSAGES
from server.participant_text import COLLISION_MESSAGE
from server.persistence import is_transient
from server.runtime.input_path import InputMsg
from server.runtime.interface import Runtime
from server.schemas import (
    ANSWERS_BODY,
    CLIENT_MESSAGE,
    MAX_STEP_INDEX,
    MESSAGE_TYPES,
    AnswersBody,
    AnswersSubmitted,
    ClientMessage,
    InputMessage,
    NextMessage,
    ParticipantState,
    PingMessage,
    ReadyMessage,
    StepPublic,
    error_responses,
)
from tgld.errors import TgldError

logger = logging.getLogger(__name__)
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


REFUSAL_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>TGLD Lab: link not valid</title>
<link rel="stylesheet" href="/static/participant.css"></head>
<body><div class="panel-backdrop refused"><section class="panel" role="alert">
<h1>This link does not open a session</h1><p>{reason}</p>
<p>Please ask the researcher for your personal link.</p></section></div></body></html>
"""
"""What a browser shows for a link whose token no session has (status 404)."""
MAX_ANSWERS_BYTES = 65536
"""Larger answer bodies are refused (413) before they are read whole."""


MONITOR_ONLY_KEYS = ("p_j", "lateness_ms", "missed_deadlines", "last_input_unix_ms")
"""Snapshot fields for the researcher's monitor that the participant's page is not sent."""


def _state(rt: Runtime) -> dict[str, Any]:
    snap = rt.snapshot()
    for key in MONITOR_ONLY_KEYS:
        snap.pop(key, None)
    snap["sim_hz"] = rt.scenario.rates.sim_hz
    phase = snap["phase"]
    # A researcher's notice (a replaced link, a removed session) replaces the phase's own message; after a
    # collision the collision notice, on the break screen the text that names the drive that ended and the
    # next one (``server.participant_text``).
    notice = snap.pop("notice", None)
    break_text = snap.pop("break_message", None)
    snap["message"] = PHASE_MESSAGES[phase]
    if notice:
        snap["message"] = notice
    elif phase == "pull_over" and snap.get("collision"):
        snap["message"] = COLLISION_MESSAGE
    elif phase == "trial_end" and break_text:
        snap["message"] = break_text
    return snap


def _row_state(row, state) -> dict:
    """The state of a session that has no active runtime, from its row."""
    protocol, steps = study.session_protocol(row)
    phase = row.phase if row.phase in PHASE_MESSAGES else study.phase_for_step(steps, row.current_step)
    cur = steps[row.current_step] if row.current_step < len(steps) else None
    return {
        "phase": phase,
        "step_index": row.current_step,
        "n_steps": len(steps),
        "step_kind": cur.kind if cur is not None else "end",
        "drive_label": study.drive_label(steps, row.current_step),
        "n_trials": sum(1 for s in steps if s.kind == "trial"),
        "trial_index": study.trial_number(steps, row.current_step),
        "trial_id": None,
        "attempt": None,
        "t_s": None,
        "speed_mps": None,
        "viser_port": None,
        "connections": 0,
        "version": 0,
        "sim_hz": state.scenario.rates.sim_hz,
        "message": PHASE_MESSAGES.get(phase, ""),
    }


def _session(db, token: str, state):
    """The session row of ``token`` with its protocol snapshot; 404 when there is none."""
    try:
        row = crud.get_session_by_token(db=db, token=token)
    except UnknownSessionError as err:
        raise HTTPException(status_code=404, detail=str(err)) from None
    study.ensure_snapshot(db=db, row=row, protocol=state.study.protocol)
    return row


@router.get("/p/{token}", include_in_schema=False, response_model=None)
def participant_page(token: str, db: SessionDep, state: StateDep) -> FileResponse | HTMLResponse:
    """The participant page of this session; a 404 HTML refusal for a token no session has."""
    try:
        crud.get_session_by_token(db=db, token=token)
    except UnknownSessionError as err:
        return HTMLResponse(
            REFUSAL_PAGE.format(reason=html.escape(str(err))), status_code=404, headers={"Cache-Control": "no-store"}
        )
    from web_ui.viser_client import participant_html_path

    path = participant_html_path()
    if not path.is_file():
        raise HTTPException(status_code=503, detail="the participant page is not installed (web_ui/static)")
    return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-store"})


@router.get("/admin", include_in_schema=False)
def admin_page(_admin: AdminDep) -> FileResponse:
    """The admin page (``web_ui/static/admin.html``). Without the admin login the browser is sent to
    ``/login`` (``server.auth``); the page's own API calls then carry the session cookie and its CSRF token."""
    from web_ui.viser_client import STATIC_DIR

    path = STATIC_DIR / "admin.html"
    if not path.is_file():
        raise HTTPException(status_code=503, detail="the admin page is not installed (web_ui/static)")
    return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-store"})


@router.get("/api/p/{token}/state", response_model=ParticipantState)
def participant_state(token: str, db: SessionDep, manager: ManagerDep, state: StateDep) -> dict:
    """Where the session is; the live state when it is active."""
    rt = manager.get(token)
    if rt is not None:
        return _state(rt)
    return _row_state(_session(db, token, state), state)


@router.get("/api/p/{token}/step", response_model=StepPublic)
def participant_step(token: str, db: SessionDep, state: StateDep) -> dict:
    """The current step; for consent and questionnaire pages, the instrument to render (items, scale, types).

    The database holds the step pointer (the runtime writes it through before
    it announces a new phase), so a reload lands on the same page.
    """
    row = _session(db, token, state)
    return study.public_step(row, state.study)


@router.post(
    "/api/p/{token}/steps/{index}/answers",
    response_model=AnswersSubmitted,
    responses={
        422: {"description": "per-item messages: `{detail, errors: {item_id: message}}`"},
        **error_responses(409, 413, 503),
    },
    openapi_extra={
        "requestBody": {"required": True, "content": {"application/json": {"schema": AnswersBody.model_json_schema()}}}
    },
)
async def participant_answers(
    token: str,
    index: Annotated[int, Path(ge=0, le=MAX_STEP_INDEX)],
    request: Request,
    state: StateDep,
    manager: ManagerDep,
) -> JSONResponse:
    """Validate, score and store the answers of page ``index`` (``{"answers": {item_id: value}}``).

    A missing, out-of-range or malformed answer gets a 422 whose ``errors``
    map each item id to a message for the page; nothing is stored then. A
    repeat of an answered page with the same answers returns the same body.
    A body over ``MAX_ANSWERS_BYTES`` is refused (413) from its Content-Length,
    or once that many bytes have arrived, never read whole.
    """
    raw = await read_body_limited(request, MAX_ANSWERS_BYTES)
    try:
        body = ANSWERS_BODY.validate_json(raw or b"null")
    except ValidationError as err:
        return _invalid(_answer_errors(err))
    try:
        result = await asyncio.to_thread(_submit, state, token, index, body.answers)
    except AnswerValidationError as err:
        return _invalid(dict(err.errors))
    except study.UnknownStepError as err:
        raise HTTPException(status_code=404, detail=str(err)) from None
    except SessionStateError as err:
        raise HTTPException(status_code=409, detail=str(err)) from None
    except SQLAlchemyError as err:
        if not is_transient(err):
            raise
        raise db_unavailable(err) from None
    if not result.repeated:
        rt = await asyncio.to_thread(manager.get, token)  # waits for a load in progress
        if rt is not None:
            # In a worker thread: with process workers this waits for the worker's reply.
            try:
                await asyncio.to_thread(
                    partial(rt.advance_to, result.next_step, gamma=result.gamma, gamma_source=result.gamma_source)
                )
            except RuntimeStoppedError:
                pass  # retired meanwhile: the next load reads the answer's step from the database
    return JSONResponse(result.body)


async def read_body_limited(request: Request, limit_bytes: int) -> bytes:
    """The request's body, or a 413 as soon as it is known to exceed ``limit_bytes``: from its
    Content-Length before anything is read, else while it streams in (never more than the limit held)."""
    declared = request.headers.get("content-length")
    if declared is not None and (not declared.isdigit() or int(declared) > limit_bytes):
        raise HTTPException(status_code=413, detail=f"the body is over {limit_bytes} bytes")
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit_bytes:
            raise HTTPException(status_code=413, detail=f"the body is over {limit_bytes} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


def _answer_errors(err: ValidationError) -> dict[str, str]:
    """A body the schema refuses, as the page's per-item messages (``FORM_ERROR_KEY`` for the whole form)."""
    errors = err.errors(include_url=False, include_input=False)
    if any(e["type"] == "json_invalid" for e in errors):
        return {FORM_ERROR_KEY: "The answers could not be read; please try again."}
    items = {str(e["loc"][1]): "This answer is not a value this page accepts." for e in errors if len(e["loc"]) >= 3}
    if items:
        return items
    if any(e["loc"][:1] == ("answers",) and e["type"] == "too_long" for e in errors):
        return {FORM_ERROR_KEY: "These answers are too long to send."}
    return {FORM_ERROR_KEY: 'Send the answers as {"answers": {item_id: value}}.'}


def _submit(state, token: str, index: int, answers) -> study.Submitted:
    with state.sessions() as db:
        try:
            row = crud.get_session_by_token(db=db, token=token)
        except UnknownSessionError as err:
            raise HTTPException(status_code=404, detail=str(err)) from None
        study.ensure_snapshot(db=db, row=row, protocol=state.study.protocol)
        try:
            result = study.submit_answers(db=db, row=row, step_index=index, answers=answers, study=state.study)
            db.commit()
        except BaseException:
            db.rollback()
            raise
        return result


def _invalid(errors: dict[str, str]) -> JSONResponse:
    return JSONResponse(status_code=422, content={"detail": "Some answers need attention.", "errors": errors})


@router.post("/api/p/{token}/next", responses=error_responses(409))
async def participant_next(token: str, manager: ManagerDep) -> dict:
    """Continue from the end-of-trial screen; 409 when the session is not there."""
    try:
        rt = await asyncio.to_thread(manager.load, token)
    except UnknownSessionError as err:
        raise HTTPException(status_code=404, detail=str(err)) from None
    accepted = await asyncio.to_thread(rt.request_next)
    if not accepted:
        raise HTTPException(status_code=409, detail=f"nothing to continue: the session is {rt.phase}")
    return {**_state(rt), "accepted": True}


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
        await websocket.close(code=WS_CLOSE_RESTART, reason=_close_reason("the session restarts"))
    finally:
        pusher.cancel()
        SEATS.release(token, seat)
        # Called directly, not in a worker thread: a cancelled handler could not await it. It only
        # waits for the session lock, which a tick holds for about a millisecond.
        rt.disconnect()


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
            await websocket.close(code=WS_CLOSE_RESTART, reason=_close_reason("the session restarts"))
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
