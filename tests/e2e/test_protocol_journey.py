"""A whole participant journey in Chromium: consent, demographics, the scale, practice, a trial of each
condition with its trust questionnaire, the end page; then the DB holds every response, score, the
counterbalanced order and gamma."""

from __future__ import annotations

import json

import pytest
from sqlalchemy import create_engine, text

pytestmark = pytest.mark.e2e

PAGE_TIMEOUT_MS = 30_000
DRIVE_TIMEOUT_MS = 60_000
"""A drive: the 8 s trial timeout, the pull-over (at most 15 s) and the view's start-up, with slack."""
DBQ_HIGH = {"horn_annoyance": 5, "anger_chase": 4, "anger_hostility": 6}
"""Item mean 5, normalised 0.8: aggressive, gamma 0.7 with the default bands."""
JIAN_PATTERN = [2, 1, 3, 2, 1, 6, 5, 6, 7, 6, 5, 4]
"""The worked example of docs/questionnaires.md: total 70/12 after reversing items 1-5."""
JIAN_LOW = [6, 6, 5, 6, 6, 2, 2, 3, 2, 2, 2, 1]
"""Distrust high, trust low: reversed 2,2,3,2,2 and 2,2,3,2,2,2,1 -> total 25/12."""


def _wait_page(page, instrument_id: str) -> int:
    """Wait until the questionnaire page of ``instrument_id`` shows; returns its step index."""
    page.wait_for_function(
        "(id) => { const d = window.tgldParticipant; return d && d.step && d.step.instrument"
        " && d.step.instrument.id === id && !document.getElementById('page').hidden; }",
        arg=instrument_id,
        timeout=PAGE_TIMEOUT_MS,
    )
    return page.evaluate("() => window.tgldParticipant.step.index")


def _submit(page) -> None:
    page.locator("#page-submit").click()


def _likert(page, values: dict[str, int]) -> None:
    for item, v in values.items():
        page.locator(f'#item-{item} input[value="{v}"]').check()


def _drive(page, kind: str) -> None:
    """Wait for the drive of ``kind`` to start, drive a little, and wait for it to end."""
    page.wait_for_function(
        "(kind) => { const s = window.tgldParticipant.state; return s && s.phase === 'driving'"
        " && s.step_kind === kind; }",
        arg=kind,
        timeout=DRIVE_TIMEOUT_MS,
    )
    assert page.locator("#page").is_hidden()
    page.keyboard.down("ArrowUp")
    page.wait_for_timeout(800)
    page.keyboard.up("ArrowUp")
    page.wait_for_function(
        "() => { const s = window.tgldParticipant.state; return s && s.phase !== 'driving' && s.phase !== 'pull_over'"
        " && s.phase !== 'ready'; }",
        timeout=DRIVE_TIMEOUT_MS,
    )


