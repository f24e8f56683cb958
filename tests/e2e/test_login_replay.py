"""In Chromium: the admin logs in, replays a stored trial (play, pause, seek, speed), sees the plots, logs out,
and the next request is refused."""

from __future__ import annotations

import json
import time

import pytest

from tests.e2e.conftest import canvas_colours, csrf_header, serve, write_protocol

pytestmark = pytest.mark.e2e

TIMEOUT_MS = 30_000
DRIVE_S = 3.0
"""Real-time seconds the participant drives before the replay [s]."""


@pytest.fixture
def viewless_server(tmp_path):
    """The live app without viser views: a drive starts on the page's ``ready`` alone (no view client to wait
    for), so a websocket from the test can drive it. The replay page draws its own view."""
    yield from serve(tmp_path, protocol_path=write_protocol(tmp_path / "protocol.yaml"), enable_view=False)


def _drive(server, token: str) -> None:
    """The participant's page, as its websocket: ready, then ArrowUp held for ``DRIVE_S`` (inputs re-sent
    before the dead-man releases them), then the page goes away (the drive pauses)."""
    from websockets.sync.client import connect

    url = server.base_url.replace("http://", "ws://") + f"/ws/p/{token}"
    with connect(url, origin=server.base_url, open_timeout=10) as ws:
        ws.send(json.dumps({"type": "ready"}))
        deadline = time.monotonic() + 90.0  # a worker process may start first (slow on a loaded machine)
        while time.monotonic() < deadline:  # until the drive runs
            m = json.loads(ws.recv(timeout=90))
            if m.get("type") == "state" and m.get("phase") == "driving":
                break
            ws.send(json.dumps({"type": "ready"}))
        else:
            pytest.fail("the drive did not start")
        seq = 0
        end = time.monotonic() + DRIVE_S
        while time.monotonic() < end:
            seq += 1
            held = ["ArrowUp"] if seq % 4 else ["ArrowUp", "ArrowLeft"]
            ws.send(json.dumps({"type": "input", "held": held, "seq": seq}))
            try:
                while True:  # drain the state messages meanwhile, waiting at most 0.2 s
                    ws.recv(timeout=0.2)
            except TimeoutError:
                pass


def _two_frames(page) -> None:
    page.evaluate("() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")


def test_admin_logs_in_replays_a_trial_seeks_sees_the_plots_and_logs_out(
    viewless_server, answer_first_pages, browser, artifacts_dir
) -> None:
    server = viewless_server
    created = server.create_session("RPL01")
    token = created["link"].rsplit("/", 1)[1]
    answer_first_pages(server, token)
    _drive(server, token)
    status, sessions = server.get("/api/admin/sessions", admin=True)
    sid = next(s["session_id"] for s in sessions if s["participant_code"] == "RPL01")
    status, trials = server.get(f"/api/admin/sessions/{sid}/trials", admin=True)
    assert status == 200 and len(trials) == 1, trials
    trial_id = trials[0]["trial_id"]

    context = browser.new_context(viewport={"width": 1280, "height": 1000})
    page = context.new_page()
    page.on("pageerror", lambda e: print(f"[browser pageerror] {e}"))
    page.on("console", lambda m: print(f"[browser {m.type}] {m.text[:300]}") if m.type == "error" else None)
    try:
        # Without a login the replay page sends the browser to the login page, which brings it back.
        page.goto(f"{server.base_url}/admin/replay?trial={trial_id}")
        assert "/login?next=" in page.url
        page.fill("#password", "e2e-admin-pw-4b8d2f")
        with page.expect_navigation(url=f"{server.base_url}/admin/replay?trial={trial_id}", timeout=TIMEOUT_MS):
            page.click("#login-btn")
        page.wait_for_selector("body[data-loaded='true']", timeout=TIMEOUT_MS)
        tl = page.evaluate("() => window.tgldReplay.state.tl")
        duration_s = tl["duration_s"]
        assert duration_s >= 2.0 and len(tl["decisions"]["t_s"]) > 5 and len(tl["inputs"]["t_s"]) > 5
        assert page.locator("#trial-label").inner_text().startswith("practice")
        assert page.locator("#score").inner_text() == "no trust score yet"  # the practice drive is not rated

        # The plots: each canvas draws lines or bands (many colours), the decision legend names actions and gaps.
        for sel in ("#road", "#plot-speed", "#plot-pj", "#plot-decision", "#plot-inputs"):
            assert canvas_colours(page, sel) > 8, sel
        legend = page.locator("#decision-legend").inner_text()
        assert "action:" in legend and "gap:" in legend
        assert "HV" in page.locator("#readout").inner_text()

        # Play, then pause: time moves while playing and stands still while paused.
        page.click("#play")
        page.wait_for_function("() => window.tgldReplay.state.t > 0.3", timeout=TIMEOUT_MS)
        page.click("#play")  # the same button pauses
        assert page.evaluate("() => window.tgldReplay.state.playing") is False
        paused_t = page.evaluate("() => window.tgldReplay.state.t")
        assert paused_t < duration_s
        _two_frames(page)
        assert page.evaluate("() => window.tgldReplay.state.t") == paused_t
        # x4 plays on to the end and stops there (no loop).
        page.select_option("#speed", "4")
        assert page.evaluate("() => window.tgldReplay.state.speed") == 4
        page.click("#play")
        page.wait_for_function("() => !window.tgldReplay.state.playing", timeout=TIMEOUT_MS)
        assert page.evaluate("() => window.tgldReplay.state.t") == pytest.approx(duration_s)

        # Seek with the slider and by clicking a plot: the time label, the view and the cursor follow.
        road_before = page.evaluate("() => document.getElementById('road').toDataURL()")
        page.eval_on_selector(
            "#seek",
            "(el, t) => { el.value = String(t); el.dispatchEvent(new Event('input')); }",
            duration_s * 0.25,
        )
        t = page.evaluate("() => window.tgldReplay.state.t")
        assert t == pytest.approx(duration_s * 0.25, abs=1e-3)
        assert page.locator("#time").inner_text().startswith(f"{t:.1f} s /")
        assert page.evaluate("() => document.getElementById('road').toDataURL()") != road_before
        box = page.locator("#plot-pj").bounding_box()
        page.mouse.click(box["x"] + box["width"] * 0.9, box["y"] + box["height"] / 2)
        t_click = page.evaluate("() => window.tgldReplay.state.t")
        assert duration_s * 0.75 < t_click <= duration_s, (t_click, duration_s)
        page.screenshot(path=str(artifacts_dir / "replay_page.png"), full_page=True)

        # Log out: the page goes to the login, and neither the page nor the old cookie opens anything.
        old_secret = next(c["value"] for c in context.cookies() if c["name"] == "tgld_admin")
        headers = csrf_header(context)
        with page.expect_navigation(url=f"{server.base_url}/login", timeout=TIMEOUT_MS):
            page.click("#logout-btn")
        assert not [c for c in context.cookies() if c["name"] == "tgld_admin"]
        page.goto(f"{server.base_url}/admin/replay?trial={trial_id}")
        assert "/login?next=" in page.url
        r = context.request.get(f"{server.base_url}/api/admin/trials/{trial_id}/timeline", headers=headers)
        assert r.status == 401
        replayed = context.request.get(
            f"{server.base_url}/api/admin/trials/{trial_id}/timeline",
            headers={**headers, "Cookie": f"tgld_admin={old_secret}"},
        )
        assert replayed.status == 401 and "expired" in replayed.json()["detail"]
    finally:
        context.close()
