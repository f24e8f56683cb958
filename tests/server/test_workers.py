"""Session runtimes in worker processes (``server.workers``): real processes, a real clock, an isolated DB.

These tests wait for real ticks, so each waits for a condition with a
deadline; none of them measures timing.
"""

from __future__ import annotations

import json
import time

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from server.app import create_app
from server.clock import FakeClock
from server.errors import SettingsError
from server.export.guard import WARNING_HEADER
from server.models import EventRow, InputMessage, Sample, SessionRow, TickTiming, Trial
from server.workers import WorkerError, WorkerPool
from tests.server.helpers import admin_auth, until_pong
from tgld.vehicle import ROLE_HV

ADMIN_PASSWORD = "test-admin-pw-7f3a9c"  # conftest.ADMIN_PASSWORD
AUTH = admin_auth("admin", ADMIN_PASSWORD)
ANSWERS = (
    {"agree": True},
    {"age_years": 34, "gender": "female", "years_licensed": "12.5", "annual_mileage_km": 15000},
    {"horn_annoyance": 1, "anger_chase": 2, "anger_hostility": 1},
)
"""Consent, demographics and the DBQ of the test protocol (conftest)."""
DEADLINE_S = 120.0
"""Longest wait for a condition: a worker's imports on a loaded machine take seconds."""


@pytest.fixture
def process_settings(settings):
    return settings.model_copy(update={"session_workers": "process", "worker_spares": 0})


@pytest.fixture
def session_db(process_settings, db_url):
    """A migrated engine on the test DB, and ``new(code, **row_fields) -> token`` that stores a session."""
    from server.db import make_engine, make_sessionmaker, session_scope, upgrade_head
    from server.study import create_session, load_study_protocol

    eng = make_engine(db_url)
    upgrade_head(eng)
    protocol = load_study_protocol(process_settings.protocol_path).protocol

    def new(code: str, **fields) -> str:
        with session_scope(make_sessionmaker(eng)) as db:
            row = create_session(db=db, participant_code=code, study_name="w", protocol=protocol, default_gamma=0.5)
            for name, value in fields.items():
                setattr(row, name, value)
            return row.token

    yield eng, new
    eng.dispose()


@pytest.fixture
def worker_manager(process_settings, session_db):
    """A ``RuntimeManager`` whose runtimes are worker processes (no spares), and the ``new`` of ``session_db``."""
    from server.db import make_sessionmaker
    from server.manager import RuntimeManager
    from server.study import load_study_protocol

    eng, new = session_db
    pool = WorkerPool(process_settings, spares=0)
    manager = RuntimeManager(
        sessions=make_sessionmaker(eng),
        writer=None,
        scenario=pool.scenario,
        params=None,
        clock_factory=None,
        view_factory=None,
        study=load_study_protocol(process_settings.protocol_path),
        runtime_factory=pool.runtime,
    )
    yield manager, new
    manager.stop_all()
    pool.close()


def _wait_for(ws, predicate, what: str) -> dict:
    t_end = time.monotonic() + DEADLINE_S
    while time.monotonic() < t_end:
        m = ws.receive_json()
        if m.get("type") == "state" and predicate(m):
            return m
    raise AssertionError(f"no state with {what} within {DEADLINE_S} s")


