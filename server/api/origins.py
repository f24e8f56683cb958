"""Which browser origins may open this server's websockets (the participant's drive and the view proxy)."""

from __future__ import annotations

from fastapi import WebSocket

from server.settings import Settings


def origin_allowed(origin: str | None, websocket: WebSocket, settings: Settings) -> bool:
    """Whether a websocket from ``origin`` may connect: this server's own origin (the Host it was reached
    at, or ``base_url``) or one of ``settings.allowed_origins``. ``null`` (a sandboxed or file page) is
    refused. No Origin at all is a client that is not a browser (a script, the bench), which a foreign
    page cannot make a browser be: allowed, as the token still decides what it reaches."""
    if origin is None:
        return True
    origin = origin.strip().rstrip("/").lower()
    if origin == "null" or not origin:
        return False
    host = websocket.headers.get("host", "").lower()
    scheme = "https" if websocket.url.scheme == "wss" else "http"
    own = {f"{scheme}://{host}", settings.base_url.rstrip("/").lower()}
    extra = {o.strip().rstrip("/").lower() for o in settings.allowed_origins}
    return origin in own | extra
