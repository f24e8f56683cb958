"""The study protocol through the API on an isolated DB: steps, answers, scores, gamma, trust groups, resume."""

from __future__ import annotations

import csv
import dataclasses
import io
import json

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from server.app import create_app
from server.clock import FakeClock
from server.models import Response, SessionRow, Trial
from tests.server.conftest import ADMIN_PASSWORD
from tests.server.helpers import admin_auth, db_session, until_pong

AUTH = admin_auth("admin", ADMIN_PASSWORD)
CONSENT = {"agree": True}
DEMOGRAPHICS = {"age_years": 34, "gender": "female", "years_licensed": "12.5", "annual_mileage_km": 15000}
DBQ_LOW = {"horn_annoyance": 1, "anger_chase": 2, "anger_hostility": 1}
DBQ_HIGH = {"horn_annoyance": 5, "anger_chase": 4, "anger_hostility": 6}
# The worked example of docs/questionnaires.md: items 1-5 reverse-scored.
JIAN_PATTERN = dict(zip([f"q{i:02d}" for i in range(1, 13)], [2, 1, 3, 2, 1, 6, 5, 6, 7, 6, 5, 4], strict=True))
JIAN_LOW = {f"q{i:02d}": (6 if i <= 5 else 2) for i in range(1, 13)}


def _new(client: TestClient, code: str = "P001", study: str = "pilot") -> str:
    r = client.post("/api/admin/sessions", json={"participant_code": code, "study": study}, auth=AUTH)
    assert r.status_code == 201, r.text
    return r.json()["token"]


def _post(client: TestClient, token: str, index: int, answers) -> object:
    return client.post(f"/api/p/{token}/steps/{index}/answers", json={"answers": answers})


def _step(client: TestClient, token: str) -> dict:
    r = client.get(f"/api/p/{token}/step")
    assert r.status_code == 200, r.text
    return r.json()


def _pages(client: TestClient, token: str, dbq: dict = DBQ_LOW) -> None:
    for i, answers in enumerate((CONSENT, DEMOGRAPHICS, dbq)):
        assert _post(client, token, i, answers).status_code == 200


def _drive(client: TestClient, ws, token: str) -> None:
    """Run the current drive step to its end on the fake clock (the scenario's 1 s timeout)."""
    rt = client.app.state.tgld.manager.get(token)
    if rt.phase == "trial_end":
        ws.send_text(json.dumps({"type": "next"}))
    ws.send_text(json.dumps({"type": "ready"}))
    until_pong(ws, "drive")
    assert rt.phase == "driving"
    rt.run(until_s=rt.clock.now() + 30.0)
    assert rt.phase != "driving" and rt.phase != "pull_over"


@pytest.fixture
def quick_client(settings, monkeypatch):
    """The app with 1 s drives, so a whole session runs on the fake clock in a few seconds."""
    from server import startup as app_module

    real = app_module.load_settings_scenario
    monkeypatch.setattr(app_module, "load_settings_scenario", lambda s: dataclasses.replace(real(s), timeout_s=1.0))
    app = create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app) as c:
        yield c


def test_the_questionnaire_step_serves_the_instrument_definition(client: TestClient) -> None:
    token = _new(client)
    step = _step(client, token)
    assert step["kind"] == "consent" and step["index"] == 0 and step["n_steps"] == 9
    assert step["instrument"]["id"] == "consent" and step["instrument"]["items"][0]["type"] == "checkbox"
    _post(client, token, 0, CONSENT)
    _post(client, token, 1, DEMOGRAPHICS)
    dbq = _step(client, token)["instrument"]
    assert dbq["id"] == "dbq_aggressive_violations" and dbq["scale"]["points"] == 6
    assert dbq["scale"]["anchors"]["1"] == "never" and {i["type"] for i in dbq["items"]} == {"likert"}
    assert "condition" not in json.dumps(_step(client, token))


