"""The views behind the token (issue 15.2): the app's same-origin proxy, on real uvicorn with real viser views.

The session's view listens on 127.0.0.1 only; a browser reaches it through
``/view/{token}/{role}/ws`` (the participant) or ``/admin/view/{token}/ws``
(an admin). A made-up token, an unknown role, a foreign Origin and a
spectator without credentials are refused before anything reaches the view.
"""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
import viser
import websockets
from websockets.typing import Subprotocol

from server.benches._server_clients import viser_camera_message
from server.settings import Settings
from tests.e2e.conftest import admin_api_token
from tests.server.conftest import ADMIN_PASSWORD

CONSENT = {"agree": True}
DEMOGRAPHICS = {"age_years": 34, "gender": "female", "years_licensed": "12.5", "annual_mileage_km": 15000}
DBQ = {"horn_annoyance": 1, "anger_chase": 2, "anger_hostility": 1}
VISER_SUBPROTOCOL = Subprotocol(f"viser-v{viser.__version__}")
WAIT_S = 20.0


@dataclass
class Live:
    base: str
    ws_base: str
    app: object


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def live(db_url: str, protocol_path: Path) -> Iterator[Live]:
    """The real app under uvicorn on 127.0.0.1 with viser views (session threads in this process)."""
    import uvicorn

    from server.app import create_app

    settings = Settings(
        _env_file=None,
        database_url=db_url,
        admin_password=ADMIN_PASSWORD,
        enable_view=True,
        viser_port_base=_free_port(),
        protocol_path=protocol_path,
        trust_model="constant",
        session_workers="thread",
    )
    app = create_app(settings)
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + WAIT_S
    while not server.started and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert server.started, "uvicorn did not start"
    try:
        yield Live(f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}", app)
    finally:
        server.should_exit = True
        thread.join(30.0)
        sock.close()


def _bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _session_at_its_drive(live: Live) -> str:
    r = httpx.post(
        f"{live.base}/api/admin/sessions",
        json={"participant_code": "V1"},
        headers=_bearer(admin_api_token(live.base, ADMIN_PASSWORD)),
    )
    assert r.status_code in (200, 201), r.text
    token = r.json()["token"]
    for i, answers in enumerate((CONSENT, DEMOGRAPHICS, DBQ)):
        r = httpx.post(f"{live.base}/api/p/{token}/steps/{i}/answers", json={"answers": answers})
        assert r.status_code == 200, r.text
    return token


