"""The admin page in Chromium: the login, creating a session, its live phase and trials, the exports."""

from __future__ import annotations

import pytest

from tests.e2e.conftest import ADMIN_USER, admin_context, canvas_colours, csrf_header

pytestmark = pytest.mark.e2e

TIMEOUT_MS = 30_000


def test_the_admin_page_needs_the_login(live_server, page) -> None:
    response = page.request.get(live_server.base_url + "/admin", max_redirects=0)
    assert response.status == 303 and response.headers["location"] == "/login?next=/admin"
    wrong = page.request.post(
        live_server.base_url + "/api/auth/login", data={"username": ADMIN_USER, "password": "wrong-password"}
    )
    assert wrong.status == 401 and wrong.json()["detail"] == "wrong user name or password"
    page.goto(live_server.base_url + "/admin")  # a navigation lands on the login page
    assert page.url.endswith("/login?next=/admin")
    page.fill("#password", "wrong-password")
    page.click("#login-btn")
    page.locator("#login-error").wait_for(state="visible", timeout=TIMEOUT_MS)
    assert "wrong user name or password" in page.locator("#login-error").inner_text()


def test_a_researcher_creates_a_session_and_follows_it(live_server, browser, artifacts_dir) -> None:
    context = admin_context(browser, live_server)
    page = context.new_page()
    page.on("pageerror", lambda e: print(f"[browser pageerror] {e}"))
    try:
        assert page.goto(live_server.base_url + "/admin").status == 200
        page.wait_for_function("() => window.tgldAdmin && window.tgldAdmin.refreshes > 0", timeout=TIMEOUT_MS)
        assert page.locator("#health").inner_text().startswith("ok")

        # A participant code the server refuses (empty after trimming) shows its message.
        page.fill("#participant-code", "   ")
        page.click("#create-btn")
        page.locator("#create-error").wait_for(state="visible", timeout=TIMEOUT_MS)

        page.fill("#participant-code", "ADM01")
        page.fill("#study-name", "pilot")
        page.click("#create-btn")
        page.locator("#created").wait_for(state="visible", timeout=TIMEOUT_MS)
        link = page.locator("#created-link").get_attribute("href")
        assert link.startswith("/p/")
        row = page.locator("#sessions tbody tr", has_text="ADM01")
        row.wait_for(timeout=TIMEOUT_MS)
        assert "pilot" in row.inner_text() and "questionnaire" in row.inner_text()
        # The new session's trials are listed (none yet) below the table.
        page.locator("#trials-section").wait_for(state="visible", timeout=TIMEOUT_MS)
        assert page.locator("#trials tbody tr").count() == 0

        # A failed create hides the link just shown and reads as a sentence, never as validation JSON.
        page.fill("#participant-code", "ADM01")  # the study has this code already: 409
        page.click("#create-btn")
        page.locator("#create-error", has_text="already has a session").wait_for(timeout=TIMEOUT_MS)
        assert page.locator("#created").is_hidden()
        page.fill("#participant-code", "=SUM(A1)")  # not a valid code: a 422 with a list of errors
        page.click("#create-btn")
        page.locator("#create-error", has_text="participant_code").wait_for(timeout=TIMEOUT_MS)
        assert "{" not in page.locator("#create-error").inner_text()
        # The list's link to the participant page is a read-only preview.
        assert row.locator("a", has_text="preview").get_attribute("href") == link + "?preview=1"

        # The session the page made is the server's: its link opens the participant page.
        status, body = live_server.get("/api/admin/sessions", admin=True)
        assert status == 200 and any(s["link"] == link and s["study"] == "pilot" for s in body)
        participant = context.new_page()
        assert participant.goto(live_server.base_url + link).status == 200
        participant.close()

        # Every export table is linked, and a link downloads its CSV with the page's login.
        page.locator("#exports a[data-table='samples']").wait_for(timeout=TIMEOUT_MS)
        hrefs = page.eval_on_selector_all("#exports a", "els => els.map(e => e.getAttribute('href'))")
        assert "/api/admin/export/sessions.csv" in hrefs and "/api/admin/export/dictionary.csv" in hrefs
        csv = page.request.get(live_server.base_url + "/api/admin/export/sessions.csv", headers=csrf_header(context))
        assert csv.status == 200 and "ADM01" in csv.text()
        page.screenshot(path=str(artifacts_dir / "admin_page.png"), full_page=True)
    finally:
        context.close()


