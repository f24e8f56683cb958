"""One writer of ``sessions.phase`` per step: a phase change the runtime queued at a step never lands after
the answers API has moved the session past that step (the issue's fast client: the database said
``questionnaire`` while the runtime said ``ready``)."""

from __future__ import annotations

import dataclasses

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from questionnaires import Step, load_protocol
from server.clock import FakeClock
from server.models import SessionRow
from server.persistence import BatchWriter
from server.runtime.params import RuntimeParams
from server.runtime.session import SessionRuntime
from tests.server.test_runtime import _seed_session
from tgld.scenario import load_scenario

STEPS = [
    Step(0, "trial", "trial:b1:t1", condition="gap_acceptance", block=1, trial=1),
    Step(1, "questionnaire", "jian:b1:t1", instrument_id="jian_trust", rates_step=0, block=1, trial=1),
    Step(2, "trial", "trial:b1:t2", condition="gap_acceptance", block=1, trial=2),
    Step(3, "end", "end"),
]
"""A drive, the questionnaire that rates it, a second drive, the end."""


def _db_phase(engine, sid: int) -> tuple[str, int]:
    with Session(engine) as db:
        row = db.scalar(select(SessionRow).where(SessionRow.id == sid))
        return row.phase, row.current_step


def test_a_fast_answer_after_a_drive_is_not_overwritten_by_the_runtimes_delayed_phase_write(engine) -> None:
    clock = FakeClock()
    sid = _seed_session(engine)
    writer = BatchWriter(engine, flush_interval_s=0.5, clock=clock)  # not started: the test decides when it flushes
    rt = SessionRuntime(
        session_id=sid,
        token="tok",
        scenario=dataclasses.replace(load_scenario(), timeout_s=1.0),
        steps=STEPS,
        protocol=load_protocol(),
        gamma=0.5,
        writer=writer,
        clock=clock,
        params=RuntimeParams(),
    )
    with Session(engine) as db:  # the session is at its first drive, as the API left it
        db.execute(update(SessionRow).where(SessionRow.id == sid).values(current_step=0, phase="ready"))
        db.commit()
    rt.connect()
    rt.page_ready()
    rt.run(until_s=clock.now() + 30.0)
    assert rt.phase == "questionnaire" and rt.step_index == 1
    assert _db_phase(engine, sid) == ("questionnaire", 1), "the step move is written before it is published"
    assert writer.pending_rows > 0, "the runtime's own phase write is still queued (the race's window)"

    # The fast client: its answers arrive before the writer's next flush. The API stores them and moves the
    # pointer and phase on in one transaction (study.submit_answers), then tells the runtime.
    with Session(engine) as db:
        db.execute(update(SessionRow).where(SessionRow.id == sid).values(current_step=2, phase="ready"))
        db.commit()
    rt.advance_to(2, gamma=0.5, gamma_source="default")
    assert rt.phase == "ready"

    writer.flush()  # the delayed flush of what the runtime queued at step 1
    assert _db_phase(engine, sid) == ("ready", 2), "the database agrees with the runtime"

    rt.page_ready()  # and the runtime's own phase writes at its new step still land
    assert rt.phase == "driving"
    writer.flush()
    assert _db_phase(engine, sid) == ("driving", 2)