@pytest.mark.parametrize(
    ("answers", "expected"),
    [
        ({"age_years": 34, "gender": "female", "years_licensed": 3}, {"annual_mileage_km": "needs an answer"}),
        ({**DEMOGRAPHICS, "age_years": 12}, {"age_years": "16 to 100"}),
        ({**DEMOGRAPHICS, "age_years": "abc"}, {"age_years": "digits only"}),
        ({**DEMOGRAPHICS, "gender": "robot"}, {"gender": "one of the options"}),
        ({**DEMOGRAPHICS, "annual_mileage_km": "20,000"}, {"annual_mileage_km": ""}),
        ({**DEMOGRAPHICS, "shoe_size": 44}, {"shoe_size": "not a question"}),
        ("not an object", {"_form": ""}),
    ],
)
def test_a_bad_answer_gets_a_422_with_a_message_per_item_and_nothing_is_stored(
    client: TestClient, answers, expected: dict
) -> None:
    token = _new(client)
    _post(client, token, 0, CONSENT)
    r = _post(client, token, 1, answers)
    assert r.status_code == 422, r.text
    errors = r.json()["errors"]
    assert set(errors) == set(expected)
    for item, fragment in expected.items():
        assert fragment.lower() in errors[item].lower() and errors[item]
    with db_session(client) as db:
        assert db.scalar(select(func.count()).select_from(Response)) == 1, "only the consent"
        assert db.scalar(select(SessionRow.current_step)) == 1, "still on demographics"
    assert _step(client, token)["kind"] == "questionnaire"


def test_malformed_bodies_are_refused_per_form(client: TestClient) -> None:
    token = _new(client)
    for body in (b"{not json", b"[]", b'{"agree": true}'):
        r = client.post(f"/api/p/{token}/steps/0/answers", content=body, headers={"content-type": "application/json"})
        assert r.status_code == 422 and "_form" in r.json()["errors"], body
    r = _post(client, token, 0, {"agree": False})
    assert r.status_code == 422 and "tick" in r.json()["errors"]["agree"]


def test_a_repeated_submission_is_idempotent(client: TestClient) -> None:
    token = _new(client)
    first = _post(client, token, 0, CONSENT)
    again = _post(client, token, 0, {"agree": "on"})  # the same answer as a form would send it
    assert first.status_code == again.status_code == 200
    assert first.json() == again.json()
    changed = _post(client, token, 0, {"agree": True, "extra": 1})
    assert changed.status_code == 422
    with db_session(client) as db:
        (resp,) = db.scalars(select(Response)).all()
        assert resp.id == first.json()["response_id"] and resp.answers == {"agree": True}
        assert db.scalar(select(SessionRow.current_step)) == 1


def test_changing_an_answered_page_or_skipping_ahead_is_refused(client: TestClient) -> None:
    token = _new(client)
    _pages(client, token)
    r = _post(client, token, 2, DBQ_HIGH)
    assert r.status_code == 409 and "already answered" in r.json()["detail"]
    token2 = _new(client, "P002")
    r = _post(client, token2, 1, DEMOGRAPHICS)
    assert r.status_code == 409 and "not the current page" in r.json()["detail"]
    assert _post(client, token2, 3, CONSENT).status_code == 409, "a drive step takes no answers"
    assert _post(client, token2, 99, CONSENT).status_code == 404


def test_counterbalancing_alternates_across_participants_of_a_study(client: TestClient) -> None:
    tokens = [_new(client, f"P{i:03d}") for i in range(4)]
    other = _new(client, "X001", study="other")
    with db_session(client) as db:
        rows = {r.token: r for r in db.scalars(select(SessionRow))}
    assert [rows[t].participant_index for t in tokens] == [0, 1, 2, 3]
    assert [rows[t].condition_order for t in tokens] == [["tgld", "baseline"], ["baseline", "tgld"]] * 2
    assert rows[other].participant_index == 0, "indices count per study"
    for t in tokens:
        conds = [s["condition"] for s in rows[t].steps if s["kind"] == "trial"]
        assert conds == rows[t].condition_order
        assert rows[t].protocol_id == "default" and json.loads(rows[t].protocol_snapshot)["id"] == "default"


