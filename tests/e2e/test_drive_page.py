"""The participant's drive in Chromium (issue 14): a crash is a crash, the page explains itself, one driver."""

from __future__ import annotations

from typing import Any

import pytest
from sqlalchemy import create_engine, text

from tests.e2e.conftest import PAGES_BEFORE_THE_FIRST_DRIVE, poll
from tgld.sim import CONTACT_TOLERANCE_M

pytestmark = [pytest.mark.e2e, pytest.mark.slow]  # each drives a live session for about a minute

PAGE_READY_TIMEOUT_MS = 90_000
"""Generous: the machine that runs the browser tests is shared, and a session worker can take long to start."""
CRASH_TIMEOUT_MS = 90_000
"""Full throttle reaches the lead car within about 6 s of the start (the default scenario); the bound is wide
because under software WebGL a late heartbeat can let the dead-man release the throttle for a moment."""
TRIAL_END_TIMEOUT_MS = 30_000


def _wait_driving(page) -> None:
    try:
        page.wait_for_function(
            "() => { const d = window.tgldParticipant; return d && d.wsOpen && d.iframeHooked"
            " && d.state && d.state.phase === 'driving'; }",
            timeout=PAGE_READY_TIMEOUT_MS,
        )
    except Exception:
        print("page debug:", page.evaluate("() => JSON.stringify(window.tgldParticipant)"))
        raise


def test_the_consent_page_reflows_and_the_practice_explains_itself_then_a_crash_is_a_crash(
    long_drive_server, page, artifacts_dir
) -> None:
    live_server = long_drive_server
    created = live_server.create_session("E2E-CRASH")
    token = created["token"]
    page.goto(live_server.base_url + created["link"])

    # Consent: the YAML's mid-sentence line breaks are gone; paragraphs stay paragraphs.
    page.locator("#page-instructions p").first.wait_for(timeout=PAGE_READY_TIMEOUT_MS)
    paras = page.locator("#page-instructions p").all_inner_texts()
    assert len(paras) >= 3 and all("\n" not in p for p in paras), paras
    assert any("the positions and speeds of the simulated vehicles" in p for p in paras), paras
    assert page.locator("#help").is_hidden(), "no driving keys on a questionnaire page"
    # The session is loaded once the websocket's state counts this page (an answer would wait for the load).
    page.wait_for_function("() => (window.tgldParticipant.state || {}).connections >= 1", timeout=60_000)
    for i, answers in enumerate(PAGES_BEFORE_THE_FIRST_DRIVE):
        status, body = live_server.post(f"/api/p/{token}/steps/{i}/answers", {"answers": answers})
        assert status == 200, (status, body)

    # The practice drive has its own instructions (task, keys, the end); the keys are listed once.
    _wait_driving(page)
    brief = page.locator("#brief")
    assert brief.is_visible()
    brief_text = brief.inner_text()
    for needed in ("Practice drive", "Your task", "accelerate", "brake", "change lane", "The end"):
        assert needed in brief_text, needed
    assert page.locator("#help").is_hidden(), "the footer does not repeat the card's keys"
    view = page.frame_locator("#view")
    view.get_by_text("km/h").first.wait_for(timeout=PAGE_READY_TIMEOUT_MS)
    assert "accelerate" not in view.locator("body").inner_text(), "the HUD does not list the keys again"
    # viser's toasts, its settings and share buttons and its "Connected" title are hidden: one status.
    page.wait_for_function("() => window.tgldParticipant.viserChromeHidden", timeout=5_000)
    page.wait_for_timeout(1500)  # the title is looked for once a second
    frame = page.frame_locator("#view")
    assert frame.locator(".mantine-Notifications-root").evaluate_all(
        "els => els.every(e => getComputedStyle(e).display === 'none')"
    )
    assert frame.locator(".mantine-ActionIcon-root").evaluate_all(
        "els => els.every(e => getComputedStyle(e).display === 'none')"
    )
    assert frame.get_by_text("Connected", exact=True).evaluate_all(
        "els => els.every(e => getComputedStyle(e).visibility === 'hidden')"
    )
    assert page.get_by_text("Connected", exact=True).count() == 1
    page.screenshot(path=str(artifacts_dir / "practice_brief.png"))

    # Ram the lead car: hold the throttle until the collision notice shows.
    trial_id = page.evaluate("() => window.tgldParticipant.state.trial_id")
    page.locator("#view").click(position={"x": 640, "y": 500})
    page.keyboard.down("ArrowUp")
    page.wait_for_function(
        "() => { const s = window.tgldParticipant.state; return s && s.collision === true; }",
        timeout=CRASH_TIMEOUT_MS,
    )
    message = page.locator("#message")
    assert message.is_visible() and "Collision" in message.inner_text()
    assert "Collision" not in view.locator("body").inner_text(), "the notice shows once, not in the HUD too"
    assert "message-collision" in (message.get_attribute("class") or "")
    page.screenshot(path=str(artifacts_dir / "collision.png"))
    # The foot stays on the throttle through the pull-over; the wreck comes to rest anyway.
    page.locator("#trial-end").wait_for(state="visible", timeout=TRIAL_END_TIMEOUT_MS)
    page.keyboard.up("ArrowUp")
    assert page.locator("#trial-end-title").inner_text() == "Practice drive: collision"
    assert page.locator("#trial-end-text").inner_text().startswith("Practice drive ended in a collision.")
    assert "Next: Drive 1 of 2." in page.locator("#trial-end-text").inner_text()
    assert page.locator("#trial").inner_text() == "Next: Drive 1 of 2"

    engine = create_engine(live_server.database_url)
    try:
        with engine.connect() as conn:

            def stored() -> Any:
                status = conn.execute(text("SELECT status FROM trials WHERE id = :t"), {"t": trial_id}).scalar()
                hit = conn.execute(
                    text("SELECT tick, vid, detail FROM events WHERE trial_id = :t AND kind = 'collision'"),
                    {"t": trial_id},
                ).first()
                stopped = conn.execute(
                    text("SELECT COUNT(*) FROM events WHERE trial_id = :t AND kind = 'stopped'"), {"t": trial_id}
                ).scalar_one()
                conn.rollback()
                return (status, hit) if status == "collision" and hit is not None and stopped else None

            status, hit = poll(stored, 10.0, "the collision and the stop to be stored")
            rows = conn.execute(
                text("SELECT tick, vid, x_m, y_m, speed_mps FROM samples WHERE trial_id = :t AND tick >= :k"),
                {"t": trial_id, "k": hit.tick},
            ).all()
    finally:
        engine.dispose()
    by_tick: dict[int, dict[str, Any]] = {}
    for r in rows:
        by_tick.setdefault(r.tick, {})[r.vid] = r
    assert len(by_tick) > 30, "the pull-over after the crash is stored"
    length_m, width_m = 4.8, 1.9  # the scenario's cars (every vehicle of the default scenario is this size)
    worst = max(
        min(length_m - abs(c[hit.vid].x_m - c[hit.detail].x_m), width_m - abs(c[hit.vid].y_m - c[hit.detail].y_m))
        for c in by_tick.values()
    )
    assert worst <= CONTACT_TOLERANCE_M, f"the cars overlapped by {worst:.3f} m after the collision"
    last = by_tick[max(by_tick)]
    assert last[hit.vid].speed_mps <= 0.05 and last[hit.detail].speed_mps <= 0.05


