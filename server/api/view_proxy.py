"""The same-origin proxy of the viser views: the only way a browser reaches a session's view (issue 15.2).

Every session view (``web_ui.view.SessionView``) listens on 127.0.0.1 only,
in whatever process runs the session. A browser reaches it through this app:

- ``/view/{token}/{role}/ws`` for the participant's own views (``main`` and
  the mirrors ``rear``/``left``/``right``), with the session's token;
- ``/admin/view/{token}/ws`` for a researcher watching (role ``spectator``),
  with the admin's credentials;
- ``/admin/replay/{trial_id}/ws`` for a researcher's replay of a stored trial
  (``server.replay``; role ``spectator``), with the admin's credentials.

The proxy checks the token (or the admin) before it opens anything, looks
up the live session's view port (``Runtime.snapshot()["viser_port"]``, never
loading a session: a made-up token touches no worker), and then opens one
upstream websocket to ``ws://127.0.0.1:PORT/tgld-view/{role}``. The view
reads the role from that path; only ``main`` clients count toward starting
or resuming a drive. Frames are relayed unchanged in both directions.

Refusals are made after the handshake (a browser cannot read the body of a
refused one): close code 4404 (no live view for the token), 4400 (no such
role), 4401 (not an admin), 4403 (a foreign Origin), 1011 (the view did not
answer).
"""

from __future__ import annotations

import asyncio
import logging

import websockets
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from websockets.asyncio.client import ClientConnection
from websockets.typing import Subprotocol

from server.api.origins import origin_allowed
from server.auth import AuthRefusal, RequestFacts
from server.deps import AppState, ManagerDep, StateDep
from server.runtime.interface import Runtime

logger = logging.getLogger(__name__)
router = APIRouter(tags=["view"])

# The role names and the upstream path are the view's (web_ui.view); repeated here so the shell
# does not import the view's viser stack just to route. tests/web_ui/test_view.py checks they agree.
MAIN_ROLE = "main"
PARTICIPANT_ROLES = ("main", "rear", "left", "right")
SPECTATOR_ROLE = "spectator"
ROLE_PATH_PREFIX = "/tgld-view/"
VIEW_HOST = "127.0.0.1"

WS_CLOSE_BAD_ROLE = 4400
WS_CLOSE_NOT_ADMIN = 4401
WS_CLOSE_BAD_ORIGIN = 4403
WS_CLOSE_NO_VIEW = 4404
WS_CLOSE_UPSTREAM = 1011
UPSTREAM_OPEN_TIMEOUT_S = 5.0
"""Longest wait for the view's own handshake [s]."""
MAX_CLIENT_FRAME_BYTES = 1 << 20
"""A viser client sends camera and GUI messages of a few hundred bytes; a larger frame closes the proxy."""


def participant_view_path(token: str, role: str) -> str:
    """The proxy path of a participant's view of ``role``."""
    return f"/view/{token}/{role}/ws"


def spectator_view_path(token: str) -> str:
    """The proxy path of a researcher's view of the session."""
    return f"/admin/view/{token}/ws"


def _admin_ok(state: AppState, websocket: WebSocket) -> bool:
    """Whether the handshake carries the admin's login (``server.auth``: the session cookie, which the browser
    sends same-origin with its Fetch-Metadata headers, or a bearer API token), as every admin route checks it."""
    headers = dict(websocket.headers)  # lower-cased keys
    if headers.get("origin") is not None:
        # A browser always sends Origin on a websocket, and the caller has checked it is this site's
        # (``origin_allowed``); Chromium sends no Fetch-Metadata headers on the handshake, so this is what
        # stands for ``Sec-Fetch-Site: same-origin`` (a websocket cannot carry our CSRF header).
        headers.setdefault("sec-fetch-site", "same-origin")
    facts = RequestFacts(
        method="GET",
        headers=headers,
        cookies=websocket.cookies,
        client=websocket.client.host if websocket.client is not None else "unknown",
        scheme="https" if websocket.url.scheme == "wss" else "http",
        base_url=state.settings.base_url,
    )
    try:
        with state.sessions() as db:
            state.auth.identify(db, facts)
    except AuthRefusal:
        return False
    return True


async def _refuse(websocket: WebSocket, code: int, reason: str) -> None:
    # Accept with the protocol the client offered (viser's), or a browser fails the handshake ("no
    # Sec-WebSocket-Protocol in the response") and sees 1006 instead of the refusal's code.
    offered = websocket.scope.get("subprotocols") or []
    await websocket.accept(subprotocol=offered[0] if offered else None)
    await websocket.close(code=code, reason=reason)


async def _origin_allowed(websocket: WebSocket, state: AppState) -> bool:
    """The handshake's Origin is ours; else the socket is refused (closed) and this is False."""
    if origin_allowed(websocket.headers.get("origin"), websocket, state.settings):
        return True
    await _refuse(websocket, WS_CLOSE_BAD_ORIGIN, "foreign origin")
    return False


