"""A participant drives a live session in Chromium: keys reach the HV, the SV merges, data is stored."""

from __future__ import annotations

import json
from typing import Any

import pytest
from sqlalchemy import create_engine, text

from tests.e2e.conftest import poll

pytestmark = pytest.mark.e2e

PAGE_READY_TIMEOUT_MS = 60_000
"""The page loads four viser clients (main view and three mirrors) before it says ready; software WebGL."""
HOLD_MS = 2000
CRUISE_SPEED_MPS = 13.5
"""Speed the test driver brakes back to after the throttle, a little below the traffic's 15 m/s."""
MERGE_TIMEOUT_S = 75.0
"""Bound on the wait for the SV's merge: the scenario's trial timeout (60 s) plus slack."""
TRIAL_END_TIMEOUT_MS = 45_000
"""Settling after the merge (4 s) plus the longest pull-over (15 s) plus slack."""


def _page_state(page) -> dict:
    return page.evaluate("() => window.tgldParticipant && window.tgldParticipant.state") or {}


def test_participant_drives_and_the_sv_merges(
    live_server, page, artifacts_dir, screen_stats, answer_first_pages
) -> None:
    created = live_server.create_session("E2E01")
    answer_first_pages(live_server, created["token"])  # the journey test fills these pages in the browser
    page.goto(live_server.base_url + created["link"])

    # The page connects, the practice drive starts once the page reports its view ready, and the viser
    # view loads in the same-origin iframe.
    page.wait_for_function(
        "() => { const d = window.tgldParticipant; return d && d.wsOpen && d.iframeHooked"
        " && d.state && d.state.phase === 'driving'; }",
        timeout=PAGE_READY_TIMEOUT_MS,
    )
    trial_id = _page_state(page)["trial_id"]
    assert trial_id
    view = page.frame_locator("#view")
    view.get_by_text("km/h").first.wait_for(timeout=PAGE_READY_TIMEOUT_MS)
    # Focus the driving view as a participant would by clicking it: the keys must still reach us, not viser.
    page.locator("#view").click(position={"x": 640, "y": 500})

    page.keyboard.down("ArrowUp")
    page.wait_for_timeout(HOLD_MS)
    page.keyboard.up("ArrowUp")
    sent = page.evaluate("() => window.tgldParticipant.sent")
    assert sent >= HOLD_MS / 100 // 2, "the page sends its 10 Hz heartbeat"
    png = page.screenshot(path=str(artifacts_dir / "driving_view.png"))

    # Drive on like a person: the HV keeps its speed without input, so brake back to the
    # traffic's speed rather than run into the leader, and let the SV merge.
    page.keyboard.down("ArrowDown")
    page.wait_for_function(f"() => (window.tgldParticipant.state.speed_mps ?? 99) < {CRUISE_SPEED_MPS}", timeout=10_000)
    page.keyboard.up("ArrowDown")
    stats = screen_stats(png)
    assert stats["std"] > 20.0, stats  # not blank
    assert stats["asphalt"] > 0.05, stats  # the road
    assert stats["hv_blue"] > 0.001, stats  # the participant's car in front of the chase camera
    assert stats["sv_orange"] + stats["lv_green"] > 0.0001, stats  # and another car

    engine = create_engine(live_server.database_url)
    try:
        with engine.connect() as conn:

            def inputs() -> list[Any]:
                rows = conn.execute(
                    text("SELECT held, client_ts_ms, seq, applied_tick FROM inputs WHERE trial_id = :t ORDER BY id"),
                    {"t": trial_id},
                ).all()
                conn.rollback()  # a fresh snapshot on the next poll
                held = [json.loads(r.held) if isinstance(r.held, str) else r.held for r in rows]
                pressed = [i for i, h in enumerate(held) if "ArrowUp" in h]
                released = [i for i in range(len(rows)) if pressed and i > pressed[0] and "ArrowUp" not in held[i]]
                if not (pressed and released and rows[released[0]].applied_tick is not None):
                    return []
                return [rows[pressed[0]], rows[released[0]], rows]

            press, release, rows = poll(inputs, 5.0, "the press and release of ArrowUp to be stored")
            # Every message carries the page's timestamp and sequence number.
            assert all(r.client_ts_ms is not None and r.client_ts_ms > 1.0e12 for r in rows)
            seqs = [r.seq for r in rows]
            assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)

            def hv_speed_at(tick: int) -> float:
                row = conn.execute(
                    text("SELECT speed_mps FROM samples WHERE trial_id = :t AND role = 'hv' AND tick = :k"),
                    {"t": trial_id, "k": tick},
                ).one()
                return row.speed_mps

            v_press_mps = hv_speed_at(press.applied_tick)
            v_release_mps = hv_speed_at(release.applied_tick)
            assert release.applied_tick - press.applied_tick >= 0.5 * HOLD_MS / 1000 * 60
            # Throttle ramps rather than jumps, but 2 s of it must add clearly more than 1 m/s.
            assert v_release_mps > v_press_mps + 1.0, (v_press_mps, v_release_mps)

            def sv_events() -> dict[str, float]:
                rows = conn.execute(
                    text("SELECT kind, t_s FROM events WHERE trial_id = :t AND vid = 'SV' ORDER BY id"),
                    {"t": trial_id},
                ).all()
                conn.rollback()
                kinds = {r.kind: r.t_s for r in rows}
                ended = conn.execute(text("SELECT end_reason FROM trials WHERE id = :t"), {"t": trial_id}).scalar()
                conn.rollback()
                assert ended in (None, "merged"), f"the trial ended by {ended}, events {kinds}"
                return kinds if {"blinker_on", "merge_done"} <= set(kinds) else {}

            events = poll(sv_events, MERGE_TIMEOUT_S, "the SV's blinker_on and merge_done events")
            assert events["blinker_on"] < events["merge_done"]
            # The SV shows its left blinker in the stored samples before it merges.
            n_blink = conn.execute(
                text("SELECT COUNT(*) FROM samples WHERE trial_id = :t AND vid = 'SV' AND blinker = 1"),
                {"t": trial_id},
            ).scalar_one()
            assert n_blink > 0
    finally:
        engine.dispose()

    # The practice drive ends, the car pulls over, and the break panel continues to the first trial.
    page.locator("#trial-end").wait_for(state="visible", timeout=TRIAL_END_TIMEOUT_MS)
    page.get_by_role("button", name="Continue").click()
    page.wait_for_function(
        "() => { const s = window.tgldParticipant.state; return s && s.phase === 'driving' && s.trial_index === 0; }",
        timeout=PAGE_READY_TIMEOUT_MS,
    )
    assert page.locator("#trial-end").is_hidden()


def test_a_made_up_token_is_refused(live_server, page) -> None:
    status, body = live_server.get("/api/p/not-a-real-token/state")
    assert status == 404 and body["detail"]
    page.goto(live_server.base_url + "/p/not-a-real-token")
    # Whether the app answers the page itself or lets the page ask, the participant reads a refusal.
    page.wait_for_function(
        "() => document.body && /no session|does not open a session/i.test(document.body.innerText)"
        " && !(window.tgldParticipant && window.tgldParticipant.wsOpen)",
        timeout=10_000,
    )
