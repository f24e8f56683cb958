"""The batched writer: batches, never holds rows past the flush interval, keeps order, flushes on stop."""

from __future__ import annotations

import datetime as dt
import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from sqlalchemy import Engine, event, func, select
from sqlalchemy.exc import OperationalError

from server.clock import FakeClock
from server.models import EventRow, InputMessage, Sample, SessionRow, Trial, WriterQuarantineRow
from server.persistence import QUARANTINE_AFTER_FAILURES, RETRY_MAX_S, BatchWriter, Deferred


def _seed_session(engine) -> int:
    from sqlalchemy.orm import Session

    from server.models import Participant, Study

    with Session(engine) as s:
        st = Study(name="s")
        s.add(st)
        s.flush()
        p = Participant(study_id=st.id, code="P1")
        s.add(p)
        s.flush()
        row = SessionRow(
            token="t", participant_id=p.id, study_id=st.id, condition_order=["a"], gamma=0.5, participant_index=0
        )
        s.add(row)
        s.commit()
        return row.id


def _trial(session_id: int, tid: str = "t1") -> dict:
    return {
        "id": tid,
        "session_id": session_id,
        "index": 0,
        "condition": "x",
        "controller": "x",
        "gamma": 0.5,
        "trust_model": "constant",
        "seed": 1,
        "status": "running",
        "started_at": dt.datetime.now(dt.UTC),
        "sim_hz": 60.0,
        "ticks": 0,
        "missed_deadlines": 0,
    }


def _count(engine, model) -> int:
    with engine.connect() as c:
        return c.execute(select(func.count()).select_from(model)).scalar_one()


def test_rows_wait_for_the_batch_age_then_flush_within_the_interval(engine) -> None:
    clock = FakeClock()
    w = BatchWriter(engine, flush_interval_s=0.5, clock=clock)
    sid = _seed_session(engine)
    w.insert("trials", _trial(sid))
    clock.advance(0.1)
    assert w.poll() == 0, "a young batch is held back to batch it"
    for i in range(5):
        w.insert("events", {"trial_id": "t1", "tick": i, "t_s": i / 60, "kind": "start", "unix_ms": 0.0})
    clock.advance(0.15)
    assert w.flush_due()
    assert w.poll() == 6
    assert _count(engine, EventRow) == 5
    assert w.stats.max_age_at_flush_ms <= 500.0
    assert w.pending_rows == 0 and w.oldest_age_s() is None


def test_children_queued_before_their_trial_in_one_batch_still_insert(engine) -> None:
    w = BatchWriter(engine, flush_interval_s=0.5, clock=FakeClock())
    sid = _seed_session(engine)
    w.insert("events", {"trial_id": "t2", "tick": 0, "t_s": 0.0, "kind": "start", "unix_ms": 0.0})
    w.insert("trials", _trial(sid, "t2"))
    w.update("trials", "t2", {"status": "completed"})
    assert w.flush() == 3
    with engine.connect() as c:
        assert c.execute(select(Trial.status)).scalar_one() == "completed"


def test_stop_flushes_everything_without_waiting(engine) -> None:
    w = BatchWriter(engine, flush_interval_s=1.0, clock=FakeClock())
    sid = _seed_session(engine)
    w.start()
    w.insert("trials", _trial(sid, "t3"))
    w.stop()
    assert _count(engine, Trial) == 1


def test_a_failed_flush_keeps_the_rows(engine) -> None:
    w = BatchWriter(engine, flush_interval_s=0.5, clock=FakeClock())
    # An event of a trial that does not exist violates the foreign key: the batch fails and is kept
    # (a row error is retried QUARANTINE_AFTER_FAILURES times before anything is quarantined).
    w.insert("events", {"trial_id": "missing", "tick": 0, "t_s": 0.0, "kind": "start", "unix_ms": 0.0})
    assert w.flush() == 0
    assert w.stats.failed_flushes == 1
    assert w.pending_rows == 1
    sid = _seed_session(engine)
    w.insert("trials", _trial(sid, "missing"))
    assert w.flush() == 2


# -- failure handling ------------------------------------------------------------------------------


