"""The HTTP and websocket API on an isolated DB, with session loops stepped by the test on a fake clock."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session
from starlette.websockets import WebSocketDisconnect

from server.app import create_app
from server.clock import FakeClock
from server.models import EventRow, InputMessage, Sample, SessionRow, Trial
from tests.server.conftest import ADMIN_PASSWORD
from tests.server.helpers import admin_auth, db_session, until_pong

AUTH = admin_auth("admin", ADMIN_PASSWORD)


def _new_session(client: TestClient, code: str = "P001") -> dict:
    r = client.post("/api/admin/sessions", json={"participant_code": code, "study": "pilot"}, auth=AUTH)
    assert r.status_code == 201, r.text
    return r.json()


CONSENT = {"agree": True}
DEMOGRAPHICS = {"age_years": 34, "gender": "female", "years_licensed": "12.5", "annual_mileage_km": 15000}
DBQ_LOW = {"horn_annoyance": 1, "anger_chase": 2, "anger_hostility": 1}
"""Item mean 4/3, normalised 1/15: defensive, gamma 0.3 with the default bands."""


def _answer(client: TestClient, token: str, index: int, answers: dict) -> dict:
    r = client.post(f"/api/p/{token}/steps/{index}/answers", json={"answers": answers})
    assert r.status_code == 200, r.text
    return r.json()


def _to_first_drive(client: TestClient, token: str) -> None:
    """Answer consent, demographics and the DBQ: the session is at its practice drive."""
    for i, answers in enumerate((CONSENT, DEMOGRAPHICS, DBQ_LOW)):
        _answer(client, token, i, answers)
    assert client.get(f"/api/p/{token}/step").json()["kind"] == "practice"


def _ready(ws) -> list[dict]:
    """The page reports its view loaded; returns the messages up to the barrier."""
    ws.send_text(json.dumps({"type": "ready"}))
    return until_pong(ws, "ready")


def test_healthz(client: TestClient) -> None:
    r = client.get("/healthz")
    assert r.status_code == 200
    body = r.json()
    assert body["db_ok"] is True and body["active_sessions"] == 0 and body["status"] == "ok"


def test_healthz_is_503_and_names_the_problem_when_the_writer_fails(client: TestClient) -> None:
    writer = client.app.state.tgld.writer
    body = client.get("/healthz").json()
    assert [w["source"] for w in body["writers"]] == ["web"] and body["writers"][0]["ok"] is True
    from server.persistence import WriterHealth

    assert set(WriterHealth.__dataclass_fields__) <= set(body["writers"][0]), "every WriterHealth field is shown"
    # A row the database cannot take (no such column): the flush fails and the writer keeps or quarantines it.
    writer.insert("events", {"no_such_column": 1})
    writer.flush()
    r = client.get("/healthz")
    assert r.status_code == 503
    body = r.json()
    assert body["status"] in ("writer_failing", "rows_quarantined") and body["db_ok"] is True
    assert body["writers"][0]["ok"] is False and body["problems"][0].startswith("web process:")


def test_an_abandoned_drive_is_interrupted_by_the_reaper(client: TestClient) -> None:
    manager = client.app.state.tgld.manager
    made = _new_session(client)
    token = made["token"]
    _to_first_drive(client, token)
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        _ready(ws)
        rt = manager.get(token)
        rt.run(until_s=0.5)
        assert rt.phase == "driving"
    assert rt.phase == "paused", "the tab closed"
    clock = rt.clock  # the session's fake clock; the reaper is given its readings
    start_s = clock.now()
    assert manager.retire_idle(start_s, idle_after_s=1.0, abandon_after_s=120.0) == []
    clock.advance(119.9)
    assert manager.retire_idle(clock.now(), idle_after_s=1.0, abandon_after_s=120.0) == []
    clock.advance(0.1)
    assert manager.retire_idle(clock.now(), idle_after_s=1.0, abandon_after_s=120.0) == [made["session_id"]]
    assert manager.get(token, wait=False) is None, "its runtime (a worker in process mode) is released"
    eng = create_engine(client.app.state.tgld.settings.database_url)
    try:
        with Session(eng) as db:  # what is on disk, without a flush by the test
            trial = db.scalars(select(Trial)).one()
            assert trial.status == "interrupted" and trial.end_reason == "abandoned: no page for 120 s"
            assert db.scalar(select(Sample).where(Sample.trial_id == trial.id, Sample.tick == trial.ticks)) is not None
            row = db.get(SessionRow, made["session_id"])
            assert (row.phase, row.current_step) == ("ready", 3), "the protocol repeats the drive"
    finally:
        eng.dispose()
    # The participant comes back later: the drive waits to start again, nothing is lost.
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        state = [m for m in until_pong(ws) if m["type"] == "state"][-1]
        assert state["phase"] == "ready" and state["step_index"] == 3


def test_openapi_docs_are_served(client: TestClient) -> None:
    assert client.get("/docs").status_code == 200
    paths = client.get("/openapi.json").json()["paths"]
    assert "/api/admin/sessions" in paths and "/api/p/{token}/state" in paths


@pytest.mark.parametrize(
    ("method", "path"),
    [("get", "/api/admin/sessions"), ("post", "/api/admin/sessions"), ("get", "/api/admin/export/samples.csv")],
)
def test_admin_refuses_without_valid_credentials(client: TestClient, method: str, path: str) -> None:
    # HTTP Basic is refused even with the right password: only the login's cookie or an API token count.
    for auth in (None, ("admin", "wrong-password"), ("root", ADMIN_PASSWORD), ("admin", ADMIN_PASSWORD)):
        r = client.request(method, path, auth=auth, json={"participant_code": "P1"})
        assert r.status_code == 401, (auth, r.text)
        assert r.headers["www-authenticate"].startswith("Bearer")


def test_create_and_list_sessions(client: TestClient) -> None:
    a = _new_session(client, "P001")
    b = _new_session(client, "P002")
    assert a["link"] == f"/p/{a['token']}" and a["url"].endswith(a["link"])
    assert a["token"] != b["token"] and len(a["token"]) >= 32
    listed = client.get("/api/admin/sessions", auth=AUTH).json()
    assert [s["participant_code"] for s in listed] == ["P002", "P001"]
    assert listed[0]["phase"] == "questionnaire" and listed[0]["study"] == "pilot"
    assert [s["participant_index"] for s in listed] == [1, 0]
    assert listed[1]["condition_order"] == ["tgld", "baseline"] and listed[0]["condition_order"] == ["baseline", "tgld"]


def test_create_session_validates_the_code(client: TestClient) -> None:
    r = client.post("/api/admin/sessions", json={"participant_code": "a b/c"}, auth=AUTH)
    assert r.status_code == 422


def test_made_up_token_is_refused_everywhere(client: TestClient) -> None:
    _new_session(client)
    bad = "not-a-real-token-0123456789abcdef"
    page = client.get(f"/p/{bad}")
    assert page.status_code == 404 and page.headers["content-type"].startswith("text/html")
    assert "does not open a session" in page.text and "no session" in page.text
    for r in (
        client.get(f"/api/p/{bad}/state"),
        client.get(f"/api/p/{bad}/step"),
        client.post(f"/api/p/{bad}/next"),
        client.post(f"/api/p/{bad}/steps/0/answers", json={"answers": CONSENT}),
    ):
        assert r.status_code == 404
        assert "no session" in r.json()["detail"]
    with client.websocket_connect(f"/ws/p/{bad}") as ws, pytest.raises(WebSocketDisconnect) as exc:
        ws.receive_json()
    assert exc.value.code == 4404 and "no session" in exc.value.reason


def test_state_of_a_new_session(client: TestClient) -> None:
    s = _new_session(client)
    body = client.get(f"/api/p/{s['token']}/state").json()
    assert body["phase"] == "questionnaire" and body["step_kind"] == "consent" and body["n_steps"] == 9
    assert body["n_trials"] == 2 and body["viser_port"] is None
    assert "condition" not in body, "blinded"


def test_participant_page_is_served_for_a_real_token(client: TestClient) -> None:
    from web_ui.viser_client import participant_html_path

    s = _new_session(client)
    r = client.get(s["link"])
    if participant_html_path().is_file():
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    else:
        assert r.status_code == 503


def test_ws_input_is_stored_with_the_tick_that_applied_it(client: TestClient) -> None:
    s = _new_session(client)
    manager = client.app.state.tgld.manager
    _to_first_drive(client, s["token"])
    with client.websocket_connect(f"/ws/p/{s['token']}") as ws:
        first = ws.receive_json()
        assert first["type"] == "state" and first["phase"] == "ready", "no drive before the page is ready"
        assert all("condition" not in m for m in _ready(ws))
        rt = manager.get(s["token"])
        assert rt.phase == "driving"
        rt.run(until_s=0.5)  # 30 ticks without input
        ws.send_text(
            json.dumps(
                {
                    "type": "input",
                    "held": ["ArrowUp"],
                    "throttle": None,
                    "brake": None,
                    "client_ts_ms": 1234.5,
                    "seq": 1,
                }
            )
        )
        ws.send_text(json.dumps({"type": "input", "held": "not a list", "seq": 2}))
        msgs = until_pong(ws)
        assert any(m["type"] == "error" and "bad input" in m["message"] for m in msgs)
        rt.run(until_s=1.0)  # before the dead-man (0.5 s after the message) would release the key
    with db_session(client) as db:
        (inp,) = db.scalars(select(InputMessage)).all()
        assert inp.seq == 1 and inp.held == ["ArrowUp"] and inp.client_ts_ms == 1234.5
        assert inp.applied_tick == 31, "the first tick after the message arrived"
        assert inp.trial_id is not None and json.loads(inp.raw)["seq"] == 1
        hv = db.scalars(select(Sample).where(Sample.role == "hv").order_by(Sample.tick)).all()
        assert hv[-1].tick == 60
        assert hv[30].speed_mps < hv[0].speed_mps, "without input the HV coasts"
        # The throttle ramps in at 0.5/s (tgld.hv_input): after 0.5 s it pulls 0.45 m/s^2 net of the coast.
        assert hv[-1].speed_mps > hv[30].speed_mps, "holding ArrowUp speeds the HV up"
        assert hv[-1].accel_mps2 > 0.3


def test_disconnect_pauses_and_reconnect_resumes(client: TestClient) -> None:
    s = _new_session(client)
    manager = client.app.state.tgld.manager
    _to_first_drive(client, s["token"])
    with client.websocket_connect(f"/ws/p/{s['token']}") as ws:
        ws.receive_json()
        _ready(ws)
        rt = manager.get(s["token"])
        rt.run(until_s=1.0)
        assert rt.trial.world.tick == 60
    assert rt.phase == "paused"
    rt.clock.advance(5.0)  # shorter than TGLD_INTERRUPT_AFTER_S (10 s): a reload, not an interruption
    rt.run(until_s=60.0)
    assert rt.trial.world.tick == 60, "a paused trial does not step"
    assert client.get(f"/api/p/{s['token']}/state").json()["phase"] == "paused"
    with client.websocket_connect(f"/ws/p/{s['token']}") as ws:
        assert ws.receive_json()["phase"] == "paused", "resume like a start: frozen until the new page is ready"
        rt.run(until_s=rt.clock.now() + 1.0)
        assert rt.trial.world.tick == 60
        _ready(ws)
        assert rt.phase == "driving"
        t = rt.clock.now()
        rt.run(until_s=t + 0.5)
        assert rt.trial.world.tick == 90, "resumed from the same world; the 5 s pause is not caught up"
        trial_id = rt.trial.trial_id
    with db_session(client) as db:
        kinds = [e.kind for e in db.scalars(select(EventRow).order_by(EventRow.id))]
        assert kinds[:1] == ["start"] and "pause" in kinds and "resume" in kinds
        assert kinds.index("pause") < kinds.index("resume")
        assert db.get(Trial, trial_id).status == "paused"  # disconnected again at the end of the block
        ticks = [r.tick for r in db.scalars(select(Sample).where(Sample.role == "hv").order_by(Sample.id))]
        assert ticks == list(range(91)), "one sample per tick, no gap and no repeat across the pause"


def test_shutdown_flushes_and_marks_running_trial_interrupted(settings) -> None:
    app = create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app) as c:
        s = _new_session(c)
        _to_first_drive(c, s["token"])
        with c.websocket_connect(f"/ws/p/{s['token']}") as ws:
            ws.receive_json()
            _ready(ws)
            rt = app.state.tgld.manager.get(s["token"])
            rt.run(until_s=0.5)
            assert app.state.tgld.writer.pending_rows > 0 or app.state.tgld.writer.stats.rows_written > 0
    eng = create_engine(settings.database_url)
    with Session(eng) as db:
        (trial,) = db.scalars(select(Trial)).all()
        assert trial.status == "interrupted" and trial.ticks == 30
        assert db.scalar(select(SessionRow.phase)) == "ready", "the repeat policy runs the drive again"
        assert db.scalar(select(SessionRow.current_step)) == 3
        n_samples = len(db.scalars(select(Sample)).all())
        assert n_samples == 31 * 4, "every tick of every vehicle, the start included"
    eng.dispose()


def test_next_is_refused_while_driving(client: TestClient) -> None:
    s = _new_session(client)
    _to_first_drive(client, s["token"])
    with client.websocket_connect(f"/ws/p/{s['token']}") as ws:
        ws.receive_json()
        _ready(ws)
        r = client.post(f"/api/p/{s['token']}/next")
        assert r.status_code == 409 and "driving" in r.json()["detail"]


def test_export_api_serves_the_same_tables(client: TestClient) -> None:
    s = _new_session(client, "P7")
    _to_first_drive(client, s["token"])
    with client.websocket_connect(f"/ws/p/{s['token']}") as ws:
        ws.receive_json()
        _ready(ws)
        client.app.state.tgld.manager.get(s["token"]).run(until_s=0.2)
    r = client.get("/api/admin/export/samples.csv", auth=AUTH)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    lines = r.text.strip().splitlines()
    assert lines[0].startswith("study,participant,session_id,trial_id,trial_index,condition,tick,t_s,vid")
    assert len(lines) == 1 + 13 * 4 and lines[1].startswith('"pilot","P7",')
    assert client.get("/api/admin/export/dictionary.csv", auth=AUTH).status_code == 200
    assert client.get("/api/admin/export/nope.csv", auth=AUTH).status_code == 404


def test_admin_password_is_generated_once_when_unset(db_url: str) -> None:
    from server import crud
    from server.db import make_engine, make_sessionmaker, session_scope, upgrade_head

    eng = make_engine(db_url)
    upgrade_head(eng)
    factory = make_sessionmaker(eng)
    with session_scope(factory) as db:
        pw = crud.ensure_admin(db=db, username="admin", password=None)
    assert pw is not None and len(pw) >= 20
    with session_scope(factory) as db:
        assert crud.ensure_admin(db=db, username="admin", password=None) is None
        from server.auth import AdminAuth

        assert AdminAuth().check_password(db, "admin", pw)
        assert not AdminAuth().check_password(db, "admin", pw + "x")
    eng.dispose()


def test_continue_over_the_websocket_starts_the_next_trial(settings, monkeypatch) -> None:
    import dataclasses

    from server import startup as app_module

    real = app_module.load_settings_scenario
    monkeypatch.setattr(app_module, "load_settings_scenario", lambda s: dataclasses.replace(real(s), timeout_s=1.0))
    app = create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app) as c:
        s = _new_session(c)
        _to_first_drive(c, s["token"])
        with c.websocket_connect(f"/ws/p/{s['token']}") as ws:
            ws.receive_json()
            _ready(ws)
            rt = app.state.tgld.manager.get(s["token"])
            rt.run(until_s=30.0)
            assert rt.phase == "trial_end", "practice over; a break before the first trial"
            ws.send_text(json.dumps({"type": "next"}))
            until_pong(ws)
            assert rt.phase == "ready"
            _ready(ws)
            assert rt.phase == "driving" and rt.trial.index == 1
            state = c.get(f"/api/p/{s['token']}/state").json()
            assert state["trial_index"] == 0 and state["drive_label"] == "Drive 1 of 2" and state["step_index"] == 4


def test_after_a_restart_the_interrupted_step_starts_afresh(settings) -> None:
    app = create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app) as c:
        s = _new_session(c)
        _to_first_drive(c, s["token"])
        with c.websocket_connect(f"/ws/p/{s['token']}") as ws:
            ws.receive_json()
            _ready(ws)
            app.state.tgld.manager.get(s["token"]).run(until_s=0.5)
            first_trial = app.state.tgld.manager.get(s["token"]).trial.trial_id
    app2 = create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app2) as c2:
        assert c2.get(f"/api/p/{s['token']}/state").json()["phase"] == "ready"
        with c2.websocket_connect(f"/ws/p/{s['token']}") as ws:
            ws.receive_json()
            _ready(ws)
            state = c2.get(f"/api/p/{s['token']}/state").json()
            assert state["phase"] == "driving" and state["step_index"] == 3 and state["attempt"] == 2
            assert state["trial_id"] != first_trial
    with db_session(c2) as db:
        statuses = {t.id: t.status for t in db.scalars(select(Trial))}
        assert statuses[first_trial] == "interrupted" and len(statuses) == 2


def test_a_trial_that_fails_in_a_tick_is_recorded_and_ends(client: TestClient) -> None:
    from tgld.errors import ParameterError

    s = _new_session(client)
    _to_first_drive(client, s["token"])
    with client.websocket_connect(f"/ws/p/{s['token']}") as ws:
        ws.receive_json()
        _ready(ws)
        rt = client.app.state.tgld.manager.get(s["token"])
        rt.run(until_s=0.1)
        trial_id = rt.trial.trial_id

        def broken(_timing):
            raise ParameterError("controller exploded")

        rt._tick = broken
        rt.run(until_s=0.2)
        assert rt.phase == "trial_end" and rt.step_index == 3, "a break, then the repeat of the drive"
    with db_session(client) as db:
        assert db.get(Trial, trial_id).status == "interrupted"
        assert db.scalar(select(EventRow.detail).where(EventRow.kind == "error")).endswith("controller exploded")


def test_idle_sessions_are_retired_and_load_again(client: TestClient) -> None:
    manager = client.app.state.tgld.manager
    token = _new_session(client)["token"]
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        until_pong(ws)
        assert manager.retire_idle(0.0, idle_after_s=300.0) == [], "a connected session is never idle"
    _answer(client, token, 0, CONSENT)  # without a page: the runtime follows through advance_to
    assert manager.retire_idle(1.0, idle_after_s=300.0) == []
    assert manager.retire_idle(300.9, idle_after_s=300.0) == []
    (sid,) = manager.retire_idle(301.0, idle_after_s=300.0)
    assert manager.get(token, wait=False) is None
    # Answers given while no runtime is active still count, and a new connection loads the session again.
    _answer(client, token, 1, DEMOGRAPHICS)
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        state = [m for m in until_pong(ws) if m["type"] == "state"][-1]
        assert state["phase"] == "questionnaire" and state["step_index"] == 2
    rt = manager.get(token, wait=False)
    assert rt is not None and rt.session_id == sid


def test_a_session_in_a_drive_is_not_retired(client: TestClient) -> None:
    manager = client.app.state.tgld.manager
    token = _new_session(client)["token"]
    _to_first_drive(client, token)
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        _ready(ws)
        assert manager.get(token).phase == "driving"
    assert manager.get(token).phase == "paused"
    assert manager.retire_idle(0.0, idle_after_s=1.0) == []
    assert manager.retire_idle(1e6, idle_after_s=1.0) == [], "a paused drive waits for its participant"


def test_a_stopped_runtime_refuses_a_connection(client: TestClient) -> None:
    from server.errors import RuntimeStoppedError

    manager = client.app.state.tgld.manager
    token = _new_session(client)["token"]
    rt = manager.load(token)
    rt.stop()
    with pytest.raises(RuntimeStoppedError):
        rt.connect()


def test_admin_lists_a_sessions_trials_and_the_export_tables(client: TestClient) -> None:
    made = _new_session(client)
    token, sid = made["token"], made["session_id"]
    assert client.get(f"/api/admin/sessions/{sid}/trials", auth=AUTH).json() == []
    _to_first_drive(client, token)
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        _ready(ws)
        client.app.state.tgld.manager.get(token).run(until_s=0.5)
        (trial,) = client.get(f"/api/admin/sessions/{sid}/trials", auth=AUTH).json()
        assert trial["kind"] == "practice" and trial["status"] == "running" and trial["attempt"] == 1
        assert trial["condition"] == "gap_acceptance"  # the researcher sees what the participant never does
    assert client.get(f"/api/admin/sessions/{sid}/trials").status_code == 401
    tables = client.get("/api/admin/export", auth=AUTH).json()["tables"]
    assert {"sessions", "trials", "samples", "decisions", "inputs", "dictionary"} <= set(tables)
    for name in tables:
        assert client.get(f"/api/admin/export/{name}.csv", auth=AUTH).status_code == 200, name