def test_the_protocol_snapshot_keeps_running_sessions_steps(client: TestClient, settings) -> None:
    token = _new(client)
    settings.protocol_path.write_text(
        settings.protocol_path.read_text().replace("trials_per_condition: 1", "trials_per_condition: 3")
    )
    app2 = create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app2) as c2:
        assert _step(c2, token)["n_steps"] == 9, "the old session keeps its snapshot"
        # A study keeps the protocol it was made with (issue 13): its new sessions follow its snapshot,
        # and a new study follows the edited file.
        assert _step(c2, _new(c2, "P002"))["n_steps"] == 9, "a new session of the study follows its snapshot"
        assert _step(c2, _new(c2, "P003", study="edited"))["n_steps"] == 17, "a new study follows the edited file"


@pytest.mark.parametrize(("dbq", "gamma", "label"), [(DBQ_LOW, 0.3, "defensive"), (DBQ_HIGH, 0.7, "aggressive")])
def test_gamma_is_set_from_the_aggressive_driving_scale(client: TestClient, dbq, gamma, label) -> None:
    token = _new(client)
    _pages(client, token, dbq)
    with db_session(client) as db:
        row = db.scalar(select(SessionRow))
        assert (row.gamma_scale, row.gamma, row.gamma_source, row.style_label) == (gamma, gamma, "scale", label)
        resp = db.scalar(select(Response).where(Response.step_index == 2))
        assert resp.scores["normalised"] == pytest.approx((sum(dbq.values()) / 3 - 1) / 5)


def test_a_whole_session_scores_trust_groups_and_exports_analysis_groups(quick_client: TestClient) -> None:
    c = quick_client
    token = _new(c)
    _pages(c, token, DBQ_HIGH)
    with c.websocket_connect(f"/ws/p/{token}") as ws:
        ws.receive_json()
        _drive(c, ws, token)  # practice
        assert _step(c, token)["kind"] == "trial"
        _drive(c, ws, token)
        step = _step(c, token)
        assert step["kind"] == "questionnaire" and step["instrument"]["id"] == "jian_trust"
        assert step["instrument"]["scale"]["points"] == 7 and len(step["instrument"]["items"]) == 12
        assert _post(c, token, step["index"], JIAN_PATTERN).status_code == 200
        _drive(c, ws, token)
        step = _step(c, token)
        assert _post(c, token, step["index"], JIAN_LOW).status_code == 200
        end = _step(c, token)
        assert end["kind"] == "end" and "Thank you" in end["message"]
        assert c.get(f"/api/p/{token}/state").json()["phase"] == "done"
    with db_session(c) as db:
        row = db.scalar(select(SessionRow))
        trials = db.scalars(select(Trial).order_by(Trial.step_index)).all()
        assert [(t.kind, t.condition) for t in trials] == [
            ("practice", "gap_acceptance"),
            ("trial", "tgld"),
            ("trial", "baseline"),
        ]
        # The practice drive's gamma (1 s of a passive driver) drives the trials and is recorded beside the scale's.
        assert row.gamma_scale == 0.7 and row.gamma_refined in (0.3, 0.5, 0.7) and row.gamma_source == "practice"
        assert trials[0].gamma == 0.7 and trials[0].gamma_source == "scale"
        assert all(t.gamma == row.gamma_refined and t.gamma_source == "practice" for t in trials[1:])
        jian = db.scalars(
            select(Response).where(Response.instrument == "jian_trust").order_by(Response.step_index)
        ).all()
        assert [r.trial_id for r in jian] == [trials[1].id, trials[2].id]
        s = jian[0].scores
        assert s["total"] == pytest.approx(70 / 12) and s["normalised"] == pytest.approx((70 / 12 - 1) / 6)
        assert s["subscales"]["trust"] == pytest.approx(39 / 7) and s["subscales"]["distrust"] == pytest.approx(1.8)
        assert (trials[1].trust_group, trials[2].trust_group) == ("high", "low")
        assert trials[2].trust_score_normalised == pytest.approx(1 / 6), "reversed 6s and plain 2s: a mean of 2"
        label = row.style_label
    text = c.get("/api/admin/export/trials.csv", auth=AUTH).text
    rows = list(csv.DictReader(io.StringIO(text)))
    letter = {"defensive": "D", "normal": "N", "aggressive": "A"}[label]
    assert [r["group"] for r in rows] == ["", f"{letter}-H", f"{letter}-L"], "simulate's group codes"
    assert [r["trust_group"] for r in rows] == ["", "H", "L"]
    assert [r["style"] for r in rows][1:] == [letter, letter]
    assert [r["trial"] for r in rows] == ["", "0", "0"], "practice has no trial number; one trial per block"
    resp = list(csv.DictReader(io.StringIO(c.get("/api/admin/export/responses.csv", auth=AUTH).text)))
    names = {r["name"] for r in resp if r["kind"] == "score" and r["instrument"] == "jian_trust"}
    assert {"total", "normalised", "subscale:trust", "subscale:distrust"} <= names