async def _until(predicate, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


async def _refused(url: str, **kwargs) -> tuple[int, int]:
    """(close code, frames received) of a proxy connection that the app should refuse."""
    frames = 0
    async with websockets.connect(url, subprotocols=[VISER_SUBPROTOCOL], open_timeout=10, **kwargs) as ws:
        try:
            async for _ in ws:
                frames += 1
        except websockets.exceptions.ConnectionClosed:
            pass
        assert ws.close_code is not None
        return ws.close_code, frames


def _non_loopback_address() -> str:
    """An IPv4 address of this machine that is not loopback (no packet is sent)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))
        except OSError:
            pytest.skip("this machine has no non-loopback IPv4 route")
        addr = s.getsockname()[0]
    if addr.startswith("127."):
        pytest.skip("this machine has no non-loopback IPv4 address")
    return addr


def test_views_are_reached_only_through_the_token_checked_proxy(live: Live) -> None:
    token = _session_at_its_drive(live)
    manager = live.app.state.tgld.manager

    async def scenario() -> None:
        async with websockets.connect(f"{live.ws_base}/ws/p/{token}") as page:
            state = json.loads(await page.recv())
            await _until(lambda: manager.get(token).view is not None, "the session's view")
            rt = manager.get(token)
            port = rt.view.port
            state = rt.snapshot()
            assert state["viser_port"] == port and state["phase"] == "ready"

            # The view is not bound on any other address: an outsider with the port gets nothing.
            with pytest.raises(OSError):
                socket.create_connection((_non_loopback_address(), port), timeout=2).close()

            # Refusals, each before anything reaches the view.
            assert await _refused(f"{live.ws_base}/view/not-a-token/main/ws") == (4404, 0)
            assert await _refused(f"{live.ws_base}/view/{token}/driver/ws") == (4400, 0)
            assert await _refused(f"{live.ws_base}/admin/view/{token}/ws") == (4401, 0)
            assert await _refused(
                f"{live.ws_base}/admin/view/{token}/ws", additional_headers=_bearer("tgld_not-a-real-token")
            ) == (4401, 0)
            # HTTP Basic is no login any more, even with the right password.
            basic = base64.b64encode(f"admin:{ADMIN_PASSWORD}".encode()).decode()
            assert await _refused(
                f"{live.ws_base}/admin/view/{token}/ws", additional_headers={"Authorization": f"Basic {basic}"}
            ) == (4401, 0)
            assert await _refused(
                f"{live.ws_base}/view/{token}/main/ws", additional_headers={"Origin": "http://evil.example"}
            ) == (4403, 0)
            assert await _refused(f"{live.ws_base}/admin/replay/t1/ws") == (4401, 0)
            admin = _bearer(admin_api_token(live.base, ADMIN_PASSWORD))
            assert await _refused(f"{live.ws_base}/admin/replay/no-such-trial/ws", additional_headers=admin) == (
                4404,
                0,
            )
            assert rt.view.client_count() == 0

            # A spectator with the admin's right watches; it does not count toward the start.
            async with websockets.connect(
                f"{live.ws_base}/admin/view/{token}/ws",
                subprotocols=[VISER_SUBPROTOCOL],
                additional_headers={**admin, "Origin": live.base},
                max_size=None,
            ) as spectator:
                assert spectator.subprotocol == VISER_SUBPROTOCOL
                await spectator.send(viser_camera_message())
                await _until(lambda: rt.view.role_count("spectator") == 1, "the spectator to connect")
                await page.send(json.dumps({"type": "ready"}))
                async with websockets.connect(
                    f"{live.ws_base}/view/{token}/rear/ws", subprotocols=[VISER_SUBPROTOCOL], max_size=None
                ) as mirror:
                    await mirror.send(viser_camera_message())
                    await _until(lambda: rt.view.role_count("rear") == 1, "the mirror to connect")
                    await asyncio.sleep(0.3)  # the idle loop looks at 20 Hz
                    assert rt.phase == "ready", "a spectator and a mirror do not start the drive"
                    assert rt.view.main_client_count() == 0

                    # The participant's main view, through the proxy, with the token: the drive starts.
                    async with websockets.connect(
                        f"{live.ws_base}/view/{token}/main/ws",
                        subprotocols=[VISER_SUBPROTOCOL],
                        additional_headers={"Origin": live.base},
                        max_size=None,
                    ) as main:
                        await main.send(viser_camera_message())
                        got = await asyncio.wait_for(main.recv(), 10)
                        assert isinstance(got, bytes) and got, "viser's scene reaches the browser"
                        await _until(lambda: rt.view.main_client_count() == 1, "the main view to connect")
                        await page.send(json.dumps({"type": "ready"}))
                        await _until(lambda: rt.phase == "driving", "the drive to start")
            await _until(lambda: rt.view.client_count() == 0, "the proxied clients to leave the view")

    asyncio.run(scenario())


def test_a_browsers_admin_cookie_opens_the_spectator_routes_and_refusals_keep_the_viser_protocol(settings) -> None:
    """A browser's websocket carries the login cookie and an Origin, but neither our CSRF header nor (in
    Chromium) Fetch-Metadata: the checked Origin stands for them. A refusal is accepted with the offered
    protocol, so the browser sees its close code (4401, 4404), not a failed handshake (1006)."""
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.clock import FakeClock

    app = create_app(
        settings.model_copy(update={"session_workers": "thread"}), clock_factory=FakeClock, autostart_runtimes=False
    )
    with TestClient(app) as client:
        replay = "/admin/replay/no-such-trial/ws"
        with client.websocket_connect(replay, subprotocols=[VISER_SUBPROTOCOL]) as ws:
            assert ws.accepted_subprotocol == VISER_SUBPROTOCOL
            assert ws.receive()["code"] == 4401  # no login
        r = client.post("/api/auth/login", json={"username": "admin", "password": ADMIN_PASSWORD})
        assert r.status_code == 200, r.text
        browser = {"origin": "http://testserver"}
        with client.websocket_connect(replay, subprotocols=[VISER_SUBPROTOCOL], headers=browser) as ws:
            assert ws.receive() == {"type": "websocket.close", "code": 4404, "reason": "no open replay of this trial"}
        # The cookie without any Origin is not a browser's page: refused like a GET without the CSRF token.
        with client.websocket_connect(replay, subprotocols=[VISER_SUBPROTOCOL]) as ws:
            assert ws.receive()["code"] == 4401
        with client.websocket_connect(replay, headers={"origin": "http://evil.example"}) as ws:
            assert ws.receive()["code"] == 4403
