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
import json
import logging
from functools import partial
from typing import Any

from fastapi import APIRouter, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from pydantic import ValidationError

from questionnaires import FORM_ERROR_KEY, AnswerValidationError
from server import crud, study
from server.api.takeover import CONNECTION_ID_PARAM, SEATS, Seat, connection_id_from, hand_over
from server.deps import AdminDep, ManagerDep, SessionDep, StateDep
from server.errors import RuntimeStoppedError, SessionStateError, UnknownSessionError
from server.logs import session_logger
from server.manager import PHASE_MESSAGES
from server.participant_text import COLLISION_MESSAGE
from server.runtime.input_path import InputMsg
from server.runtime.interface import Runtime
from server.schemas import (
    CLIENT_MESSAGE,
    MESSAGE_TYPES,
    AnswersSubmitted,
    ClientMessage,
    InputMessage,
    NextMessage,
    ParticipantState,
    PingMessage,
    ReadyMessage,
    StepPublic,
)
from tgld.errors import TgldError

logger = logging.getLogger(__name__)
router = APIRouter(tags=["participant"])

WS_CLOSE_UNKNOWN_TOKEN = 4404
"""Close code of a websocket whose token no session has."""
WS_CLOSE_CANNOT_START = 1011
"""Close code when the session's trial cannot start (a server-side configuration problem)."""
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
"""Larger answer bodies are refused unread."""


def _state(rt: Runtime) -> dict[str, Any]:
    snap = rt.snapshot()
    snap["sim_hz"] = rt.scenario.rates.sim_hz
    phase = snap["phase"]
    # The phase's message; after a collision the collision notice, on the break screen the text that
    # names the drive that ended and the next one (``server.participant_text``).
    break_text = snap.pop("break_message", None)
    snap["message"] = PHASE_MESSAGES[phase]
    if phase == "pull_over" and snap.get("collision"):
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
    """The admin page (``web_ui/static/admin.html``). It needs the admin's HTTP Basic login: the browser
    asks for it here and then sends it with the page's own API calls."""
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
        409: {"description": "not the current page, or already answered differently"},
    },
)
async def participant_answers(
    token: str, index: int, request: Request, state: StateDep, manager: ManagerDep
) -> JSONResponse:
    """Validate, score and store the answers of page ``index`` (``{"answers": {item_id: value}}``).

    A missing, out-of-range or malformed answer gets a 422 whose ``errors``
    map each item id to a message for the page; nothing is stored then. A
    repeat of an answered page with the same answers returns the same body.
    """
    raw = await request.body()
    if len(raw) > MAX_ANSWERS_BYTES:
        return _invalid({FORM_ERROR_KEY: "These answers are too long to send."})
    try:
        body = json.loads(raw or b"null")
    except (json.JSONDecodeError, UnicodeDecodeError):
        return _invalid({FORM_ERROR_KEY: "The answers could not be read; please try again."})
    answers = body.get("answers") if isinstance(body, dict) else None
    if not isinstance(body, dict) or "answers" not in body:
        return _invalid({FORM_ERROR_KEY: 'Send the answers as {"answers": {item_id: value}}.'})
    try:
        result = await asyncio.to_thread(_submit, state, token, index, answers)
    except AnswerValidationError as err:
        return _invalid(dict(err.errors))
    except study.UnknownStepError as err:
        raise HTTPException(status_code=404, detail=str(err)) from None
    except SessionStateError as err:
        raise HTTPException(status_code=409, detail=str(err)) from None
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


@router.post("/api/p/{token}/next")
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
    seat = Seat(connection_id_from(websocket.query_params.get(CONNECTION_ID_PARAM)), websocket)
    await websocket.accept()
    try:
        rt = await asyncio.to_thread(manager.load, token)
    except UnknownSessionError as err:
        await websocket.close(code=WS_CLOSE_UNKNOWN_TOKEN, reason=_close_reason(str(err)))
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
            text = await seat.receive()
            if text is None or seat.superseded:
                break  # taken over: this tab's keys and heartbeats no longer count
            try:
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
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return None
    return data.get("type") if isinstance(data, dict) else None


async def _push_state(websocket: WebSocket, rt: Runtime) -> None:
    last_version = -1
    last_push = 0.0
    loop = asyncio.get_running_loop()
    while True:
        now = loop.time()
        version = rt.version
        if version != last_version or now - last_push >= STATE_PUSH_INTERVAL_S:
            try:
                await websocket.send_json({"type": "state", **_state(rt)})
            except (WebSocketDisconnect, RuntimeError):
                return  # closed under us; the receive side ends the connection
            last_version, last_push = version, now
        await asyncio.sleep(0.05)