def test_a_reload_resumes_at_the_current_step(quick_client: TestClient) -> None:
    c = quick_client
    token = _new(c)
    _pages(c, token)
    with c.websocket_connect(f"/ws/p/{token}") as ws:
        ws.receive_json()
        _drive(c, ws, token)
        _drive(c, ws, token)
    # The page is closed mid-questionnaire; the link opens the same questionnaire again.
    step = _step(c, token)
    assert step["kind"] == "questionnaire" and step["key"] == "trial:b1:t1:jian_trust"
    assert c.get(f"/api/p/{token}/state").json()["phase"] == "questionnaire"
    assert c.get(f"/p/{token}").status_code == 200
    assert _post(c, token, step["index"], JIAN_PATTERN).status_code == 200
    assert _step(c, token)["kind"] == "trial"


def test_the_state_and_websocket_never_name_the_condition(quick_client: TestClient) -> None:
    c = quick_client
    token = _new(c)
    _pages(c, token)
    with c.websocket_connect(f"/ws/p/{token}") as ws:
        msgs = [ws.receive_json()]
        ws.send_text(json.dumps({"type": "ready"}))
        msgs += until_pong(ws, "b")
        c.app.state.tgld.manager.get(token).run(until_s=0.5)
        msgs += until_pong(ws, "c")
    text = json.dumps(msgs) + c.get(f"/api/p/{token}/state").text + c.get(f"/api/p/{token}/step").text
    for word in ("gap_acceptance", "tgld", "baseline", "condition", "controller"):
        assert word not in text, word


def test_startup_refuses_a_protocol_with_an_unknown_condition(settings, make_protocol) -> None:
    from server.errors import SettingsError

    bad = settings.model_copy(update={"protocol_path": make_protocol("bad.yaml", conditions=["tgld", "magic"])})
    with pytest.raises(SettingsError, match="unknown condition.*magic"), TestClient(create_app(bad)):
        pass


def test_startup_fails_loudly_without_trust_weights(settings, monkeypatch) -> None:
    import tgld.trust as trust
    from server.errors import SettingsError
    from tgld.errors import ModelWeightsError

    def missing(*_a, **_k):
        raise ModelWeightsError("predictor weights: file not found")

    monkeypatch.setattr(trust, "load_predictor", missing)
    lstm = settings.model_copy(update={"trust_model": "mc_lstm"})
    with pytest.raises(SettingsError, match="TGLD_TRUST_MODEL=mc_lstm.*file not found"), TestClient(create_app(lstm)):
        pass


