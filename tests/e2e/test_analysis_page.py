"""The analysis page of /admin in Chromium: it loads every table and figure for a study with data, and
says clearly why it cannot for a study without."""

from __future__ import annotations

import pytest

from tests.e2e.conftest import admin_context, csrf_header, serve, write_protocol
from tests.server.live_study import LiveParticipant, run_live_study
from tgld.figures import FIGURES

pytestmark = pytest.mark.e2e

TIMEOUT_MS = 60_000


@pytest.fixture
def study_server(tmp_path):
    """The real app under uvicorn on a database that already holds a short live study named ``pilot``."""
    run_live_study(
        tmp_path / "study",
        f"sqlite:///{tmp_path / 'tgld.db'}",
        (
            LiveParticipant("P001", "low", ("high", "low")),
            LiveParticipant("P002", "high", ("low", "high")),
        ),
    )
    yield from serve(tmp_path, protocol_path=write_protocol(tmp_path / "protocol.yaml"), trust_model="constant")


def test_the_analysis_page_shows_a_study_and_explains_an_empty_one(study_server, browser, artifacts_dir) -> None:
    server = study_server
    server.create_session("EMPTY01")  # a session of study "default" with no drive yet
    context = admin_context(browser, server, viewport={"width": 1280, "height": 900})
    page = context.new_page()
    page.on("pageerror", lambda e: print(f"[browser pageerror] {e}"))
    try:
        assert page.goto(server.base_url + "/admin").status == 200
        page.click("#analysis-link")
        page.wait_for_function("() => window.tgldAnalysis && window.tgldAnalysis.studies", timeout=TIMEOUT_MS)
        assert page.eval_on_selector_all("#study-select option", "els => els.map(e => e.value)") == ["pilot"]
        page.click("#analyse-btn")
        page.locator("#result").wait_for(state="visible", timeout=TIMEOUT_MS)
        assert "4 trials analysed" in page.locator("#summary-line").inner_text()
        assert "within participants" in page.locator("#pairing").inner_text()
        for name in FIGURES:
            img = page.locator(f"#figure-{name} img")
            page.wait_for_function(
                "(el) => el.complete && el.naturalWidth > 0", arg=img.element_handle(), timeout=TIMEOUT_MS
            )
            hrefs = page.eval_on_selector_all(f"#figure-{name} figcaption a", "els => els.map(e => e.href)")
            assert [h.rsplit(".", 1)[1] for h in hrefs] == ["png", "svg", "csv"], name
        assert page.locator("#table-groups tbody tr").count() > 0
        assert "tgld" in page.locator("#table-wilcoxon").inner_text()
        svg = page.request.get(
            page.locator("#figure-trust_scatter figcaption a", has_text="SVG")
            .get_attribute("href")
            .replace("/api", server.base_url + "/api", 1),
            headers=csrf_header(context),
        )
        assert svg.status == 200 and "<svg" in svg.text()
        page.screenshot(path=str(artifacts_dir / "analysis_page.png"), full_page=True)

        page.goto(server.base_url + "/admin/analysis?study=default")
        message = page.locator("#message")
        message.wait_for(state="visible", timeout=TIMEOUT_MS)
        assert "cannot be analysed yet" in message.inner_text() and "has no trials" in message.inner_text()
        assert page.locator("#result").is_hidden()
        page.screenshot(path=str(artifacts_dir / "analysis_page_empty.png"))
    finally:
        context.close()
