"""Fixtures of the browser tests: Debian Chromium through Playwright, and a live server.

The browser is the system's Chromium (``/usr/bin/chromium``), never a
downloaded build. The live server is the real app (``server.app.create_app``)
under uvicorn on 127.0.0.1, on a free port, with its own SQLite file.
"""

from __future__ import annotations

import importlib
import json
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

CHROMIUM_PATH = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",  # software WebGL: there is no GPU here
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
ADMIN_USER = "admin"
ADMIN_PASSWORD = "e2e-admin-pw-4b8d2f"
ARTIFACTS_DIR = Path(__file__).resolve().parents[2] / "test-artifacts"
"""Screenshots kept by the browser tests (git-ignored)."""


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """A headless Debian Chromium, one per test module.

    Not per session: Playwright's sync API keeps an event loop running in the main thread while it is
    open, so a later test in the same run that calls ``asyncio.run`` (the server benchmarks) would fail
    with "cannot be called from a running event loop"."""
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM_PATH).exists():
        pytest.fail(f"{CHROMIUM_PATH} is missing: apt-get install -y chromium (never `playwright install`)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM_PATH, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    """A fresh page of 1280 x 720 px that echoes the page's console errors into the test log."""
    context = browser.new_context(viewport={"width": 1280, "height": 720})
    pg = context.new_page()
    pg.on("console", lambda m: print(f"[browser {m.type}] {m.text[:300]}") if m.type in ("error", "warning") else None)
    pg.on("pageerror", lambda e: print(f"[browser pageerror] {e}"))
    yield pg
    context.close()


@pytest.fixture
def artifacts_dir() -> Path:
    """``test-artifacts/``, created on demand."""
    ARTIFACTS_DIR.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS_DIR


def poll(fetch: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """Call ``fetch`` until it returns something truthy, and return that; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = fetch()
        if got:
            return got
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.25)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class LiveServer:
    """A running app: its base URL, settings and database URL."""

    base_url: str
    settings: Any
    database_url: str
    admin_token: str | None = None
    """A bearer API token of the admin, made on the first ``admin=True`` request (``admin_api_token``)."""

    def admin_api_token(self) -> str:
        """Log in once, make an API token, log out: scripts' way in (``server.auth``)."""
        if self.admin_token is None:
            self.admin_token = admin_api_token(self.base_url)
        return self.admin_token

    def _request(self, method: str, path: str, body: dict | None = None, admin: bool = False) -> tuple[int, Any]:
        data = json.dumps(body).encode() if body is not None else None
        req = urllib.request.Request(self.base_url + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if admin:
            req.add_header("Authorization", f"Bearer {self.admin_api_token()}")
        try:
            with urllib.request.urlopen(req, timeout=10) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as err:
            raw = err.read()
            try:
                return err.code, json.loads(raw or b"null")
            except json.JSONDecodeError:
                return err.code, raw.decode(errors="replace")

    def get(self, path: str, admin: bool = False) -> tuple[int, Any]:
        """GET ``path``; returns (status, JSON body)."""
        return self._request("GET", path, admin=admin)

    def post(self, path: str, body: dict | None = None, admin: bool = False) -> tuple[int, Any]:
        """POST JSON to ``path``; returns (status, JSON body)."""
        return self._request("POST", path, body, admin=admin)

    def create_session(self, participant_code: str) -> dict:
        """A new session through the admin API; returns its ``SessionCreated`` body."""
        status, body = self.post("/api/admin/sessions", {"participant_code": participant_code}, admin=True)
        assert status in (200, 201), (status, body)
        return body


def admin_api_token(base_url: str, password: str = ADMIN_PASSWORD) -> str:
    """A new bearer token of the admin: log in, ``POST /api/admin/tokens`` with the session's CSRF token, log out."""

    def call(method: str, path: str, body: dict | None, headers: dict[str, str]) -> tuple[Any, Any]:
        req = urllib.request.Request(base_url + path, data=json.dumps(body).encode() if body else None, method=method)
        req.add_header("Content-Type", "application/json")
        for k, v in headers.items():
            req.add_header(k, v)
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.headers, json.loads(r.read() or b"null")

    got, session = call("POST", "/api/auth/login", {"username": ADMIN_USER, "password": password}, {})
    cookie = next(c.split(";")[0] for c in got.get_all("Set-Cookie") if c.startswith("tgld_admin="))
    headers = {"Cookie": cookie, "X-CSRF-Token": session["csrf_token"]}
    _h, made = call("POST", "/api/admin/tokens", {"name": "e2e"}, headers)
    call("POST", "/api/auth/logout", None, headers)
    return made["token"]


def log_in(page: Any, base_url: str, next_path: str = "/admin") -> None:
    """Log ``page`` in through the login page, which then opens ``next_path``."""
    page.goto(f"{base_url}/login?next={next_path}")
    page.fill("#username", ADMIN_USER)
    page.fill("#password", ADMIN_PASSWORD)
    with page.expect_navigation(url=f"{base_url}{next_path}"):
        page.click("#login-btn")


def admin_context(browser: Any, server: LiveServer, **context_options: Any) -> Any:
    """A new browser context logged in as the admin (the one place the browser tests log in)."""
    context = browser.new_context(**{"viewport": {"width": 1280, "height": 720}, **context_options})
    page = context.new_page()
    log_in(page, server.base_url)
    page.close()
    return context


def csrf_header(context: Any) -> dict[str, str]:
    """``X-CSRF-Token`` of the context's admin session, for ``context.request`` calls (the page's script adds it
    to its own requests; Playwright's API requests are not a page's)."""
    token = next(c["value"] for c in context.cookies() if c["name"] == "tgld_csrf")
    return {"X-CSRF-Token": token}


PAGES_BEFORE_THE_FIRST_DRIVE = (
    {"agree": True},
    {"age_years": 29, "gender": "prefer_not_to_say", "years_licensed": 8, "annual_mileage_km": 12000},
    {"horn_annoyance": 2, "anger_chase": 1, "anger_hostility": 2},
)
"""Answers to consent, demographics and the DBQ, for tests that start at the first drive."""


@pytest.fixture
def answer_first_pages():
    """``answer(server, token)``: consent, demographics and the DBQ through the API; the session is at its practice."""

    def answer(server: LiveServer, token: str) -> None:
        for i, answers in enumerate(PAGES_BEFORE_THE_FIRST_DRIVE):
            status, body = server.post(f"/api/p/{token}/steps/{i}/answers", {"answers": answers})
            assert status == 200, (status, body)

    return answer


def write_protocol(path: Path, *, practice_condition: str = "gap_acceptance", trials_per_condition: int = 1) -> Path:
    """The default protocol with a rule-based practice drive and ``trials_per_condition`` trials of tgld and baseline."""
    import yaml

    from questionnaires import DEFAULT_PROTOCOL_PATH

    data = yaml.safe_load(DEFAULT_PROTOCOL_PATH.read_text())
    for page in data["sequence"]:
        if page["kind"] == "practice":
            page["condition"] = practice_condition
    data["blocks"]["trials_per_condition"] = trials_per_condition
    path.write_text(yaml.safe_dump(data))
    return path


def write_scenario(path: Path, *, timeout_s: float, lv_x_m: float | None = None) -> Path:
    """The shipped scenario with a shorter trial timeout (drives run at real time), and the leading AV2's
    start moved to ``lv_x_m`` when given."""
    import re

    from tgld.scenario import DEFAULT_SCENARIO_PATH

    text = DEFAULT_SCENARIO_PATH.read_text()
    new, n = re.subn(r"(?m)^timeout_s = [0-9.]+", f"timeout_s = {timeout_s}", text)
    assert n == 1, "the scenario file has one timeout_s"
    if lv_x_m is not None:
        new, n = re.subn(r'(vid = "AV2"\nrole = "lv"\nlane = 1\nx_m = )[0-9.]+', rf"\g<1>{lv_x_m}", new)
        assert n == 1, "the scenario file has one AV2 (the leading vehicle) with its x_m"
    path.write_text(new)
    return path


@pytest.fixture
def live_server(tmp_path: Path) -> Iterator[LiveServer]:
    """The real app under uvicorn on 127.0.0.1 with a fresh SQLite DB; stopped (and flushed) afterwards.

    Its protocol: consent, demographics, the DBQ, a rule-based practice drive
    (it merges reliably, so waits stay short), one trial each of tgld and baseline.
    """
    yield from serve(tmp_path, protocol_path=write_protocol(tmp_path / "protocol.yaml"))


@pytest.fixture
def journey_server(tmp_path: Path) -> Iterator[LiveServer]:
    """Like ``live_server``, with 8 s drives (the scenario's timeout) so a whole session fits in the test."""
    yield from serve(
        tmp_path,
        protocol_path=write_protocol(tmp_path / "protocol.yaml"),
        scenario_path=write_scenario(tmp_path / "scenario.toml", timeout_s=JOURNEY_TRIAL_TIMEOUT_S),
    )


JOURNEY_TRIAL_TIMEOUT_S = 8.0
"""Trial timeout of ``journey_server`` [s]."""


LONG_DRIVE_S = 600.0
"""These tests' drives: their timeout and their settling time after the merge [s]. The default practice
drive ends about 23 s after its start (the rule-based SV merges at about 19 s, and the trial settles 4 s).
On a loaded machine that was too short: opening a second tab, loading its view and three mirrors under
software WebGL beside the first tab's, and acting in it took longer, so the drive ended before the second
tab drove; the crash test's checks of the page took 17 s of the drive at load 12, so the SV had merged and the
drive ended before full throttle reached the lead car; and the reload test reloaded after the drive had
ended. These drives end only by a collision (which an idle driver does not cause) or when the test ends."""


def write_long_drive_scenario(path: Path) -> Path:
    """The shipped scenario with a trial timeout and a settling time of ``LONG_DRIVE_S``."""
    import re

    from tgld.scenario import DEFAULT_SCENARIO_PATH

    text = DEFAULT_SCENARIO_PATH.read_text()
    for key in ("timeout_s", "settle_after_merge_s"):
        text, n = re.subn(rf"(?m)^{key} = [0-9.]+", f"{key} = {LONG_DRIVE_S}", text)
        assert n == 1, f"the scenario file has one {key}"
    path.write_text(text)
    return path


@pytest.fixture
def long_drive_server(tmp_path: Path) -> Iterator[LiveServer]:
    """Like ``live_server``, with drives that last ``LONG_DRIVE_S``."""
    yield from serve(
        tmp_path,
        protocol_path=write_protocol(tmp_path / "protocol.yaml"),
        scenario_path=write_long_drive_scenario(tmp_path / "scenario.toml"),
    )


def serve(tmp_path: Path, **overrides: Any) -> Iterator[LiveServer]:
    """Run the app with ``overrides`` of its settings until the generator is closed."""
    try:
        app_module = importlib.import_module("server.app")
    except ImportError as err:
        pytest.skip(f"server.app cannot be imported yet ({err}); the live-server browser tests need it")
    import uvicorn

    from server.settings import Settings

    db_url = f"sqlite:///{tmp_path / 'tgld.db'}"
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    settings = Settings(
        _env_file=None,
        database_url=db_url,
        host="127.0.0.1",
        port=port,
        admin_user=ADMIN_USER,
        admin_password=ADMIN_PASSWORD,
        viser_port_base=_free_port(),
        **{"enable_view": True, **overrides},
    )
    app = app_module.create_app(settings)
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, name="e2e-uvicorn", daemon=True)
    thread.start()
    started = threading.Event()

    def _wait_started() -> None:
        # uvicorn sets .started once the lifespan has run and it accepts connections.
        while thread.is_alive() and not server.started:
            started.wait(0.02)

    _wait_started()
    if not server.started:
        sock.close()
        pytest.fail("uvicorn did not start the app (see the log above)")
    try:
        yield LiveServer(f"http://127.0.0.1:{port}", settings, db_url)
    finally:
        server.should_exit = True
        thread.join(30.0)
        sock.close()
        assert not thread.is_alive(), "the app did not shut down within 30 s"


def _screen_stats(png: bytes) -> dict[str, float]:
    """Pixel statistics of a screenshot: grey-level std, and the share of pixels of each role's hue.

    The role tests are hue rules loose enough for shaded faces (the rear of a
    car facing the chase camera is dark) but excluding the sky, grass and
    asphalt colours of web_ui.view: the sky is blue too, but bright (r > 110).
    """
    import io

    import numpy as np
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    n = float(r.size)
    grey = rgb.mean(axis=2)
    asphalt = (np.abs(r - b) < 20) & (np.abs(r - g) < 20) & (grey > 40) & (grey < 130)
    return {
        "std": float(grey.std()),
        "hv_blue": float(np.count_nonzero((b - r > 60) & (b - g > 30) & (r < 90))) / n,
        "sv_orange": float(np.count_nonzero((r - b > 120) & (g < r) & (g > b))) / n,
        "lv_green": float(np.count_nonzero((g - r > 45) & (g - b > 25) & (r < 100))) / n,
        "asphalt": float(np.count_nonzero(asphalt)) / n,
    }


@pytest.fixture
def screen_stats():
    """``stats(png_bytes) -> dict``: grey-level std and role-colour pixel shares of a screenshot."""
    return _screen_stats


def canvas_colours(page, selector: str) -> int:
    """How many distinct colours a canvas shows (a blank canvas has one or two)."""
    return page.evaluate(
        """(sel) => {
            const c = document.querySelector(sel);
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            const seen = new Set();
            for (let i = 0; i < d.length; i += 4 * 7) seen.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
            return seen.size;
        }""",
        selector,
    )