def test_a_session_in_a_worker_process_drives_and_stores_everything(process_settings, db_url) -> None:
    # The longest flush interval, so a worker's buffer holds half a second: the export below must flush it.
    app = create_app(process_settings.model_copy(update={"flush_interval_s": 1.0}))
    with TestClient(app) as client:
        created = client.post("/api/admin/sessions", json={"participant_code": "W1", "study": "w"}, auth=AUTH).json()
        token = created["token"]
        with client.websocket_connect(f"/ws/p/{token}") as ws:
            # Answered while the page is connected: the worker applies each step (advance_to by pipe).
            for i, answers in enumerate(ANSWERS):
                r = client.post(f"/api/p/{token}/steps/{i}/answers", json={"answers": answers})
                assert r.status_code == 200, r.text
            until_pong(ws)
            assert client.get(f"/api/p/{token}/state").json()["phase"] == "ready"
            ws.send_text(json.dumps({"type": "ready"}))
            _wait_for(ws, lambda m: m["phase"] == "driving", "phase driving")
            seq = 0
            t_end = time.monotonic() + DEADLINE_S
            speed = 0.0
            while time.monotonic() < t_end and speed < 16.0:  # the HV starts at 14 m/s
                seq += 1
                ws.send_text(
                    json.dumps({"type": "input", "held": ["ArrowUp"], "client_ts_ms": time.time() * 1e3, "seq": seq})
                )
                speed = client.get(f"/api/p/{token}/state").json()["speed_mps"] or 0.0
            assert speed >= 16.0, "holding ArrowUp did not speed the HV up"
            # An export mid-drive holds every tick up to the request: the worker flushes its buffer first.
            t_live_s = client.get(f"/api/p/{token}/state").json()["t_s"]
            csv_text = client.get("/api/admin/export/samples.csv", auth=AUTH).text
            header, *lines = csv_text.strip().splitlines()
            t_col = header.split(",").index("t_s")
            assert max(float(ln.split(",")[t_col]) for ln in lines) >= t_live_s
            assert client.get("/healthz").json()["active_sessions"] == 1
    # The lifespan has stopped the worker: it marked the drive interrupted and flushed every row.
    eng = create_engine(db_url)
    try:
        with Session(eng) as db:
            trial = db.scalars(select(Trial)).one()
            assert trial.status == "interrupted" and trial.end_reason == "server shutdown"
            inputs = db.scalars(
                select(InputMessage).where(InputMessage.trial_id == trial.id).order_by(InputMessage.seq)
            ).all()
            assert [i.seq for i in inputs] == list(range(1, seq + 1)), "every message is stored"
            # Only the last few, queued when the shutdown came, can be left unapplied.
            applied = [i.applied_tick is not None for i in inputs]
            assert applied == sorted(applied, reverse=True) and sum(applied) > seq // 2
            # Receipt is stamped in the web process, on the same clock the worker's ticks use.
            assert all(i.recv_unix_ms <= i.applied_unix_ms for i in inputs if i.applied_tick is not None)
            hv = db.scalars(
                select(Sample.speed_mps)
                .where(Sample.trial_id == trial.id, Sample.role == ROLE_HV)
                .order_by(Sample.tick)
            ).all()
            assert max(hv) >= 16.0 > hv[0]
            assert db.scalar(select(TickTiming).where(TickTiming.trial_id == trial.id).limit(1)) is not None
            kinds = set(db.scalars(select(EventRow.kind).where(EventRow.trial_id == trial.id)))
            assert {"start", "interrupt"} <= kinds
            assert db.scalars(select(SessionRow.current_step).where(SessionRow.token == token)).one() == 3
    finally:
        eng.dispose()


def test_a_worker_that_cannot_start_gives_a_clear_error(process_settings) -> None:
    broken = process_settings.model_copy(update={"database_url": "sqlite:////proc/no-such-dir/tgld.db"})
    pool = WorkerPool(broken, spares=0)
    try:
        with pytest.raises(WorkerError, match="could not start: .*no-such-dir"):
            pool.runtime(lambda: pytest.fail("the spec is read only from a started worker"))
    finally:
        pool.close()


CRASHING_WEB_PROCESS = """
import sys, time
from server.manager import RuntimeManager
from server.db import make_engine, make_sessionmaker
from server.settings import Settings
from server.study import load_study_protocol
from server.workers import WorkerPool

if __name__ == "__main__":
    settings = Settings.model_validate_json(sys.argv[1])
    pool = WorkerPool(settings, spares=0)
    manager = RuntimeManager(sessions=make_sessionmaker(make_engine(settings.database_url)), writer=None,
                             scenario=pool.scenario, params=None, clock_factory=None, view_factory=None,
                             study=load_study_protocol(settings.protocol_path), runtime_factory=pool.runtime)
    rt = manager.load(sys.argv[2])
    rt.connect()
    rt.page_ready()
    while rt.phase != "driving":
        time.sleep(0.01)
    print(rt.pid, flush=True)
    time.sleep(600)  # killed by the test
"""