def test_a_second_tab_takes_over_the_drive(long_drive_server, page, answer_first_pages) -> None:
    server = long_drive_server
    created = server.create_session("E2E-TABS")
    answer_first_pages(server, created["token"])
    page.goto(server.base_url + created["link"])
    _wait_driving(page)
    trial_id = page.evaluate("() => window.tgldParticipant.state.trial_id")

    second = page.context.new_page()
    try:
        second.goto(server.base_url + created["link"])
        # The old tab says where the drive went, stops sending and lets its views go.
        page.locator("#taken-over").wait_for(state="visible", timeout=PAGE_READY_TIMEOUT_MS)
        assert page.locator("#taken-over-text").inner_text() == "This session continues in another tab."
        assert page.evaluate("() => window.tgldParticipant.takenOver") is True
        assert page.evaluate("() => [...document.querySelectorAll('iframe')].every(f => !f.getAttribute('src'))"), (
            "the old tab's views and mirrors are released"
        )
        sent_then = page.evaluate("() => window.tgldParticipant.sent")
        _wait_driving(second)
        state = second.evaluate("() => window.tgldParticipant.state")
        assert state["trial_id"] == trial_id, "the same drive goes on in the new tab"
        second.bring_to_front()
        second.locator("#view").click(position={"x": 640, "y": 500})
        second.keyboard.down("ArrowUp")
        # The new tab drives: its throttle reaches the server (the held key is stored and applied).
        second.wait_for_function(
            "() => { const d = window.tgldParticipant; return d.lastInput && d.lastInput.held.includes('ArrowUp'); }",
            timeout=10_000,
        )
        engine = create_engine(server.database_url)
        try:
            with engine.connect() as conn:

                def applied() -> Any:
                    n = conn.execute(
                        text(
                            "SELECT COUNT(*) FROM inputs WHERE trial_id = :t AND held LIKE '%ArrowUp%'"
                            " AND applied_tick IS NOT NULL"
                        ),
                        {"t": trial_id},
                    ).scalar_one()
                    conn.rollback()
                    return n

                poll(applied, 30.0, "the new tab's throttle to be applied to the drive")
        finally:
            engine.dispose()
        assert page.evaluate("() => window.tgldParticipant.sent") == sent_then, "the old tab's heartbeat stopped"
        state = second.evaluate("() => window.tgldParticipant.state")
        assert state["phase"] == "driving" and state["connections"] == 1 and state["trial_id"] == trial_id
        second.keyboard.up("ArrowUp")
        assert second.locator("#taken-over").is_hidden()
    finally:
        second.close()
