"""Participant routes: the page, its state and current step, answers, the continue action; the websocket is
``server.api.participant_ws`` (included in this router).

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
from functools import partial
from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from pydantic import ValidationError
from sqlalchemy.exc import SQLAlchemyError

from questionnaires import FORM_ERROR_KEY, AnswerValidationError
from server import crud, study
from server.answers import Submitted, UnknownStepError, submit_answers
from server.api import participant_ws
from server.api.participant_state import _row_state, _state
from server.api.participant_ws import WS_CLOSE_TOO_BIG, WS_MAX_FRAME_BYTES, RefusedMessage, parse_message
from server.deps import AdminDep, ManagerDep, SessionDep, StateDep, db_unavailable
from server.errors import RuntimeStoppedError, SessionStateError, UnknownSessionError
from server.persistence import is_transient
from server.schemas import (
    ANSWERS_BODY,
    MAX_STEP_INDEX,
    AnswersBody,
    AnswersSubmitted,
    ParticipantState,
    StepPublic,
    error_responses,
)

__all__ = ["MAX_ANSWERS_BYTES", "WS_CLOSE_TOO_BIG", "WS_MAX_FRAME_BYTES", "RefusedMessage", "parse_message", "router"]
"""Names the websocket's module defines, here too: their import path from before the split."""

router = APIRouter(tags=["participant"], responses=error_responses(404))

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
    except UnknownStepError as err:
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


def _submit(state, token: str, index: int, answers) -> Submitted:
    with state.sessions() as db:
        try:
            row = crud.get_session_by_token(db=db, token=token)
        except UnknownSessionError as err:
            raise HTTPException(status_code=404, detail=str(err)) from None
        study.ensure_snapshot(db=db, row=row, protocol=state.study.protocol)
        try:
            result = submit_answers(db=db, row=row, step_index=index, answers=answers, study=state.study)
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


router.include_router(participant_ws.router)  # after the HTTP routes, as when it was defined here