def test_a_worker_whose_web_process_dies_stops_its_trial_and_flushes(process_settings, session_db, tmp_path) -> None:
    import os
    import signal
    import subprocess
    import sys

    eng, new = session_db
    token = new("W2", current_step=3, phase="ready")  # at the practice drive
    script = tmp_path / "web.py"
    script.write_text(CRASHING_WEB_PROCESS)
    settings_json = process_settings.model_copy(update={"admin_password": None}).model_dump_json()
    stderr_path = tmp_path / "web.stderr"
    stderr = stderr_path.open("w")  # the worker inherits it: its shutdown's errors land here
    web = subprocess.Popen(
        [sys.executable, str(script), settings_json, token],
        stdout=subprocess.PIPE,
        stderr=stderr,
        text=True,
        cwd=os.getcwd(),
        env={**os.environ, "PYTHONPATH": os.getcwd()},
    )
    try:
        worker_pid = int(web.stdout.readline())
    finally:
        web.send_signal(signal.SIGKILL)  # no shutdown: the worker only sees its pipe close
        web.wait(30)
    t_end = time.monotonic() + DEADLINE_S
    while time.monotonic() < t_end and _alive(worker_pid):
        time.sleep(0.05)
    assert not _alive(worker_pid), "the orphaned worker did not exit"
    stderr.close()
    log = stderr_path.read_text()
    # The session's last publishes go to a broken pipe: they must not skip writer.stop() and engine.dispose().
    assert "BrokenPipeError" not in log and "Traceback" not in log, log[-3000:]
    with Session(eng) as db:
        trial = db.scalars(select(Trial)).one()
        assert trial.status == "interrupted" and trial.end_reason == "web process gone" and trial.ticks > 0
        assert db.scalar(select(Sample).where(Sample.trial_id == trial.id, Sample.tick == trial.ticks)) is not None
        row = db.scalars(select(SessionRow).where(SessionRow.token == token)).one()
        assert row.phase != "driving", "the session's last phase change was written too"


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie that nobody reaps counts as ended)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_retired_worker_frees_its_process_and_its_view_port(process_settings, worker_manager) -> None:
    manager, new = worker_manager
    tokens = [new(f"R{i}") for i in range(2)]
    first = manager.load(tokens[0])
    assert first.view_port == process_settings.viser_port_base
    assert manager.retire_idle(0.0, idle_after_s=1.0) == []
    assert manager.retire_idle(1.0, idle_after_s=1.0) == [first.session_id]
    assert first._worker.proc.exitcode == 0, "the retired session's worker has exited"
    second = manager.load(tokens[1])
    assert second.view_port == process_settings.viser_port_base, "the freed port is used again"