def test_a_researcher_replays_a_drive(journey_server, browser, answer_first_pages, artifacts_dir, screen_stats) -> None:
    server = journey_server
    created = server.create_session("ADM02")
    token = created["link"].rsplit("/", 1)[1]
    answer_first_pages(server, token)
    participant_ctx = browser.new_context(viewport={"width": 1280, "height": 720})
    admin_ctx = admin_context(browser, server)
    try:
        participant = participant_ctx.new_page()
        participant.goto(server.base_url + created["link"])
        participant.wait_for_function(
            "() => { const s = window.tgldParticipant.state; return s && s.phase === 'driving'; }", timeout=60_000
        )
        participant.wait_for_timeout(3000)  # three seconds of driving to replay

        admin = admin_ctx.new_page()
        admin.goto(server.base_url + "/admin")
        admin.locator("#sessions tbody tr", has_text="ADM02").locator("button").click()
        button = admin.locator("#trials tbody button[data-trial-id]").first
        button.wait_for(timeout=TIMEOUT_MS)
        with admin_ctx.expect_page(timeout=TIMEOUT_MS) as opened:
            button.click()
        replay = opened.value
        started = admin.evaluate("() => window.tgldAdmin.lastReplay")
        assert started["frames"] >= 120 and "practice" in started["label"]
        replay.get_by_text("km/h").first.wait_for(timeout=60_000)
        replay.wait_for_timeout(2000)  # a few frames of the software renderer
        png = replay.screenshot(path=str(artifacts_dir / "admin_replay.png"))
    finally:
        participant_ctx.close()
        admin_ctx.close()
    stats = screen_stats(png)
    assert stats["asphalt"] > 0.05, stats
    # The replay moves on while the page renders: the HV stays in front of the chase camera, while the SV may
    # be anywhere near it (a fresh-clone run caught it at 0.08 % of the pixels).
    assert stats["hv_blue"] > 0.001 and stats["sv_orange"] > 0.0002, stats