def _event(tid: str, tick: int) -> dict:
    return {"trial_id": tid, "tick": tick, "t_s": tick / 60, "kind": "tick", "unix_ms": 0.0}


def _input(sid: int, tid: str | None, seq: int) -> dict:
    return {
        "session_id": sid,
        "trial_id": tid,
        "recv_unix_ms": 1.0,
        "client_ts_ms": None,
        "seq": seq,
        "held": [],
        "throttle": None,
        "brake": None,
        "applied_tick": None,
        "applied_unix_ms": None,
        "raw": "{}",
    }


def _flush_until_settled(w: BatchWriter, clock: FakeClock, max_attempts: int = 10) -> None:
    """Flush as the writer thread would (after each backoff) until nothing is pending."""
    for _ in range(max_attempts):
        w.flush()
        if w.pending_rows == 0:
            return
        clock.advance(w.retry_delay_s())
    raise AssertionError(f"still {w.pending_rows} rows pending: {w.stats.last_error}")


def test_an_unbindable_value_is_quarantined_and_its_trial_and_siblings_are_written(engine) -> None:
    """The issue's probe: ``seq`` 10**20 (sqlite raises OverflowError, not a SQLAlchemyError) sent just after
    ``ready``, in the same batch as the trial's own row. The old writer lost the batch and the trial."""
    clock = FakeClock()
    w = BatchWriter(engine, flush_interval_s=0.5, clock=clock)
    sid = _seed_session(engine)
    w.insert("trials", _trial(sid, "t9"))
    w.insert_many("inputs", [_input(sid, "t9", 1), _input(sid, "t9", 10**20), _input(sid, "t9", 3)])
    w.insert_many("events", [_event("t9", i) for i in range(4)])
    w.update("trials", "t9", {"status": "completed"})
    for _ in range(QUARANTINE_AFTER_FAILURES):
        assert w.flush() == 0
        assert w.pending_rows == 9, "a failed flush keeps every row"
        clock.advance(w.retry_delay_s())
    assert w.flush() == 8
    assert w.pending_rows == 0
    with engine.connect() as c:
        assert c.execute(select(Trial.status)).scalar_one() == "completed"
        assert sorted(c.execute(select(InputMessage.seq)).scalars()) == [1, 3]
        (q,) = c.execute(select(WriterQuarantineRow)).all()
    assert _count(engine, EventRow) == 4
    # SQLite's driver refuses the value (OverflowError); PostgreSQL refuses it as out of the bigint range.
    unbindable = ("OverflowError", "out of range")
    assert q.table_name == "inputs" and q.operation == "insert" and any(e in q.error for e in unbindable)
    assert json.loads(q.row_json)["seq"] == 10**20, "the quarantined row is kept whole"
    h = w.health()
    assert h.quarantined_batches == 1 and h.quarantined_rows == 1 and not h.ok
    assert h.last_error is not None and any(e in h.last_error for e in unbindable)


def test_any_exception_keeps_the_rows_and_the_thread_alive(engine) -> None:
    """A value computed at flush time that raises (not a database error at all) is quarantined; the thread lives."""
    clock = FakeClock()
    w = BatchWriter(engine, flush_interval_s=0.5, clock=clock)
    sid = _seed_session(engine)
    w.insert("trials", _trial(sid, "t4"))

    def broken() -> str:
        raise KeyError("no such column")

    w.insert_many(
        "events",
        [{**_event("t4", 0), "detail": Deferred(lambda: "ok")}, {**_event("t4", 1), "detail": Deferred(broken)}],
    )
    _flush_until_settled(w, clock)
    with engine.connect() as c:
        assert c.execute(select(EventRow.detail)).scalars().all() == ["ok"]
        assert "KeyError" in c.execute(select(WriterQuarantineRow.error)).scalar_one()
    assert _count(engine, Trial) == 1