def test_a_crashed_worker_costs_its_session_one_trial_and_nothing_else(process_settings, db_url) -> None:
    import os
    import signal

    from starlette.websockets import WebSocketDisconnect

    app = create_app(process_settings)
    with TestClient(app) as client:
        made = client.post("/api/admin/sessions", json={"participant_code": "W3", "study": "w"}, auth=AUTH).json()
        token = made["token"]
        for i, answers in enumerate(ANSWERS):
            assert client.post(f"/api/p/{token}/steps/{i}/answers", json={"answers": answers}).status_code == 200
        manager = client.app.state.tgld.manager
        with client.websocket_connect(f"/ws/p/{token}") as ws:
            ws.send_text(json.dumps({"type": "ready"}))
            _wait_for(ws, lambda m: m["phase"] == "driving", "phase driving")
            crashed = manager.get(token)
            # A crash loses what the worker had not written yet (under a second); listing the trials
            # flushes it, so the trial row is there to be marked.
            assert len(client.get(f"/api/admin/sessions/{made['session_id']}/trials", auth=AUTH).json()) == 1
            os.kill(crashed.pid, signal.SIGKILL)
            crashed._worker.proc.join(DEADLINE_S)
            with pytest.raises(WebSocketDisconnect) as closed:
                t_end = time.monotonic() + DEADLINE_S
                while time.monotonic() < t_end:  # the next input finds the worker gone
                    ws.send_text(json.dumps({"type": "input", "held": [], "client_ts_ms": time.time() * 1e3}))
                    ws.receive_json()
            assert closed.value.code == 1012
        # The page reconnects: the session is recovered (the protocol repeats the drive) in a new worker.
        with client.websocket_connect(f"/ws/p/{token}") as ws:
            state = _wait_for(ws, lambda m: m["phase"] == "ready", "the drive waiting again")
            assert state["step_index"] == 3 and state["attempt"] is None
            fresh = manager.get(token)
            assert fresh is not crashed and fresh.pid != crashed.pid
    eng = create_engine(db_url)
    try:
        with Session(eng) as db:
            (trial,) = db.scalars(select(Trial)).all()
            assert trial.status == "interrupted" and trial.end_reason == "session worker process died"
    finally:
        eng.dispose()


def test_a_stuck_worker_never_blocks_the_sender(worker_manager) -> None:
    import os
    import signal
    import threading

    from server.runtime.input_path import InputMsg

    manager, new = worker_manager
    rt = manager.load(new("S1"))
    os.kill(rt.pid, signal.SIGSTOP)  # the worker reads nothing any more
    try:
        msg = InputMsg(held=frozenset(), throttle=None, brake=None, client_ts_ms=None, seq=None, raw="x" * 20_000)
        done = threading.Event()

        def flood() -> None:
            for _ in range(200):  # 4 MB, far beyond what the socket pair buffers
                rt.submit_input(msg)
            done.set()

        threading.Thread(target=flood, daemon=True).start()
        assert done.wait(30.0), "submit_input blocked on a worker that does not read"
        assert rt._in_flight > 0, "the rest waits in the outbox"
    finally:
        os.kill(rt.pid, signal.SIGCONT)
    rt.connect()  # the worker catches up: the queued messages, then this call
    assert rt.connections == 1 and rt._in_flight == 0


def test_process_workers_refuse_a_fake_clock(process_settings) -> None:
    with pytest.raises(SettingsError, match="session_workers='thread'"):
        create_app(process_settings, clock_factory=FakeClock, autostart_runtimes=False)


def _children() -> set[int]:
    """The worker processes this test process has started and that still run."""
    import multiprocessing

    return {p.pid for p in multiprocessing.active_children() if p.pid is not None}


def test_made_up_tokens_start_no_worker_and_leave_the_spare_alone(process_settings, db_url) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from starlette.websockets import WebSocketDisconnect

    app = create_app(process_settings.model_copy(update={"worker_spares": 1}))
    with TestClient(app) as client:
        spare = _children()
        assert len(spare) == 1, "the spare is started"
        with ThreadPoolExecutor(8) as pool:
            codes = list(pool.map(lambda i: client.post(f"/api/p/bogus{i}/next").status_code, range(8)))
        assert codes == [404] * 8
        with pytest.raises(WebSocketDisconnect) as closed:
            with client.websocket_connect("/ws/p/bogus") as ws:
                ws.receive_json()
        assert closed.value.code == 4404
        # A finished session is refused before the pool too: 409, and its page gets its state from the row.
        made = client.post("/api/admin/sessions", json={"participant_code": "D1", "study": "w"}, auth=AUTH).json()
        with client.app.state.tgld.sessions() as db:
            db.get(SessionRow, made["session_id"]).phase = "done"
            db.commit()
        assert client.post(f"/api/p/{made['token']}/next").status_code == 409
        with client.websocket_connect(f"/ws/p/{made['token']}") as ws:
            assert [m for m in until_pong(ws) if m["type"] == "state"][0]["phase"] == "done"
        assert _children() == spare, "no worker was started, and the spare is the same process"
        assert client.app.state.tgld.manager.active() == []


