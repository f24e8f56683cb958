"""Recovery after a crash: trials left running become interrupted and their sessions move on.

Called at the server's start (``server.app``) for every session, and by the runtime manager
(``server.manager``) for one session whose worker process died while the server runs on.
"""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from questionnaires import step_after_interruption
from server.models import EventRow, SessionRow, Trial, utcnow
from server.study import StudyProtocol, ensure_snapshot, session_protocol
from server.study_steps import phase_for_step


def recover_interrupted(
    *, db: Session, study: StudyProtocol, session_id: int | None = None, reason: str = "server stopped without shutdown"
) -> int:
    """After a crash: trials left running or paused become interrupted, and their sessions move on as
    the protocol's interruption policy says; a drive that had ended (pull-over) counts as complete.

    ``session_id`` limits this to one session (its worker process died while the server runs on).
    Returns the number of trials marked. A clean shutdown has already done this.
    """
    trials = select(Trial).where(Trial.status.in_(("running", "paused")))
    sessions = select(SessionRow).where(SessionRow.phase.in_(("driving", "paused", "pull_over")))
    if session_id is not None:
        trials = trials.where(Trial.session_id == session_id)
        sessions = sessions.where(SessionRow.id == session_id)
    stale = db.scalars(trials).all()
    for tr in stale:
        tr.status = "interrupted"
        tr.end_reason = reason[:64]
        tr.ended_at = utcnow()
        db.add(
            EventRow(
                trial_id=tr.id,
                tick=tr.ticks,
                t_s=0.0,
                kind="interrupt",
                detail=reason,
                unix_ms=utcnow().timestamp() * 1e3,
            )
        )
    db.flush()
    rows = db.scalars(sessions).all()
    for row in rows:
        ensure_snapshot(db=db, row=row, protocol=study.protocol)
        protocol, steps = session_protocol(row)
        if row.current_step >= len(steps):
            row.phase = "done"
            continue
        step = steps[row.current_step]
        last = db.scalar(
            select(Trial)
            .where(Trial.session_id == row.id, Trial.step_index == step.index)
            .order_by(Trial.attempt.desc())
            .limit(1)
        )
        if row.phase == "pull_over" and last is not None and last.status != "interrupted":
            nxt = row.current_step + 1  # the drive had ended; only the stop was cut off
        elif last is not None:
            nxt = step_after_interruption(protocol, step, last.attempt)
        else:
            nxt = row.current_step
        row.current_step = nxt
        phase = phase_for_step(steps, nxt)
        row.phase = "trial_end" if phase == "ready" and nxt != step.index else phase
    return len(stale)
