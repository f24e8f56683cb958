"""What the participant page reads at the end of a drive and of the study (issue 14)."""

from __future__ import annotations

from questionnaires import load_protocol
from server.participant_text import EndedDrive, break_message
from web_ui.viser_client import participant_html_path


def test_the_break_screen_names_the_drive_that_ended_and_the_next() -> None:
    assert break_message(EndedDrive("Practice drive", "completed", False), "Drive 1 of 6") == (
        "Practice drive is finished. Next: Drive 1 of 6. Take a short break if you like, then press Continue."
    )
    text = break_message(EndedDrive("Drive 2 of 6", "collision", True), "Drive 2 of 6")
    assert text.startswith(
        "Drive 2 of 6 ended in a collision. This drive will be repeated. Next: Drive 2 of 6 (again)."
    )


def test_the_end_page_says_thank_you_once() -> None:
    html = participant_html_path().read_text()
    end_panel = html[html.index('<div id="end"') : html.index('<div id="taken-over"')]
    message = next(p for p in load_protocol().sequence if p.kind == "end").message
    assert (end_panel + message).count("Thank you") == 1