def test_migration_0002_gives_old_sessions_their_index_by_creation_order(tmp_path) -> None:
    from alembic import command
    from sqlalchemy import text

    from server.db import alembic_config, make_engine, upgrade_head

    eng = make_engine(f"sqlite:///{tmp_path / 'old.db'}")
    cfg = alembic_config(str(eng.url))
    with eng.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0001")
    with eng.begin() as conn:
        conn.execute(
            text("INSERT INTO studies (id, name, created_at) VALUES (1, 'a', '2026-01-01'), (2, 'b', '2026-01-01')")
        )
        conn.execute(
            text(
                "INSERT INTO participants (id, study_id, code, created_at) VALUES (1, 1, 'P1', '2026-01-01'), "
                "(2, 2, 'P2', '2026-01-01')"
            )
        )
        for sid, study in ((1, 1), (2, 2), (3, 1)):
            conn.execute(
                text(
                    "INSERT INTO sessions (id, token, participant_id, study_id, condition_order, gamma, phase, current_step,"
                    " created_at, updated_at) VALUES (:id, :tok, :p, :s, '[]', 0.5, 'ready', 0, '2026-01-01', '2026-01-01')"
                ),
                {"id": sid, "tok": f"t{sid}", "p": study, "s": study},
            )
    upgrade_head(eng)
    with eng.connect() as conn:
        got = conn.execute(text("SELECT id, participant_index, gamma_source FROM sessions ORDER BY id")).all()
    assert [tuple(r) for r in got] == [(1, 0, "default"), (2, 0, "default"), (3, 1, "default")]
    eng.dispose()


@pytest.mark.parametrize(("policy", "step", "phase"), [("repeat", 3, "ready"), ("continue", 4, "trial_end")])
def test_after_a_crash_the_interrupted_drive_follows_the_policy(settings, make_protocol, policy, step, phase) -> None:
    from server.db import make_engine, make_sessionmaker, session_scope

    s = settings.model_copy(update={"protocol_path": make_protocol(f"{policy}.yaml", policy=policy)})
    app = create_app(s, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app) as c:
        token = _new(c)
        _pages(c, token)
        with c.websocket_connect(f"/ws/p/{token}") as ws:
            ws.receive_json()
            ws.send_text(json.dumps({"type": "ready"}))
            until_pong(ws, "r")
            c.app.state.tgld.manager.get(token).run(until_s=0.5)
            c.app.state.tgld.writer.flush()
            eng = make_engine(s.database_url)
            # What a crash leaves: the trial running, the session driving (a clean stop would have fixed both).
            with eng.connect() as conn:
                snapshot = {r.id: (r.status, r.attempt) for r in conn.execute(select(Trial))}
            assert list(snapshot.values()) == [("running", 1)]
    with session_scope(make_sessionmaker(eng)) as db:
        trial = db.scalar(select(Trial))
        trial.status, trial.end_reason = "running", None
        db.scalar(select(SessionRow)).phase = "driving"
        db.scalar(select(SessionRow)).current_step = 3
    app2 = create_app(s, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app2) as c2:
        state = c2.get(f"/api/p/{token}/state").json()
        assert (state["step_index"], state["phase"]) == (step, phase)
    with session_scope(make_sessionmaker(eng)) as db:
        assert db.scalar(select(Trial)).status == "interrupted"
    eng.dispose()


def test_two_sessions_created_at_once_never_share_a_participant_index(engine, monkeypatch) -> None:
    from questionnaires import load_protocol
    from server import study
    from server.db import make_sessionmaker, session_scope

    protocol = load_protocol()
    factory = make_sessionmaker(engine)
    with session_scope(factory) as db:
        study.create_session(db=db, participant_code="A", study_name="s", protocol=protocol, default_gamma=0.5)
    with session_scope(factory) as db:
        real = db.scalar
        stale = iter([0])  # the first count was read before the other session's commit

        def scalar(stmt, *a, **k):
            if "count(" in str(stmt).lower():
                nxt = next(stale, None)
                if nxt is not None:
                    return nxt
            return real(stmt, *a, **k)

        monkeypatch.setattr(db, "scalar", scalar)
        b = study.create_session(db=db, participant_code="B", study_name="s", protocol=protocol, default_gamma=0.5)
        assert b.participant_index == 1 and b.condition_order == ["baseline", "tgld"]
    with factory() as db:
        assert sorted(db.scalars(select(SessionRow.participant_index))) == [0, 1]
