"""``tgld session``, ``tgld export`` and the settings they read."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from pydantic import ValidationError
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from server.cli import main
from server.models import Participant, SessionRow, Study
from server.settings import Settings


@pytest.fixture
def env_db(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    monkeypatch.setenv("TGLD_DATABASE_URL", url)
    monkeypatch.delenv("TGLD_ADMIN_PASSWORD", raising=False)
    return url


def test_session_create_prints_the_link_and_stores_the_session(env_db: str, capsys) -> None:
    assert main(["session", "create", "--participant", "P042", "--study", "pilot"]) == 0
    link = capsys.readouterr().out.strip()
    assert link.startswith("http://127.0.0.1:8000/p/")
    token = link.rsplit("/", 1)[1]
    eng = create_engine(env_db)
    with Session(eng) as db:
        row = db.scalar(select(SessionRow).where(SessionRow.token == token))
        assert row is not None and row.phase == "questionnaire" and row.current_step == 0
        assert row.participant_index == 0 and row.protocol_id == "default" and len(row.steps) == 17
        assert db.get(Participant, row.participant_id).code == "P042"
        assert db.get(Study, row.study_id).name == "pilot"
    eng.dispose()
    assert main(["session", "list"]) == 0
    assert token in capsys.readouterr().out


def test_session_create_refuses_a_bad_code(env_db: str, capsys) -> None:
    assert main(["session", "create", "--participant", "no spaces"]) == 2
    assert "invalid participant code" in capsys.readouterr().err


def test_export_writes_every_table_with_its_dictionary(env_db: str, tmp_path: Path, capsys) -> None:
    from server import export

    assert main(["session", "create", "--participant", "P1"]) == 0
    out = tmp_path / "out"
    assert main(["export", "--out", str(out)]) == 0
    with (out / "dictionary.csv").open() as f:
        described = {(r["table"], r["column"]) for r in csv.DictReader(f)}
    for name in export.TABLES:
        with (out / f"{name}.csv").open() as f:
            header = next(csv.reader(f))
        assert {(name, c) for c in header} <= described, name
    with (out / "sessions.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["participant"] for r in rows] == ["P1"]


@pytest.mark.parametrize("pw", ["changeme", "password", "short"])
def test_settings_refuse_placeholder_or_short_admin_password(pw: str) -> None:
    with pytest.raises(ValidationError, match="TGLD_ADMIN_PASSWORD"):
        Settings(_env_file=None, admin_password=pw)


def test_settings_read_tgld_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TGLD_PORT", "9123")
    monkeypatch.setenv("TGLD_SIM_HZ", "120")
    s = Settings(_env_file=None)
    assert s.port == 9123 and s.sim_hz == 120.0 and s.host == "127.0.0.1"
    with pytest.raises(ValidationError):
        Settings(_env_file=None, flush_interval_s=2.0)


def test_session_create_refuses_a_protocol_with_an_unknown_condition(env_db: str, make_protocol, capsys) -> None:
    bad = make_protocol("bad.yaml", conditions=["tgld", "magic"])
    assert main(["session", "--protocol", str(bad), "create", "--participant", "P1"]) == 2
    err = capsys.readouterr().err
    assert "unknown condition" in err and "magic" in err and "tgld" in err


@pytest.mark.parametrize(
    "argv",
    [
        ["session", "create", "--participant", "P7", "--database-url", "{url}"],
        ["session", "--database-url", "{url}", "create", "--participant", "P7"],
        ["-v", "session", "create", "--participant", "P7", "--database-url", "{url}"],
        ["session", "create", "-v", "--database-url", "{url}", "--participant", "P7"],
    ],
)
def test_every_option_works_in_any_position(argv: list[str], tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.delenv("TGLD_DATABASE_URL", raising=False)
    url = f"sqlite:///{tmp_path / 'pos.db'}"
    assert main([a.format(url=url) for a in argv]) == 0
    token = capsys.readouterr().out.strip().rsplit("/", 1)[1]
    eng = create_engine(url)
    with Session(eng) as db:
        assert db.scalar(select(SessionRow.token)) == token
    eng.dispose()


def test_an_option_given_before_the_subcommand_is_not_reset_after_it() -> None:
    from server.cli import build_parser

    args = build_parser().parse_args(["session", "--database-url", "sqlite://", "list"])
    assert args.database_url == "sqlite://"
    args = build_parser().parse_args(["-v", "bench", "sim"])
    assert args.verbose is True
    assert build_parser().parse_args(["session", "list"]).verbose is False
