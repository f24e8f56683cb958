"""Studies, participants in bulk, link sheets, the live monitor and steering (issue 13), on a real SQLite
file per test, with session loops stepped by the test on a fake clock."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text
from sqlalchemy.exc import IntegrityError

from server.app import create_app
from server.models import AuditEntry, EventRow, InputMessage, Participant, Sample, SessionRow, Study, Trial
from tests.server.helpers import admin_auth, db_session, until_pong

AUTH = admin_auth()
CONSENT = {"agree": True}
DEMOGRAPHICS = {"age_years": 34, "gender": "female", "years_licensed": "12.5", "annual_mileage_km": 15000}
DBQ_LOW = {"horn_annoyance": 1, "anger_chase": 2, "anger_hostility": 1}


def _study(client: TestClient, name: str = "pilot", **kw) -> dict:
    r = client.post("/api/admin/studies", json={"name": name, **kw}, auth=AUTH)
    assert r.status_code == 201, r.text
    return r.json()


def _bulk(client: TestClient, study_id: int, **body) -> dict:
    r = client.post(f"/api/admin/studies/{study_id}/participants", json=body, auth=AUTH)
    assert r.status_code == 201, r.text
    return r.json()


def _steer(client: TestClient, session_id: int, action: str):
    return client.post(f"/api/admin/sessions/{session_id}/steer", json={"action": action}, auth=AUTH)


def _to_first_drive(client: TestClient, token: str) -> None:
    for i, answers in enumerate((CONSENT, DEMOGRAPHICS, DBQ_LOW)):
        r = client.post(f"/api/p/{token}/steps/{i}/answers", json={"answers": answers})
        assert r.status_code == 200, r.text


def _ready(ws) -> list[dict]:
    ws.send_text(json.dumps({"type": "ready"}))
    return until_pong(ws, "ready")


def _state_in(ws, phase: str, max_messages: int = 100) -> dict:
    """The first state pushed in ``phase`` (the pusher sends one on each change and at 5 Hz)."""
    for _ in range(max_messages):
        m = ws.receive_json()
        if m["type"] == "state" and m["phase"] == phase:
            return m
    raise AssertionError(f"no state in phase {phase} within {max_messages} messages")


def _monitor_row(client: TestClient, study_id: int, session_id: int) -> dict:
    r = client.get(f"/api/admin/studies/{study_id}/monitor", auth=AUTH)
    assert r.status_code == 200, r.text
    return next(s for s in r.json()["sessions"] if s["session_id"] == session_id)


# -- studies -----------------------------------------------------------------------------


def test_a_study_is_a_record_with_its_protocol_snapshot(client: TestClient) -> None:
    made = _study(client, "exp1", description="Merging with trust", target_n=36)
    assert made["protocol_id"] == "default" and made["counterbalancing"] == "ab_ba"
    assert made["target_n"] == 36 and made["conditions"] == ["tgld", "baseline"]
    listed = client.get("/api/admin/studies", auth=AUTH).json()
    assert [s["name"] for s in listed] == ["exp1"]
    with db_session(client) as db:
        row = db.scalar(select(Study).where(Study.name == "exp1"))
        assert row is not None and json.loads(row.protocol_snapshot or "{}")["id"] == "default"
    r = client.post("/api/admin/studies", json={"name": "exp1"}, auth=AUTH)
    assert r.status_code == 409 and "exists already" in r.json()["detail"]
    page = client.get(f"/admin/studies/{made['study_id']}", auth=AUTH)
    assert page.status_code == 200 and "study.js" in page.text
    refused = client.get(f"/admin/studies/{made['study_id']}", follow_redirects=False)
    assert refused.status_code == 303 and refused.headers["location"].startswith("/login")
    assert client.get("/admin/studies/999", auth=AUTH).status_code == 404


def test_a_participant_code_has_one_session_per_study(client: TestClient) -> None:
    body = {"participant_code": "P001", "study": "pilot"}
    assert client.post("/api/admin/sessions", json=body, auth=AUTH).status_code == 201
    again = client.post("/api/admin/sessions", json=body, auth=AUTH)
    assert again.status_code == 409, "a repeated code used to get 201 and the other condition order"
    assert "P001" in again.json()["detail"] and "already has a session" in again.json()["detail"]
    other = client.post("/api/admin/sessions", json={"participant_code": "P001", "study": "other"}, auth=AUTH)
    assert other.status_code == 201, "the same code in another study is another participant"
    with db_session(client) as db:
        assert db.scalar(select(text("count(*)")).select_from(SessionRow)) == 2


def test_the_database_refuses_a_second_session_of_a_participant(client: TestClient) -> None:
    client.post("/api/admin/sessions", json={"participant_code": "P001", "study": "pilot"}, auth=AUTH)
    with db_session(client) as db:
        first = db.scalars(select(SessionRow)).one()
        db.add(
            SessionRow(
                token="t2",
                participant_id=first.participant_id,
                study_id=first.study_id,
                condition_order=[],
                gamma=0.5,
                participant_index=1,
            )
        )
        with pytest.raises(IntegrityError):
            db.flush()


# -- bulk --------------------------------------------------------------------------------


def test_bulk_sessions_from_a_pattern_and_their_links(client: TestClient) -> None:
    st = _study(client)
    made = _bulk(client, st["study_id"], pattern="P{n:03d}", count=3)
    assert [s["participant_code"] for s in made["sessions"]] == ["P001", "P002", "P003"]
    assert [s["condition_order"] for s in made["sessions"]] == [
        ["tgld", "baseline"],
        ["baseline", "tgld"],
        ["tgld", "baseline"],
    ]
    ids = ",".join(str(s["session_id"]) for s in made["sessions"][:2])
    r = client.get(f"/api/admin/studies/{st['study_id']}/links.csv", params={"ids": ids}, auth=AUTH)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert [x["participant_code"] for x in rows] == ["P001", "P002"]
    assert rows[0]["url"] == made["sessions"][0]["url"] and rows[0]["url"].startswith("http")
    sheet = client.get(f"/api/admin/studies/{st['study_id']}/links.html", auth=AUTH)
    assert sheet.status_code == 200
    assert sheet.text.count("<svg") == 3 and "P003" in sheet.text and made["sessions"][2]["url"] in sheet.text
    for s in made["sessions"]:  # every link opens its session
        assert client.get(f"/api/p/{s['link'].split('/')[-1]}/state").status_code == 200


def test_bulk_from_a_pasted_list_is_all_or_nothing(client: TestClient) -> None:
    st = _study(client)
    _bulk(client, st["study_id"], codes="A1\nA2")
    r = client.post(f"/api/admin/studies/{st['study_id']}/participants", json={"codes": "A3, A2; A4"}, auth=AUTH)
    assert r.status_code == 409 and "A2" in r.json()["detail"] and "nothing was created" in r.json()["detail"]
    with db_session(client) as db:
        assert sorted(db.scalars(select(Participant.code))) == ["A1", "A2"], "A3 was not made either"


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ({"codes": "B1\nB1"}, "more than once"),
        ({"codes": "=cmd"}, "not a valid participant code"),
        ({"pattern": "P{n:03d}"}, "needs a count"),
        ({"pattern": "P", "count": 2}, "exactly one {n}"),
        ({"pattern": "P{x}", "count": 2}, "exactly one {n}"),
        ({"pattern": "P{n:03d}", "count": 2, "codes": "A"}, "either"),
        ({"codes": " \n "}, "no codes"),
    ],
)
def test_bulk_refuses_bad_codes_with_a_readable_message(client: TestClient, body: dict, needle: str) -> None:
    st = _study(client)
    r = client.post(f"/api/admin/studies/{st['study_id']}/participants", json=body, auth=AUTH)
    assert r.status_code == 422 and isinstance(r.json()["detail"], str), r.text
    assert needle in r.json()["detail"]


# -- links -------------------------------------------------------------------------------


def test_reissuing_a_link_invalidates_the_old_one(client: TestClient) -> None:
    st = _study(client)
    (s,) = _bulk(client, st["study_id"], codes="R1")["sessions"]
    old = s["link"].split("/")[-1]
    with client.websocket_connect(f"/ws/p/{old}") as ws:
        ws.receive_json()
        r = client.post(f"/api/admin/sessions/{s['session_id']}/reissue", auth=AUTH)
        assert r.status_code == 200, r.text
        last = _state_in(ws, "closed")
        assert "replaced" in last["message"], "the open page is told"
    new = r.json()["link"].split("/")[-1]
    assert new != old
    assert client.get(f"/api/p/{old}/state").status_code == 404
    assert client.get(f"/p/{old}").status_code == 404
    assert client.get(f"/api/p/{new}/state").json()["phase"] == "questionnaire"
    audit = client.get(f"/api/admin/studies/{st['study_id']}/audit", auth=AUTH).json()
    assert (
        audit[0]["action"] == "reissue" and audit[0]["actor"] == "token:tests" and audit[0]["participant_code"] == "R1"
    )


# -- the monitor and steering -------------------------------------------------------------


def test_monitor_shows_a_drive_live_and_steering_interrupts_repeats_and_skips_it(client: TestClient) -> None:
    st = _study(client)
    (s,) = _bulk(client, st["study_id"], codes="D1")["sessions"]
    token, sid = s["link"].split("/")[-1], s["session_id"]
    _to_first_drive(client, token)
    idle = _monitor_row(client, st["study_id"], sid)
    assert idle["phase"] == "ready" and idle["drive_label"] == "Practice drive" and not idle["active"]
    assert idle["time_on_step_s"] is not None and idle["time_on_step_s"] >= 0.0
    manager = client.app.state.tgld.manager
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        ws.receive_json()
        _ready(ws)
        rt = manager.get(token)
        ws.send_text(json.dumps({"type": "input", "held": ["ArrowUp"], "seq": 1}))
        until_pong(ws)
        rt.run(until_s=2.0)
        live = _monitor_row(client, st["study_id"], sid)
        assert live["active"] and live["phase"] == "driving" and live["connections"] == 1
        assert live["speed_mps"] is not None and live["speed_mps"] > 0.0
        assert live["p_j"] is not None and 0.0 <= live["p_j"] <= 1.0
        assert live["missed_deadlines"] == 0 and live["since_last_input_s"] is not None
        pushed = _state_in(ws, "driving")
        assert not {"p_j", "lateness_ms", "missed_deadlines"} & set(pushed), "the participant's page is not sent them"

        assert _steer(client, sid, "repeat").status_code == 409, "nothing to repeat while it drives"
        r = _steer(client, sid, "interrupt")
        assert r.status_code == 200 and r.json()["phase"] == "held", r.text
        held = _state_in(ws, "held")
        assert "researcher has stopped this drive" in held["message"]
        assert _monitor_row(client, st["study_id"], sid)["alerts"] == ["drive interrupted: repeat it or skip it"]
        assert _steer(client, sid, "interrupt").status_code == 409

        assert _steer(client, sid, "repeat").json()["phase"] == "ready"
        _ready(ws)
        assert rt.phase == "driving" and rt.trial.attempt == 2, "the repeat is a new attempt at the step"
        rt.run(until_s=rt.clock.now() + 0.5)
        assert _steer(client, sid, "interrupt").status_code == 200
        r = _steer(client, sid, "skip")
        assert r.status_code == 200 and r.json()["phase"] == "trial_end", "the next step is another drive"
        assert rt.step_index == 4
    with db_session(client) as db:
        trials = db.scalars(select(Trial).where(Trial.session_id == sid).order_by(Trial.attempt)).all()
        assert [(t.attempt, t.status, t.end_reason) for t in trials] == [
            (1, "interrupted", "interrupted by the researcher"),
            (2, "interrupted", "interrupted by the researcher"),
        ]
        kinds = [e.kind for e in db.scalars(select(EventRow).where(EventRow.trial_id == trials[0].id))]
        assert "interrupt" in kinds
        row = db.get(SessionRow, sid)
        assert row is not None and row.current_step == 4 and row.phase == "trial_end"
        actions = [e.action for e in db.scalars(select(AuditEntry).order_by(AuditEntry.id))]
        assert actions == ["create_study", "create_sessions", "interrupt", "repeat", "interrupt", "skip"]


def test_a_held_session_stays_held_when_it_is_loaded_again(client: TestClient) -> None:
    st = _study(client)
    (s,) = _bulk(client, st["study_id"], codes="H1")["sessions"]
    token, sid = s["link"].split("/")[-1], s["session_id"]
    _to_first_drive(client, token)
    manager = client.app.state.tgld.manager
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        ws.receive_json()
        _ready(ws)
        manager.get(token).run(until_s=0.5)
        assert _steer(client, sid, "interrupt").status_code == 200
    manager.retire(token)  # as the idle reaper would
    assert client.get(f"/api/p/{token}/state").json()["phase"] == "held"
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        assert ws.receive_json()["phase"] == "held"
        _ready(ws)
        assert manager.get(token).phase == "held", "a ready page does not restart a held drive"
    assert _steer(client, sid, "skip").json()["phase"] == "trial_end"


def test_closing_a_session_tells_the_page_and_refuses_more_answers(client: TestClient) -> None:
    st = _study(client)
    a, b = _bulk(client, st["study_id"], codes="C1 C2")["sessions"]
    ta = a["link"].split("/")[-1]
    with client.websocket_connect(f"/ws/p/{ta}") as ws:
        ws.receive_json()
        assert _steer(client, a["session_id"], "close").json()["phase"] == "closed"
        last = _state_in(ws, "closed")
        assert "closed this session" in last["message"]
    r = client.post(f"/api/p/{ta}/steps/0/answers", json={"answers": CONSENT})
    assert r.status_code == 409 and "closed" in r.json()["detail"]
    tb = b["link"].split("/")[-1]
    assert _steer(client, b["session_id"], "close").status_code == 200, "a session with no runtime closes too"
    assert client.get(f"/api/p/{tb}/state").json()["phase"] == "closed"
    assert _steer(client, b["session_id"], "close").status_code == 409


def test_only_test_sessions_are_deleted_and_only_with_confirmation(client: TestClient) -> None:
    st = _study(client)
    (real,) = _bulk(client, st["study_id"], codes="S1")["sessions"]
    (test,) = _bulk(client, st["study_id"], codes="T1", is_test=True)["sessions"]
    assert test["is_test"] and not real["is_test"]
    r = client.delete(f"/api/admin/sessions/{real['session_id']}", params={"confirm": "S1"}, auth=AUTH)
    assert r.status_code == 409 and "test session" in r.json()["detail"]
    token = test["link"].split("/")[-1]
    _to_first_drive(client, token)
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        ws.receive_json()
        _ready(ws)
        client.app.state.tgld.manager.get(token).run(until_s=0.5)
        r = client.delete(f"/api/admin/sessions/{test['session_id']}", params={"confirm": "T2"}, auth=AUTH)
        assert r.status_code == 422 and "T1" in r.json()["detail"]
        r = client.delete(f"/api/admin/sessions/{test['session_id']}", params={"confirm": "T1"}, auth=AUTH)
        assert r.status_code == 200, r.text
        last = _state_in(ws, "closed")
        assert "removed this test session" in last["message"]
    with db_session(client) as db:
        assert db.get(SessionRow, test["session_id"]) is None
        assert db.scalars(select(Trial)).all() == [] and db.scalars(select(Sample)).all() == []
        assert db.scalars(select(InputMessage)).all() == []
        assert sorted(db.scalars(select(Participant.code))) == ["S1"]
        last = db.scalars(select(AuditEntry).order_by(AuditEntry.id.desc())).first()
        assert last is not None and last.action == "delete" and last.session_id == test["session_id"]
    assert client.get(f"/api/p/{token}/state").status_code == 404


def test_the_study_page_tallies_completed_participants_per_condition_order(client: TestClient) -> None:
    st = _study(client, target_n=4)
    made = _bulk(client, st["study_id"], pattern="Q{n}", count=3)["sessions"]
    _bulk(client, st["study_id"], codes="QT", is_test=True)
    with db_session(client) as db:
        for s in made[:2]:
            row = db.get(SessionRow, s["session_id"])
            assert row is not None
            row.phase = "done"
        db.commit()
    detail = client.get(f"/api/admin/studies/{st['study_id']}", auth=AUTH).json()
    assert detail["tallies"] == [
        {"condition_order": ["baseline", "tgld"], "sessions": 1, "completed": 1},
        {"condition_order": ["tgld", "baseline"], "sessions": 2, "completed": 1},
    ], "the test session is not counted"
    mon = client.get(f"/api/admin/studies/{st['study_id']}/monitor", auth=AUTH).json()
    assert mon["completed"] == 2 and mon["target_n"] == 4 and len(mon["sessions"]) == 4


def test_monitor_alerts() -> None:
    from server.monitor import session_alerts

    assert session_alerts(phase="paused", dead=None, snapshot={}, tick_period_ms=20.0, since_input_s=None) == [
        "drive paused: the participant's page lost its connection"
    ]
    assert session_alerts(phase="ready", dead="exit code -9", snapshot=None, tick_period_ms=20.0, since_input_s=None)
    late = {"lateness_ms": 6.0, "missed_deadlines": 2}
    got = session_alerts(phase="driving", dead=None, snapshot=late, tick_period_ms=20.0, since_input_s=9.0)
    assert [a.split(":")[0].split(" ")[0] for a in got] == ["ticks", "2", "no"]
    calm = {"lateness_ms": 1.0, "missed_deadlines": 0}
    assert session_alerts(phase="driving", dead=None, snapshot=calm, tick_period_ms=20.0, since_input_s=0.1) == []


# -- migration 0004 ----------------------------------------------------------------------


def test_migration_makes_existing_studies_records_and_splits_repeated_codes(tmp_path: Path) -> None:
    from alembic import command

    from questionnaires import load_protocol
    from server.db import alembic_config, make_engine, upgrade_head

    eng = make_engine(f"sqlite:///{tmp_path / 'old.db'}")
    cfg = alembic_config(eng.url.render_as_string(hide_password=False))
    with eng.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0003")
    snap = load_protocol().model_dump_json()
    with eng.begin() as conn:
        conn.execute(text("INSERT INTO studies (id, name, is_demo, created_at) VALUES (1, 'old', 0, '2026-01-01')"))
        conn.execute(
            text("INSERT INTO participants (id, study_id, code, created_at) VALUES (1, 1, 'P1', '2026-01-01')")
        )
        conn.execute(
            text("INSERT INTO participants (id, study_id, code, created_at) VALUES (2, 1, 'P1-2', '2026-01-01')")
        )
        for sid, pid, idx in ((1, 1, 0), (2, 1, 1), (3, 2, 2), (4, 1, 3)):
            conn.execute(
                text(
                    "INSERT INTO sessions (id, token, participant_id, study_id, condition_order, gamma, phase, "
                    "current_step, participant_index, protocol_snapshot, gamma_source, created_at, updated_at) "
                    "VALUES (:i, :t, :p, 1, '[]', 0.5, 'questionnaire', 0, :x, :s, 'default', '2026-01-01', "
                    "'2026-01-02')"
                ),
                {"i": sid, "t": f"tok{sid}", "p": pid, "x": idx, "s": snap},
            )
    upgrade_head(eng)
    with eng.connect() as conn:
        codes = dict(
            conn.execute(
                text("SELECT s.id, p.code FROM sessions s JOIN participants p ON p.id = s.participant_id")
            ).all()
        )
        study = conn.execute(text("SELECT protocol_id, counterbalancing, protocol_snapshot FROM studies")).one()
        started = conn.execute(text("SELECT step_started_at FROM sessions WHERE id = 1")).scalar_one()
    assert codes == {1: "P1", 2: "P1-3", 3: "P1-2", 4: "P1-4"}, "nothing lost; the first session keeps the code"
    assert study[0] == "default" and study[1] == "ab_ba" and study[2] == snap
    assert started is not None
    eng.dispose()


def test_the_export_leaves_test_sessions_out_unless_demo_data_is_asked_for(client: TestClient) -> None:
    st = _study(client)
    _bulk(client, st["study_id"], codes="E1")
    _bulk(client, st["study_id"], codes="ET", is_test=True)
    plain = client.get("/api/admin/export/sessions.csv", auth=AUTH).text
    assert "E1" in plain and "ET" not in plain
    assert "ET" in client.get("/api/admin/export/sessions.csv?include_demo=true", auth=AUTH).text


def _wait_state(ws, predicate, what: str, deadline_s: float = 120.0) -> dict:
    import time

    t_end = time.monotonic() + deadline_s
    while time.monotonic() < t_end:
        m = ws.receive_json()
        if m.get("type") == "state" and predicate(m):
            return m
    raise AssertionError(f"no state with {what} within {deadline_s} s")


def test_steering_reaches_a_session_in_a_worker_process(settings) -> None:
    """The steering call goes over the worker's pipe; the monitor reads the worker's published snapshot."""
    app = create_app(settings.model_copy(update={"session_workers": "process", "worker_spares": 0}))
    with TestClient(app) as client:
        st = _study(client, "w")
        (s,) = _bulk(client, st["study_id"], codes="W1")["sessions"]
        token, sid = s["link"].split("/")[-1], s["session_id"]
        with client.websocket_connect(f"/ws/p/{token}") as ws:
            _to_first_drive(client, token)
            until_pong(ws)
            ws.send_text(json.dumps({"type": "ready"}))
            _wait_state(ws, lambda m: m["phase"] == "driving", "phase driving")
            ws.send_text(json.dumps({"type": "input", "held": ["ArrowUp"], "seq": 1}))
            _wait_state(ws, lambda m: (m["t_s"] or 0.0) > 0.5, "half a second of driving")
            row = _monitor_row(client, st["study_id"], sid)
            assert row["active"] and row["phase"] == "driving" and row["missed_deadlines"] is not None
            assert _steer(client, sid, "interrupt").json()["phase"] == "held"
            held = _wait_state(ws, lambda m: m["phase"] == "held", "phase held")
            assert "researcher has stopped this drive" in held["message"]
            r = client.post(f"/api/admin/sessions/{sid}/reissue", auth=AUTH)
            assert r.status_code == 200, r.text
        new = r.json()["link"].split("/")[-1]
        assert client.get(f"/api/p/{token}/state").status_code == 404
        assert client.get(f"/api/p/{new}/state").json()["phase"] == "held", "the new link keeps the held drive"


def test_reissuing_during_a_drive_interrupts_it_and_the_new_link_goes_on(client: TestClient) -> None:
    st = _study(client)
    (s,) = _bulk(client, st["study_id"], codes="RD")["sessions"]
    token, sid = s["link"].split("/")[-1], s["session_id"]
    _to_first_drive(client, token)
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        ws.receive_json()
        _ready(ws)
        client.app.state.tgld.manager.get(token).run(until_s=0.5)
        r = client.post(f"/api/admin/sessions/{sid}/reissue", auth=AUTH)
        assert r.status_code == 200, r.text
        assert "replaced" in _state_in(ws, "closed")["message"]
    new = r.json()["link"].split("/")[-1]
    state = client.get(f"/api/p/{new}/state").json()
    assert state["phase"] == "ready" and state["step_index"] == 3, "the protocol's policy: repeat the drive"
    with db_session(client) as db:
        (trial,) = db.scalars(select(Trial).where(Trial.session_id == sid)).all()
        assert trial.status == "interrupted" and trial.end_reason == "link replaced by the researcher"


def test_the_monitor_alerts_when_the_database_writer_is_down(client: TestClient) -> None:
    st = _study(client)
    url = f"/api/admin/studies/{st['study_id']}/monitor"
    assert client.get(url, auth=AUTH).json()["alerts"] == []
    client.app.state.tgld.writer.stop()  # its thread ends: nothing buffered from now on is written
    alerts = client.get(url, auth=AUTH).json()["alerts"]
    assert len(alerts) == 1 and "writer thread(s) not running" in alerts[0]