async def _admin_allowed(websocket: WebSocket, state: AppState) -> bool:
    """Our Origin and the admin's credentials; else the socket is refused (closed) and this is False."""
    if not await _origin_allowed(websocket, state):
        return False
    if await asyncio.to_thread(_admin_ok, state, websocket):
        return True
    await _refuse(websocket, WS_CLOSE_NOT_ADMIN, "admin credentials required")
    return False


@router.websocket("/view/{token}/{role}/ws")
async def participant_view(websocket: WebSocket, token: str, role: str, manager: ManagerDep, state: StateDep) -> None:
    """The participant's view of ``role`` (``main``, ``rear``, ``left``, ``right``), with the session's token."""
    if not await _origin_allowed(websocket, state):
        return
    if role not in PARTICIPANT_ROLES:
        await _refuse(websocket, WS_CLOSE_BAD_ROLE, f"no view role {role[:32]!r}")
        return
    await _proxy(websocket, await asyncio.to_thread(manager.get, token), role)


@router.websocket("/admin/view/{token}/ws")
async def spectator_view(websocket: WebSocket, token: str, manager: ManagerDep, state: StateDep) -> None:
    """A researcher's view of a live session, with the admin's credentials; it never counts for the drive."""
    if not await _admin_allowed(websocket, state):
        return
    await _proxy(websocket, await asyncio.to_thread(manager.get, token), SPECTATOR_ROLE)


@router.websocket("/admin/replay/{trial_id}/ws")
async def replay_view(websocket: WebSocket, trial_id: str, state: StateDep) -> None:
    """A researcher's view of an open replay of ``trial_id`` (``server.replay``), with the admin's credentials."""
    if not await _admin_allowed(websocket, state):
        return
    port = state.replays.port_of(trial_id)
    if port is None:
        await _refuse(websocket, WS_CLOSE_NO_VIEW, "no open replay of this trial")
        return
    await relay_to_view(websocket, port, SPECTATOR_ROLE)


async def _proxy(websocket: WebSocket, rt: Runtime | None, role: str) -> None:
    """Relay ``websocket`` to the live view of ``rt`` as a client of ``role``; refuse when there is none."""
    port = rt.snapshot().get("viser_port") if rt is not None else None
    if not isinstance(port, int):
        # An unknown token and a session without a live view look the same: nothing to watch.
        await _refuse(websocket, WS_CLOSE_NO_VIEW, "no live view for this link")
        return
    await relay_to_view(websocket, port, role)


async def relay_to_view(websocket: WebSocket, port: int, role: str) -> None:
    """Relay a not yet accepted ``websocket`` to the loopback view on ``port`` as a client of ``role``.

    The caller has checked the right to see that view (a replay route can reuse this for its own views).
    """
    offered = [Subprotocol(p) for p in websocket.scope.get("subprotocols", [])]
    try:
        upstream = await websockets.connect(
            f"ws://{VIEW_HOST}:{port}{ROLE_PATH_PREFIX}{role}",
            subprotocols=offered or None,
            open_timeout=UPSTREAM_OPEN_TIMEOUT_S,
            max_size=None,  # scene messages (the road's meshes) are large; they come from our own view
            max_queue=None,
            compression=None,  # loopback: deflate would only cost CPU
        )
    except (OSError, TimeoutError, websockets.exceptions.WebSocketException) as err:
        logger.warning("view on port %d did not answer the proxy (%s)", port, err)
        await _refuse(websocket, WS_CLOSE_UPSTREAM, "the view is not available")
        return
    try:
        await websocket.accept(subprotocol=upstream.subprotocol)
        down = asyncio.create_task(_to_browser(upstream, websocket))
        up = asyncio.create_task(_to_view(websocket, upstream))
        done, pending = await asyncio.wait((down, up), return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()
        await asyncio.gather(*pending, return_exceptions=True)
        for task in done:
            if (exc := task.exception()) is not None and not isinstance(exc, _EXPECTED_CLOSE):
                logger.warning("view proxy (%s, port %d) ended: %r", role, port, exc)
    finally:
        await upstream.close()
        try:
            await websocket.close()
        except (RuntimeError, WebSocketDisconnect):
            pass  # already closed by the browser


_EXPECTED_CLOSE = (WebSocketDisconnect, websockets.exceptions.ConnectionClosed)


async def _to_browser(upstream: ClientConnection, websocket: WebSocket) -> None:
    async for frame in upstream:
        if isinstance(frame, bytes):
            await websocket.send_bytes(frame)
        else:
            await websocket.send_text(frame)


async def _to_view(websocket: WebSocket, upstream: ClientConnection) -> None:
    while True:
        msg = await websocket.receive()
        if msg["type"] == "websocket.disconnect":
            return
        data = msg.get("bytes")
        if data is None:
            data = msg.get("text")
        if data is None:
            continue
        if len(data) > MAX_CLIENT_FRAME_BYTES:
            logger.warning("view proxy: a %d-byte frame from the browser; closing", len(data))
            return
        await upstream.send(data)