def _drive_in_a_worker(client: TestClient, code: str) -> tuple[dict, object]:
    """A new session answered up to its practice drive, driving in a worker; (its create response, the open ws)."""
    made = client.post("/api/admin/sessions", json={"participant_code": code, "study": "w"}, auth=AUTH).json()
    for i, answers in enumerate(ANSWERS):
        assert client.post(f"/api/p/{made['token']}/steps/{i}/answers", json={"answers": answers}).status_code == 200
    return made, client.websocket_connect(f"/ws/p/{made['token']}")


def _healthz_until(client: TestClient, predicate, what: str) -> dict:
    t_end = time.monotonic() + DEADLINE_S
    while time.monotonic() < t_end:
        r = client.get("/healthz")
        body = r.json()
        if predicate(r.status_code, body):
            return body
        time.sleep(0.1)
    raise AssertionError(f"/healthz never showed {what}; last: {body}")


def test_healthz_aggregates_each_workers_writer_and_a_dead_worker_is_recovered_at_once(process_settings) -> None:
    import os
    import signal

    from starlette.websockets import WebSocketDisconnect

    app = create_app(process_settings)
    with TestClient(app) as client:
        made, ws_cm = _drive_in_a_worker(client, "H1")
        token = made["token"]
        manager = client.app.state.tgld.manager
        with ws_cm as ws:
            ws.send_text(json.dumps({"type": "ready"}))
            _wait_for(ws, lambda m: m["phase"] == "driving", "phase driving")
            rt = manager.get(token)
            body = _healthz_until(
                client,
                lambda code, b: (
                    code == 200 and any(w["source"] == "worker" and w["rows_written"] > 0 for w in b["writers"])
                ),
                "the worker's writer",
            )
            assert body["status"] == "ok" and body["problems"] == []
            (worker,) = body["workers"]
            assert worker == {**worker, "session_id": made["session_id"], "pid": rt.pid, "alive": True}
            mine = [w for w in body["writers"] if w["source"] == "worker"]
            assert [w["session_id"] for w in mine] == [made["session_id"]] and mine[0]["ok"] is True
            assert body["writer_rows_written"] >= mine[0]["rows_written"]
            # The worker dies. Its pipe's EOF is enough: no page has to come back for the trial to be marked.
            os.kill(rt.pid, signal.SIGKILL)
            with pytest.raises(WebSocketDisconnect) as closed:
                t_end = time.monotonic() + DEADLINE_S
                while time.monotonic() < t_end:  # the state pusher closes the page's socket, with no input sent
                    ws.receive_json()
            assert closed.value.code == 1012
        body = _healthz_until(client, lambda code, b: code == 503, "a 503")
        assert body["status"] == "worker_dead" and body["worker_deaths"][0]["session_id"] == made["session_id"]
        t_end = time.monotonic() + DEADLINE_S
        while time.monotonic() < t_end and manager.get(token) is not None:
            time.sleep(0.05)
        with client.app.state.tgld.sessions() as db:
            trial = db.scalars(select(Trial).where(Trial.session_id == made["session_id"])).one()
            assert trial.status == "interrupted" and trial.end_reason == "session worker process died"
            assert db.get(SessionRow, made["session_id"]).phase not in ("driving", "paused")
        state = client.get(f"/api/p/{token}/state").json()
        assert state["phase"] == "ready" and state["step_index"] == 3, "the drive waits to be repeated"