def test_the_writer_thread_survives_a_row_it_cannot_write(engine) -> None:
    w = BatchWriter(engine, flush_interval_s=0.05)
    sid = _seed_session(engine)
    w.start()
    try:
        w.insert("trials", _trial(sid, "t5"))
        w.insert("inputs", _input(sid, "t5", 10**20))
        w.insert("events", _event("t5", 0))
        for _ in range(400):  # bounded: the writer quarantines after 3 failures within about 0.2 s
            if w.pending_rows == 0:
                break
            w._stop.wait(0.01)  # the writer's own clock is real here: wait on it, not on a timing target
        assert w.health().alive, "the writer thread is still running"
        w.insert("events", _event("t5", 1))
    finally:
        w.stop()
    assert _count(engine, EventRow) == 2 and _count(engine, Trial) == 1
    assert w.health().quarantined_rows == 1


@contextmanager
def refused_writes(engine: Engine, how: str) -> Iterator[dict]:
    """While ``state["on"]``, every connection checked out of ``engine`` refuses writes.

    SQLite: its own read-only mode (``query_only``), or a full database (``max_page_count`` at its current
    size). PostgreSQL: read-only transactions (``default_transaction_read_only``, SQLSTATE 25006); a full
    disk cannot be made for one database there, so ``full`` skips on PostgreSQL.
    """
    state = {"on": True}
    postgres = engine.dialect.name == "postgresql"
    if postgres and how == "full":
        pytest.skip("a full disk cannot be simulated for one PostgreSQL database (read_only runs there)")

    def on_checkout(dbapi_conn, _record, _proxy) -> None:  # noqa: ANN001 - DB-API objects
        cur = dbapi_conn.cursor()
        if postgres:
            cur.execute(f"SET default_transaction_read_only = {'on' if state['on'] else 'off'}")
            dbapi_conn.commit()
        elif how == "read_only":
            cur.execute(f"PRAGMA query_only = {1 if state['on'] else 0}")
        else:
            pages = cur.execute("PRAGMA page_count").fetchone()[0]
            cur.execute(f"PRAGMA max_page_count = {pages if state['on'] else 1073741823}")
        cur.close()

    engine.dispose()  # new connections from here on pass the hook at each checkout
    event.listen(engine, "checkout", on_checkout)
    try:
        yield state
    finally:
        event.remove(engine, "checkout", on_checkout)
        engine.dispose()


@pytest.mark.parametrize("how", ["read_only", "full"])
def test_a_read_only_or_full_database_loses_nothing_and_everything_is_written_when_it_is_back(engine, how: str) -> None:
    clock = FakeClock()
    w = BatchWriter(engine, flush_interval_s=0.5, clock=clock)
    sid = _seed_session(engine)
    n_samples = 0
    with refused_writes(engine, how) as db:
        w.insert("trials", _trial(sid, "t6"))
        for tick in range(200):  # enough rows to need new pages: a full database refuses them
            rows = [_sample("t6", tick, v) for v in range(5)]
            w.insert_many("samples", rows)
            n_samples += len(rows)
            clock.advance(1 / 60)
            w.poll()
        h = w.health()
        # (a full database may take the first batches into its free pages; then it refuses)
        assert h.consecutive_failures > 0 and h.pending_rows > 500 and not h.ok
        # SQLite: OperationalError (readonly / full); PostgreSQL: ReadOnlySqlTransaction (SQLSTATE 25006).
        refusals = ("OperationalError", "ReadOnlySqlTransaction")
        assert h.flush_failing and h.last_error is not None and any(e in h.last_error for e in refusals)
        assert h.quarantined_batches == 0, "a database that refuses writes is waited for, never quarantined"
        db["on"] = False
        clock.advance(RETRY_MAX_S)
        assert w.poll() == h.pending_rows
    assert _count(engine, Sample) == n_samples and _count(engine, Trial) == 1
    h = w.health()
    assert h.pending_rows == 0 and h.consecutive_failures == 0 and h.quarantined_batches == 0


def _sample(tid: str, tick: int, v: int) -> dict:
    return {
        "trial_id": tid,
        "tick": tick,
        "t_s": tick / 60,
        "vid": f"v{v}",
        "role": "sv",
        "lane": 0,
        "x_m": 1.0 * tick,
        "y_m": 0.0,
        "speed_mps": 20.0,
        "accel_mps2": 0.0,
        "jerk_mps3": 0.0,
        "heading_rad": 0.0,
        "target_lane": 0,
        "blinker": 0,
    }


