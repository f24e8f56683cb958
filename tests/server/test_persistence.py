"""The batched writer: batches, never holds rows past the flush interval, keeps order, flushes on stop."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import func, select

from server.clock import FakeClock
from server.models import EventRow, SessionRow, Trial
from server.persistence import BatchWriter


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
    # An event of a trial that does not exist violates the foreign key: the batch fails and is kept.
    w.insert("events", {"trial_id": "missing", "tick": 0, "t_s": 0.0, "kind": "start", "unix_ms": 0.0})
    assert w.flush() == 0
    assert w.stats.failed_flushes == 1
    assert w.pending_rows == 1
    sid = _seed_session(engine)
    w.insert("trials", _trial(sid, "missing"))
    assert w.flush() == 2