def test_a_participant_walks_the_whole_protocol(journey_server, page, artifacts_dir) -> None:
    server = journey_server
    server.create_session("E2E00")  # participant index 0 (AB); ours is index 1 (BA)
    created = server.create_session("E2E01")
    page.goto(server.base_url + created["link"])

    # Consent: submitting without the tick shows the server's message next to the box.
    _wait_page(page, "consent")
    assert "Taking part" in page.locator("#page-title").inner_text()
    _submit(page)
    err = page.locator("#err-agree")
    err.wait_for(state="visible", timeout=PAGE_TIMEOUT_MS)
    assert "tick" in err.inner_text().lower()
    page.locator("#item-agree input[type=checkbox]").check()
    _submit(page)

    # Demographics: a malformed number is refused with its own message, the rest kept.
    _wait_page(page, "demographics")
    page.locator("#in-age_years").fill("thirty")
    page.locator('#item-gender input[value="prefer_not_to_say"]').check()
    page.locator("#in-years_licensed").fill("6.5")
    page.locator("#in-annual_mileage_km").fill("9000")
    _submit(page)
    age_err = page.locator("#err-age_years")
    age_err.wait_for(state="visible", timeout=PAGE_TIMEOUT_MS)
    assert "digits" in age_err.inner_text() and page.locator("#err-gender").is_hidden()
    page.screenshot(path=str(artifacts_dir / "questionnaire_validation.png"))
    page.locator("#in-age_years").fill("31")
    _submit(page)

    # The aggressive-driving scale gives gamma.
    _wait_page(page, "dbq_aggressive_violations")
    _likert(page, DBQ_HIGH)
    _submit(page)

    # Practice (rule-based SV), then a break screen before the first trial.
    _drive(page, "practice")
    page.locator("#trial-end").wait_for(state="visible", timeout=PAGE_TIMEOUT_MS)
    page.get_by_role("button", name="Continue").click()

    # First trial and its trust questionnaire; a reload mid-questionnaire comes back to it.
    _drive(page, "trial")
    first_q = _wait_page(page, "jian_trust")
    page.locator('#item-q01 input[value="3"]').check()
    page.reload()
    assert _wait_page(page, "jian_trust") == first_q, "the reload resumed at the same questionnaire"
    assert page.locator("#item-q01 input:checked").count() == 0, "nothing partial was kept"
    _likert(page, {f"q{i:02d}": v for i, v in enumerate(JIAN_PATTERN, start=1)})
    _submit(page)

    # Second trial (the other condition) and its questionnaire, then the end page.
    _drive(page, "trial")
    _wait_page(page, "jian_trust")
    _likert(page, {f"q{i:02d}": v for i, v in enumerate(JIAN_LOW, start=1)})
    _submit(page)
    page.locator("#end").wait_for(state="visible", timeout=PAGE_TIMEOUT_MS)
    assert "study is complete" in page.locator("#end-text").inner_text()
    page.screenshot(path=str(artifacts_dir / "journey_end.png"))
    state = page.evaluate("() => window.tgldParticipant.state")
    assert "condition" not in json.dumps(state)

    status, body = server.get("/api/admin/sessions", admin=True)  # flushes nothing, but the rows are durable
    assert status == 200
    engine = create_engine(server.database_url)
    try:
        with engine.connect() as conn:
            sess = conn.execute(
                text(
                    "SELECT s.id, participant_index, condition_order, gamma, gamma_scale, gamma_refined, gamma_source, "
                    "style_label, current_step, phase FROM sessions s JOIN participants p ON p.id = s.participant_id "
                    "WHERE p.code = 'E2E01'"
                )
            ).one()
            assert sess.participant_index == 1
            assert json.loads(sess.condition_order) == ["baseline", "tgld"], "BA for an odd index"
            assert sess.gamma_scale == 0.7 and sess.gamma_refined in (0.3, 0.5, 0.7)
            assert sess.gamma_source == "practice" and sess.gamma == sess.gamma_refined
            assert sess.current_step == 8 and sess.phase == "done"
            trials = conn.execute(
                text(
                    "SELECT id, kind, condition, status, gamma, gamma_source, trust_group, trust_score_normalised "
                    "FROM trials WHERE session_id = :s ORDER BY step_index"
                ),
                {"s": sess.id},
            ).all()
            assert [(t.kind, t.condition) for t in trials] == [
                ("practice", "gap_acceptance"),
                ("trial", "baseline"),
                ("trial", "tgld"),
            ]
            assert all(t.status in ("completed", "timeout") for t in trials)
            assert trials[0].gamma == 0.7 and trials[0].gamma_source == "scale"
            assert all(t.gamma == sess.gamma_refined for t in trials[1:])
            assert [t.trust_group for t in trials] == [None, "high", "low"]
            responses = conn.execute(
                text(
                    "SELECT step_index, instrument, trial_id, answers, scores FROM responses WHERE session_id = :s "
                    "ORDER BY step_index"
                ),
                {"s": sess.id},
            ).all()
            assert [r.instrument for r in responses] == [
                "consent",
                "demographics",
                "dbq_aggressive_violations",
                "jian_trust",
                "jian_trust",
            ]
            demo = json.loads(responses[1].answers)
            assert demo == {
                "age_years": 31,
                "gender": "prefer_not_to_say",
                "years_licensed": 6.5,
                "annual_mileage_km": 9000,
            }
            dbq = json.loads(responses[2].scores)
            assert dbq["total"] == pytest.approx(5.0) and dbq["normalised"] == pytest.approx(0.8)
            j1, j2 = (json.loads(r.scores) for r in responses[3:])
            assert j1["total"] == pytest.approx(70 / 12) and j1["normalised"] == pytest.approx((70 / 12 - 1) / 6)
            assert j1["subscales"] == {"distrust": pytest.approx(1.8), "trust": pytest.approx(39 / 7)}
            assert j2["total"] == pytest.approx(25 / 12)
            assert [r.trial_id for r in responses[3:]] == [trials[1].id, trials[2].id]
            assert trials[1].trust_score_normalised == pytest.approx(j1["normalised"])
    finally:
        engine.dispose()
