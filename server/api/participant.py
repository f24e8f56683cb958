"""Participant routes: the page, its state, the continue action and the input websocket.

A participant reaches only their own session: every route takes the link's
token, and a token no session has gets a 404 JSON refusal (the websocket is
accepted, then closed with code 4404 and the reason, because a browser cannot
read the body of a refused handshake).
"""

from __future__ import annotations

import asyncio
import json
import logging

from fastapi import APIRouter, HTTPException, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse
from pydantic import ValidationError

from server import crud
from server.deps import ManagerDep, SessionDep, StateDep
from server.errors import UnknownSessionError
from server.manager import PHASE_MESSAGES
from server.runtime import InputMsg, SessionRuntime
from server.schemas import InputMessage, ParticipantState
from tgld.errors import TgldError

logger = logging.getLogger(__name__)
router = APIRouter(tags=["participant"])

WS_CLOSE_UNKNOWN_TOKEN = 4404
"""Close code of a websocket whose token no session has."""
WS_CLOSE_CANNOT_START = 1011
"""Close code when the session's trial cannot start (a server-side configuration problem)."""
STATE_PUSH_INTERVAL_S = 0.2
"""How often the websocket pushes the state (speed for the page's HUD) [s]."""
MAX_MESSAGE_CHARS = 4096
"""Longer messages are refused unread."""


def _state(rt: SessionRuntime) -> dict:
    snap = rt.snapshot()
    snap["sim_hz"] = rt.scenario.rates.sim_hz
    snap["message"] = PHASE_MESSAGES[snap["phase"]]
    return snap


@router.get("/p/{token}", include_in_schema=False)
def participant_page(token: str, db: SessionDep, state: StateDep) -> FileResponse:
    """The participant page of this session."""
    try:
        crud.get_session_by_token(db=db, token=token)
    except UnknownSessionError as err:
        raise HTTPException(status_code=404, detail=str(err)) from None
    from web_ui.viser_client import participant_html_path

    path = participant_html_path()
    if not path.is_file():
        raise HTTPException(status_code=503, detail="the participant page is not installed (web_ui/static)")
    return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-store"})


@router.get("/admin", include_in_schema=False)
def admin_page() -> FileResponse:
    """The admin page (``web_ui/static/admin.html``) once it is built; the API is at ``/docs`` meanwhile."""
    from web_ui.viser_client import STATIC_DIR

    path = STATIC_DIR / "admin.html"
    if not path.is_file():
        raise HTTPException(status_code=404, detail="the admin page is not built yet; use the API at /docs")
    return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-store"})


@router.get("/api/p/{token}/state", response_model=ParticipantState)
def participant_state(token: str, db: SessionDep, manager: ManagerDep, state: StateDep) -> dict:
    """Where the session is; the live state when it is active."""
    rt = manager.get(token)
    if rt is not None:
        return _state(rt)
    try:
        row = crud.get_session_by_token(db=db, token=token)
    except UnknownSessionError as err:
        raise HTTPException(status_code=404, detail=str(err)) from None
    order = list(row.condition_order)
    return {
        "phase": row.phase, "step_index": row.current_step, "n_trials": len(order), "trial_index": None,
        "trial_id": None, "condition": order[row.current_step] if row.current_step < len(order) else None,
        "t_s": None, "speed_mps": None, "viser_port": None, "connections": 0, "version": 0,
        "sim_hz": state.scenario.rates.sim_hz, "message": PHASE_MESSAGES.get(row.phase, ""),
    }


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


def parse_input(text: str) -> InputMsg:
    """Validate an input message; ``ValidationError`` or ``ValueError`` when malformed."""
    m = InputMessage.model_validate_json(text)
    return InputMsg(
        held=frozenset(m.held), throttle=m.throttle, brake=m.brake, client_ts_ms=m.client_ts_ms, seq=m.seq, raw=text
    )


@router.websocket("/ws/p/{token}")
async def participant_ws(websocket: WebSocket, token: str, manager: ManagerDep) -> None:
    """Inputs in (``input``, ``next``, ``ping``), out ``state`` (on every change and at 5 Hz), ``pong``, ``error``."""
    await websocket.accept()
    try:
        rt = await asyncio.to_thread(manager.load, token)
    except UnknownSessionError as err:
        await websocket.close(code=WS_CLOSE_UNKNOWN_TOKEN, reason=_close_reason(str(err)))
        return
    try:
        await asyncio.to_thread(rt.connect)
    except TgldError as err:
        logger.error("session %d cannot start its trial: %s", rt.session_id, err)
        await websocket.close(code=WS_CLOSE_CANNOT_START, reason=_close_reason(f"cannot start the drive: {err}"))
        return
    pusher = asyncio.create_task(_push_state(websocket, rt))
    try:
        while True:
            text = await websocket.receive_text()
            if len(text) > MAX_MESSAGE_CHARS:
                await websocket.send_json({"type": "error", "message": "message too long"})
                continue
            kind = _kind(text)
            if kind == "input":
                try:
                    rt.submit_input(parse_input(text))
                except (ValidationError, ValueError) as err:
                    await websocket.send_json({"type": "error", "message": f"bad input message: {err}"})
            elif kind == "next":
                accepted = await asyncio.to_thread(rt.request_next)
                if not accepted:
                    await websocket.send_json({"type": "error", "message": f"nothing to continue ({rt.phase})"})
            elif kind == "ping":
                # Answered after every earlier message is handled: a client can use it as a barrier or for RTT.
                await websocket.send_json({"type": "pong", "data": json.loads(text).get("data")})
            else:
                await websocket.send_json({"type": "error", "message": f"unknown message type {kind!r}"})
    except WebSocketDisconnect:
        pass  # the normal end of a connection; the runtime hears of it below
    finally:
        pusher.cancel()
        # Called directly, not in a worker thread: a cancelled handler could not await it. It only
        # waits for the session lock, which a tick holds for about a millisecond.
        rt.disconnect()


def _close_reason(text: str) -> str:
    """A close reason within the protocol's 123 bytes."""
    raw = text.encode()
    return text if len(raw) <= 123 else raw[:120].decode(errors="ignore") + "..."


def _kind(text: str) -> str | None:
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return None
    return data.get("type") if isinstance(data, dict) else None


async def _push_state(websocket: WebSocket, rt: SessionRuntime) -> None:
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