def test_a_failing_worker_writer_makes_healthz_503(process_settings, db_url) -> None:
    app = create_app(process_settings)
    with TestClient(app) as client:
        made, ws_cm = _drive_in_a_worker(client, "H2")
        with ws_cm as ws:
            ws.send_text(json.dumps({"type": "ready"}))
            _wait_for(ws, lambda m: m["phase"] == "driving", "phase driving")
            # A real failure of the worker's flushes only: the table its samples go to disappears.
            eng = create_engine(db_url)
            try:
                with eng.begin() as c:
                    c.exec_driver_sql("DROP TABLE samples")
            finally:
                eng.dispose()
            body = _healthz_until(client, lambda code, b: code == 503, "a 503")
            assert body["status"] in ("writer_failing", "rows_quarantined"), body
            (bad,) = [w for w in body["writers"] if not w["ok"]]
            assert bad["source"] == "worker" and bad["session_id"] == made["session_id"]
            assert "samples" in (bad["last_error"] or "")
            assert any(f"session {made['session_id']} worker" in p for p in body["problems"])
            # An export now is never served stale without saying so. While the worker's rows wait behind
            # its failed flush it is refused (503); once the writer has bisected them into the quarantine
            # (a dropped table never comes back, so it does, within 3 failures) the export goes ahead
            # with the warning header. Which one the request meets depends on where the writer's retry
            # loop stands, so both documented answers are accepted, and nothing else.
            r = client.get("/api/admin/export/trials.csv", auth=AUTH)
            if r.status_code != 503:
                assert r.status_code == 200, r.text
                assert "writer_quarantine" in r.headers.get(WARNING_HEADER, ""), dict(r.headers)


def test_an_abandoned_drive_in_a_worker_is_interrupted_and_its_worker_released(worker_manager, session_db) -> None:
    manager, new = worker_manager
    eng, _ = session_db
    token = new("A1", current_step=3, phase="ready")  # at the practice drive
    rt = manager.load(token)
    rt.connect()
    rt.page_ready()
    t_end = time.monotonic() + DEADLINE_S
    while time.monotonic() < t_end and rt.phase != "driving":
        time.sleep(0.02)
    rt.disconnect()  # the tab closes and never comes back
    while time.monotonic() < t_end and rt.phase != "paused":
        time.sleep(0.02)
    assert manager.retire_idle(0.0, idle_after_s=1.0, abandon_after_s=60.0) == []
    assert manager.retire_idle(59.0, idle_after_s=1.0, abandon_after_s=60.0) == []
    assert manager.retire_idle(60.0, idle_after_s=1.0, abandon_after_s=60.0) == [rt.session_id]
    assert rt._worker.proc.exitcode == 0, "the worker flushed and exited"
    assert manager.get(token, wait=False) is None
    with Session(eng) as db:
        trial = db.scalars(select(Trial)).one()
        assert trial.status == "interrupted" and trial.end_reason == "abandoned: no page for 60 s"
        assert db.scalar(select(Sample).where(Sample.trial_id == trial.id, Sample.tick == trial.ticks)) is not None
        row = db.scalars(select(SessionRow).where(SessionRow.token == token)).one()
        assert row.phase == "ready" and row.current_step == 3, "the protocol repeats the drive"


N_HOGS = 6
"""Busy processes beside the server, three per core of this machine. With two, the writer at nice +10
still kept up here (0.05 s lost); with six it lost 1.89 s (the issue's 2.0 s) and this test failed, at
nice 0 it loses 0.21 s."""
CPU_HOG = "import time\nt_end = time.monotonic() + {s}\nwhile time.monotonic() < t_end:\n    pass\n"
"""A busy process that ends by itself after ``s`` seconds (the test also kills it)."""


