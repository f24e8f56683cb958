"""``server.logs``: one dictConfig from ``TGLD_LOG_*``, JSON lines with the session and trial ids as fields."""

from __future__ import annotations

import json
import logging

import pytest

from server.logs import LogConfig, configure_logging, log_config_from_env, session_logger


@pytest.fixture(autouse=True)
def _restore_logging():
    yield
    configure_logging(LogConfig())


def test_json_lines_carry_the_session_and_trial_ids_as_fields(capsys) -> None:
    configure_logging(LogConfig(level="INFO", format="json"))
    trial = {"id": None}
    log = session_logger(logging.getLogger("server.test"), 7, lambda: trial["id"])
    log.info("no trial yet")
    trial["id"] = "abc"
    log.warning("driving %d", 3)
    logging.getLogger("server.test").info("not a session's")
    lines = [json.loads(line) for line in capsys.readouterr().err.splitlines()]
    assert [(r["message"], r["session_id"], r["trial_id"]) for r in lines] == [
        ("no trial yet", 7, None),
        ("driving 3", 7, "abc"),
        ("not a session's", None, None),
    ]
    assert lines[1]["level"] == "WARNING" and lines[1]["ts"].endswith("Z") and lines[1]["process"] == "web"


def test_text_lines_name_the_session_and_the_level_comes_from_the_environment(monkeypatch, capsys) -> None:
    monkeypatch.setenv("TGLD_LOG_LEVEL", "WARNING")
    monkeypatch.setenv("TGLD_LOG_FORMAT", "text")
    configure_logging(log_config_from_env())
    log = session_logger(logging.getLogger("server.test"), 4, lambda: "t1")
    log.info("hidden")
    log.warning("shown")
    (line,) = capsys.readouterr().err.splitlines()
    assert line.endswith("WARNING server.test [session 4 trial t1]: shown")
    assert log_config_from_env(verbose=True).level == "DEBUG"


def test_alembic_set_up_lines_are_held_back_unless_debug(capsys) -> None:
    configure_logging(LogConfig(level="INFO"))
    logging.getLogger("alembic.runtime.plugins").info("setup plugin x")
    assert capsys.readouterr().err == ""
    configure_logging(LogConfig(level="DEBUG"))
    logging.getLogger("alembic.runtime.plugins").info("setup plugin x")
    assert "setup plugin x" in capsys.readouterr().err


def test_a_bad_level_is_refused(monkeypatch) -> None:
    from pydantic import ValidationError

    monkeypatch.setenv("TGLD_LOG_LEVEL", "LOUD")
    with pytest.raises(ValidationError):
        log_config_from_env()


def test_the_lab_draft_notice_is_given_once_per_process(capsys) -> None:
    import questionnaires.protocol as qp
    from questionnaires import load_protocol

    configure_logging(LogConfig(level="INFO"))
    qp._DRAFT_NOTICES_GIVEN.clear()
    for _ in range(3):
        load_protocol()
    err = capsys.readouterr().err
    assert err.count("lab-draft") == 1 and "is a lab draft" not in err