def test_a_researcher_runs_a_study_live(live_server, browser, answer_first_pages, artifacts_dir) -> None:
    """Issue 13: create a study and 3 participants in bulk, download their links, watch one drive live,
    interrupt it, and the participant's page says so; the preview never connects as the participant."""
    server = live_server
    admin_ctx = admin_context(browser, server, viewport={"width": 1400, "height": 900}, accept_downloads=True)
    participant_ctx = browser.new_context(viewport={"width": 1280, "height": 720})
    try:
        admin = admin_ctx.new_page()
        admin.on("pageerror", lambda e: print(f"[admin pageerror] {e}"))
        admin.goto(server.base_url + "/admin")
        admin.fill("#new-study-name", "exp1")
        admin.fill("#new-study-description", "Merging with trust")
        admin.fill("#new-study-target", "36")
        admin.click("#study-btn")
        admin.wait_for_url("**/admin/studies/*", timeout=TIMEOUT_MS)
        admin.locator("#study-facts", has_text="counterbalancing ab_ba").wait_for(timeout=TIMEOUT_MS)

        admin.fill("#bulk-pattern", "P{n:03d}")
        admin.fill("#bulk-count", "3")
        admin.click("#bulk-btn")
        admin.locator("#bulk-done").wait_for(state="visible", timeout=TIMEOUT_MS)
        assert "P001, P002, P003" in admin.locator("#bulk-summary").inner_text()
        with admin.expect_download(timeout=TIMEOUT_MS) as dl:
            admin.click("#bulk-csv")
        csv_text = open(dl.value.path(), encoding="utf-8").read()  # noqa: SIM115 - a temp file Playwright owns
        lines = csv_text.strip().splitlines()
        assert lines[0].startswith("participant_code,") and len(lines) == 4
        sheet = admin.request.get(
            server.base_url + admin.locator("#bulk-sheet").get_attribute("href"), headers=csrf_header(admin_ctx)
        )
        assert sheet.status == 200 and sheet.text().count("<svg") == 3
        url = lines[1].split(",")[-1]
        token = url.rsplit("/", 1)[1]

        # A failed create (a code the study has) hides the links just made and reads as a sentence.
        admin.check("input[name='mode'][value='list']")
        admin.fill("#bulk-codes", "P002\nP004")
        admin.click("#bulk-btn")
        admin.locator("#bulk-error").wait_for(state="visible", timeout=TIMEOUT_MS)
        assert admin.locator("#bulk-done").is_hidden()
        message = admin.locator("#bulk-error").inner_text()
        assert "P002" in message and "nothing was created" in message and "{" not in message

        row = admin.locator("#monitor tbody tr[data-code='P001']")
        row.wait_for(timeout=TIMEOUT_MS)
        answer_first_pages(server, token)
        participant = participant_ctx.new_page()
        participant.on("pageerror", lambda e: print(f"[participant pageerror] {e}"))
        participant.goto(url)
        participant.wait_for_function(
            "() => { const s = window.tgldParticipant.state; return s && s.phase === 'driving'; }", timeout=60_000
        )
        row.locator("td.phase", has_text="driving").wait_for(timeout=TIMEOUT_MS)
        admin.wait_for_function(
            "() => { const m = window.tgldStudy.monitor; const s = m && m.sessions.find(x => x.participant_code"
            " === 'P001'); return s && s.speed_mps > 0 && s.p_j !== null && s.connections === 1; }",
            timeout=TIMEOUT_MS,
        )
        assert row.locator("td.step").inner_text() == "Practice drive"
        assert "km/h" in row.locator("td.speed").inner_text()

        row.locator("button[data-action='interrupt']").click()
        participant.locator("#message", has_text="The researcher has stopped this drive").wait_for(
            state="visible", timeout=TIMEOUT_MS
        )
        row.locator("td.phase", has_text="held").wait_for(timeout=TIMEOUT_MS)
        admin.locator("#alerts", has_text="P001: drive interrupted").wait_for(timeout=TIMEOUT_MS)
        admin.locator("#audit tbody tr", has_text="interrupt").wait_for(timeout=TIMEOUT_MS)
        # The preview reads the page but never connects as the participant.
        with admin_ctx.expect_page(timeout=TIMEOUT_MS) as opened:
            row.locator("a.preview").click()
        preview = opened.value
        preview.wait_for_function(
            "() => window.tgldParticipant && window.tgldParticipant.state !== null", timeout=TIMEOUT_MS
        )
        assert preview.evaluate("() => window.tgldParticipant.wsOpen") is False
        assert preview.locator("#phase").inner_text() == "Stopped by the researcher"
        seen = admin.evaluate("() => window.tgldStudy.refreshes")
        admin.wait_for_function(f"() => window.tgldStudy.refreshes >= {seen + 2}", timeout=TIMEOUT_MS)
        assert (
            admin.evaluate(
                "() => window.tgldStudy.monitor.sessions.find(x => x.participant_code === 'P001').connections"
            )
            == 1
        )
        preview.close()
        admin.screenshot(path=str(artifacts_dir / "study_page.png"), full_page=True)
        participant.screenshot(path=str(artifacts_dir / "participant_interrupted.png"))

        # The researcher replays the interrupted drive: the plots are drawn, and a seek moves the replay.
        status, trials = server.get("/api/admin/sessions/1/trials", admin=True)
        assert status == 200 and trials[0]["status"] == "interrupted"
        assert trials[0]["end_reason"] == "interrupted by the researcher"
        replay = admin_ctx.new_page()
        replay.goto(f"{server.base_url}/admin/replay?trial={trials[0]['trial_id']}")
        replay.wait_for_selector("body[data-loaded='true']", timeout=TIMEOUT_MS)
        duration_s = replay.evaluate("() => window.tgldReplay.state.tl.duration_s")
        for sel in ("#road", "#plot-speed", "#plot-pj", "#plot-decision", "#plot-inputs"):
            assert canvas_colours(replay, sel) > 8, sel
        replay.eval_on_selector(
            "#seek", "(el, t) => { el.value = String(t); el.dispatchEvent(new Event('input')); }", duration_s * 0.5
        )
        assert replay.evaluate("() => window.tgldReplay.state.t") == pytest.approx(duration_s * 0.5, abs=1e-3)

        # Logging out ends the login: the next request is refused.
        headers = csrf_header(admin_ctx)
        with replay.expect_navigation(url=f"{server.base_url}/login", timeout=TIMEOUT_MS):
            replay.click("#logout-btn")
        refused = admin_ctx.request.get(f"{server.base_url}/api/admin/studies", headers=headers)
        assert refused.status == 401
    finally:
        participant_ctx.close()
        admin_ctx.close()
