"""Security headers on every HTTP response: a Content-Security-Policy, X-Frame-Options and friends.

A plain ASGI middleware (not ``BaseHTTPMiddleware``): it only adds headers to
``http.response.start``, so streaming exports and websockets pass untouched.

Two policies:

- ``APP_CSP`` for our own pages and the API: scripts and styles from this
  origin only (our pages have no inline script), frames from this origin (the
  participant page's viser iframe is served by us at ``/viser-client/``),
  websockets to any host port (the viser views listen on ports of their own).
- ``VISER_CSP`` for the bundled viser client under ``VISER_PREFIXES``: its
  build has an inline bootstrap script, WebAssembly and blob workers, so it
  needs ``'unsafe-inline'``, ``'wasm-unsafe-eval'`` and ``blob:``. We chose to
  loosen only that prefix rather than the whole site.

FastAPI's API docs (``DOCS_PATHS``) get ``DOCS_CSP``: they load from a CDN.
All forbid being framed by another site (``frame-ancestors 'self'``, and
``X-Frame-Options: SAMEORIGIN`` for browsers without CSP level 2).
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

APP_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
    "font-src 'self' data:; connect-src 'self' ws: wss:; frame-src 'self'; worker-src 'self' blob:; "
    "object-src 'none'; base-uri 'self'; form-action 'self'; frame-ancestors 'self'"
)
VISER_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob:; "
    "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
    "connect-src 'self' ws: wss: data: blob:; worker-src 'self' blob:; object-src 'none'; base-uri 'self'; "
    "frame-ancestors 'self'"
)
DOCS_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
    "style-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; img-src 'self' data: https://fastapi.tiangolo.com; "
    "connect-src 'self'; object-src 'none'; base-uri 'self'; frame-ancestors 'self'"
)
"""FastAPI's own /docs and /redoc pages load Swagger UI and ReDoc from jsDelivr with an inline bootstrap."""
DOCS_PATHS = ("/docs", "/redoc")
VISER_PREFIXES = ("/viser-client", "/view/")
"""Paths that serve the viser client (``web_ui.viser_client.VISER_CLIENT_MOUNT``, and a same-origin view proxy)."""
COMMON_HEADERS = (
    (b"x-frame-options", b"SAMEORIGIN"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"same-origin"),
)

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


def csp_for(path: str) -> str:
    """The Content-Security-Policy of a response to ``path``."""
    if path.startswith(VISER_PREFIXES):
        return VISER_CSP
    if path in DOCS_PATHS or path.startswith("/docs/"):
        return DOCS_CSP
    return APP_CSP


class SecurityHeadersMiddleware:
    """Adds ``csp_for(path)`` and ``COMMON_HEADERS`` to every HTTP response that has not set them itself."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        csp = csp_for(scope.get("path", "")).encode()

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {k.lower() for k, _ in headers}
                for k, v in ((b"content-security-policy", csp), *COMMON_HEADERS):
                    if k not in present:
                        headers.append((k, v))
                message["headers"] = headers
            await send(message)

        await self.app(scope, receive, send_with_headers)
