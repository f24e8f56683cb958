"""Where viser's bundled browser client lives, so our app can serve it same-origin.

Driving keys must be caught on a page of our own origin before viser's
camera controls see them (``web_ui/static/participant.js`` swallows them), so the server mounts this directory at
``/viser-client/`` and the participant page embeds it in iframes, one per
view role: ``/viser-client/?websocket=ws://HOST/view/TOKEN/ROLE/ws``. That
websocket is the app's own token-checked proxy (``server.api.view_proxy``);
the viser port itself listens on 127.0.0.1 only. The client reads the
``websocket`` search parameter (``client/src/SearchParamsUtils.ts``,
``searchParamKey``); without it, it would connect to the page's own origin.
"""

from __future__ import annotations

import logging
from pathlib import Path
from urllib.parse import quote

import viser

logger = logging.getLogger(__name__)

VISER_CLIENT_MOUNT = "/viser-client"
"""URL prefix under which the server mounts the client build."""
WEBSOCKET_PARAM = "websocket"
"""Search parameter the viser client takes its websocket URL from."""
STATIC_DIR = Path(__file__).resolve().parent / "static"
"""Our own static files (participant page), mounted at ``/static``."""


def viser_client_dir() -> Path:
    """Directory of the installed viser package's offline client build (contains ``index.html``).

    Raises FileNotFoundError if the installed viser has no built client.
    """
    build = Path(viser.__file__).resolve().parent / "client" / "build"
    if not (build / "index.html").is_file():
        raise FileNotFoundError(f"viser {viser.__version__} has no client build at {build}")
    return build


def viser_client_url(websocket_url: str) -> str:
    """Same-origin iframe URL of the viser client connecting to ``websocket_url`` (a proxy route of the app)."""
    return f"{VISER_CLIENT_MOUNT}/?{WEBSOCKET_PARAM}={quote(websocket_url, safe='')}"


def participant_html_path() -> Path:
    """The participant page, served at ``GET /p/{token}``."""
    return STATIC_DIR / "participant.html"