def test_a_six_second_outage_logs_a_bounded_number_of_lines_with_capped_backoff(engine, caplog) -> None:
    clock = FakeClock()
    w = BatchWriter(engine, flush_interval_s=0.5, clock=clock)
    sid = _seed_session(engine)
    caplog.set_level(logging.INFO, logger="server.persistence")
    with refused_writes(engine, "read_only") as db:
        w.insert("trials", _trial(sid, "t7"))
        for _ in range(600):  # 6 s in 10 ms steps, as the writer thread polls
            w.insert("events", _event("t7", 0))
            clock.advance(0.01)
            w.poll()
        attempts = w.stats.failed_flushes
        db["on"] = False
        clock.advance(RETRY_MAX_S)
        w.poll()
    assert w.pending_rows == 0 and _count(engine, EventRow) == 600
    # Backoff 50 ms doubling, capped at 5 s: attempts near 0.25, 0.3, 0.4, 0.6, 1.0, 1.8, 3.4 and 6.6 s.
    assert 5 <= attempts <= 9, attempts
    records = [r for r in caplog.records if r.name == "server.persistence"]
    with_traceback = [r for r in records if r.exc_info]
    assert len(with_traceback) == 1, "one traceback per outage"
    assert len(records) <= 4, [r.getMessage() for r in records]  # traceback, <= 2 summaries, recovery
    assert "recovered" in records[-1].getMessage()
    lines = sum(len(caplog.handler.format(r).splitlines()) for r in records)
    assert lines < 80, lines


def test_backoff_doubles_from_50_ms_to_a_5_s_cap(engine) -> None:
    clock = FakeClock()
    w = BatchWriter(engine, flush_interval_s=0.5, clock=clock)
    delays = []
    with refused_writes(engine, "read_only"):
        w.insert("events", _event("x", 0))
        clock.advance(w.batch_age_s)
        for _ in range(10):
            w.flush()
            delays.append(w.retry_delay_s())
            assert not w.flush_due() or w.retry_delay_s() == 0
            clock.advance(w.retry_delay_s())
            assert w.flush_due()
    assert delays[:4] == pytest.approx([0.05, 0.1, 0.2, 0.4]) and delays[-1] == RETRY_MAX_S


def test_postgresqls_read_only_and_disk_full_states_are_transient_and_an_integrity_error_is_not() -> None:
    import psycopg.errors as pg
    from sqlalchemy.exc import IntegrityError, InternalError

    from server.persistence import is_transient

    read_only = InternalError(
        "INSERT", {}, pg.ReadOnlySqlTransaction("cannot execute INSERT in a read-only transaction")
    )
    assert read_only.orig.sqlstate == "25006" and is_transient(read_only)
    full = OperationalError("INSERT", {}, pg.DiskFull("could not extend file"))
    assert is_transient(full)
    fk = IntegrityError("INSERT", {}, pg.ForeignKeyViolation("violates foreign key constraint"))
    assert not is_transient(fk) and not is_transient(OverflowError("Python int too large to convert to SQLite INTEGER"))


def test_quarantined_rows_wait_in_memory_until_the_quarantine_table_takes_them(engine, caplog) -> None:
    clock = FakeClock()
    w = BatchWriter(engine, flush_interval_s=0.5, clock=clock)
    sid = _seed_session(engine)
    WriterQuarantineRow.__table__.drop(engine)  # a database that cannot take the quarantined row either
    caplog.set_level(logging.ERROR, logger="server.persistence")
    w.insert("trials", _trial(sid, "t8"))
    w.insert("inputs", _input(sid, "t8", 10**20))
    for _ in range(50):
        w.flush()
        clock.advance(0.1)
    assert _count(engine, Trial) == 1 and w.pending_rows == 1, "the bad row is kept, everything else written"
    assert sum("could not store" in r.getMessage() for r in caplog.records) <= 2, "rate-limited"
    WriterQuarantineRow.__table__.create(engine)
    w.flush()
    assert w.pending_rows == 0 and _count(engine, WriterQuarantineRow) == 1