@pytest.mark.slow
def test_every_row_older_than_a_second_survives_a_kill_of_the_worker_on_a_busy_machine(process_settings) -> None:
    import os
    import signal
    import subprocess
    import sys

    from starlette.websockets import WebSocketDisconnect

    from server.models import as_utc

    app = create_app(process_settings)
    hogs: list[subprocess.Popen] = []
    with TestClient(app) as client:
        made, ws_cm = _drive_in_a_worker(client, "K1")
        token = made["token"]
        try:
            with ws_cm as ws:
                ws.send_text(json.dumps({"type": "ready"}))
                _wait_for(ws, lambda m: m["phase"] == "driving", "phase driving")
                rt = client.app.state.tgld.manager.get(token)
                # Busy processes beside the server, bounded in time: the writer must still keep up.
                hogs = [subprocess.Popen([sys.executable, "-c", CPU_HOG.format(s=120)]) for _ in range(N_HOGS)]
                seen: list[tuple[float, float]] = []  # (wall clock [s], the drive's t_s the worker had published)
                t_end = time.monotonic() + 8.0  # a bounded drive; not a timing target
                while time.monotonic() < t_end:
                    t_s = rt.snapshot()["t_s"]
                    if t_s is not None:
                        seen.append((time.time(), t_s))
                    ws.send_text(json.dumps({"type": "input", "held": ["ArrowUp"], "client_ts_ms": time.time() * 1e3}))
                    time.sleep(0.05)
                kill_unix_s = time.time()
                os.kill(rt.pid, signal.SIGKILL)
                with pytest.raises(WebSocketDisconnect):
                    while True:
                        ws.receive_json()
        finally:
            for h in hogs:
                h.kill()
                h.wait(30)
        with client.app.state.tgld.sessions() as db:
            trial = db.scalars(select(Trial).where(Trial.session_id == made["session_id"])).one()
            hv_ticks = db.scalars(
                select(Sample.tick).where(Sample.trial_id == trial.id, Sample.role == ROLE_HV).order_by(Sample.tick)
            ).all()
            started_unix_s = as_utc(trial.started_at).timestamp()
    old_enough = [t_s for wall_s, t_s in seen if wall_s <= kill_unix_s - 1.0]
    assert old_enough, "the drive ran for more than a second before the kill"
    rate_hz = client.app.state.tgld.scenario.rates.sim_hz
    must_have_tick = round(max(old_enough) * rate_hz)
    assert hv_ticks == list(range(hv_ticks[0], hv_ticks[0] + len(hv_ticks))), "no gap in the stored ticks"
    stored_s = [w for w, t_s in seen if round(t_s * rate_hz) <= hv_ticks[-1]]
    print(f"rows lost at the kill: at most the last {kill_unix_s - max(stored_s, default=started_unix_s):.2f} s")
    assert hv_ticks[-1] >= must_have_tick, (
        f"lost rows older than 1 s: the last stored tick is {hv_ticks[-1]}, tick {must_have_tick} was published "
        f"{kill_unix_s - max(w for w, t in seen if t <= max(old_enough)):.2f} s before the kill "
        f"(trial started {kill_unix_s - started_unix_s:.1f} s before it)"
    )


WEB_PROCESS_IMPORTS = """
import sys
from fastapi.testclient import TestClient
from server.app import create_app
from server.cli import build_parser
from server.settings import Settings

build_parser()  # every command's module, as `tgld serve` imports them
with TestClient(create_app(Settings.model_validate_json(sys.argv[1]))) as client:
    assert client.get("/healthz").status_code == 200
    print(sorted(m for m in ("torch", "tgld.trust.predictor") if m in sys.modules))
"""


def test_the_web_process_does_not_import_torch_when_the_sessions_run_in_workers(process_settings, tmp_path) -> None:
    import os
    import subprocess
    import sys

    script = tmp_path / "web.py"
    script.write_text(WEB_PROCESS_IMPORTS)
    settings_json = process_settings.model_copy(update={"trust_model": "mc_lstm"}).model_dump_json()
    settings_json = json.loads(settings_json)
    settings_json["admin_password"] = ADMIN_PASSWORD
    out = subprocess.run(
        [sys.executable, str(script), json.dumps(settings_json)],
        capture_output=True,
        text=True,
        timeout=DEADLINE_S,
        cwd=os.getcwd(),
        env={**os.environ, "PYTHONPATH": os.getcwd()},
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "[]", "the web process loaded torch (about 200 MB) it never uses"
