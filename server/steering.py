"""A researcher's steering of a session: interrupt a drive then repeat or skip it, close the session,
reissue its link, delete a test session. Each goes to the live runtime when there is one, else to the
row, and each is written to the audit log (who, what, when) in the request's transaction.

The participant's page is told through the runtime's snapshot: the phases ``held`` and ``closed``
(``server.manager.PHASE_MESSAGES``) or a ``notice`` for a page whose link stopped working.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.orm import Session

from server import crud, studies
from server.errors import SessionStateError
from server.manager import RuntimeManager
from server.models import SessionRow, Study
from server.persistence import BatchWriter

DRIVE_ACTIONS = ("interrupt", "repeat", "skip")
"""Steering of the current drive (``SessionRuntime.steer``)."""
NOTICE_RELINKED = "This link has been replaced by a new one. Please use the new link the researcher gives you."
"""What the page of a reissued link shows."""
NOTICE_DELETED = "The researcher has removed this test session. You can close this page."
"""What the page of a deleted test session shows."""


class ConfirmationError(ValueError):
    """A deletion whose confirmation does not repeat the session's participant code (422)."""


@dataclass(frozen=True, slots=True)
class Target:
    """The session a researcher steers: its row, participant code and study."""

    row: SessionRow
    code: str
    study: Study


def target(*, db: Session, session_id: int) -> Target:
    """The session ``session_id``; ``LookupError`` when there is none."""
    got = crud.session_with_code(db=db, session_id=session_id)
    if got is None:
        raise LookupError(f"no session {session_id}")
    return Target(*got)


def _audit(db: Session, t: Target, actor: str, action: str, detail: str = "", trial_id: str | None = None) -> None:
    crud.audit(
        db=db,
        actor=actor,
        action=action,
        study_id=t.study.id,
        session_id=t.row.id,
        participant_code=t.code,
        trial_id=trial_id,
        detail=detail,
    )


def steer_drive(*, db: Session, manager: RuntimeManager, t: Target, actor: str, action: str) -> str:
    """Interrupt, repeat or skip the current drive; the session's phase after it."""
    if action not in DRIVE_ACTIONS:
        raise ValueError(f"unknown action {action!r}; one of {DRIVE_ACTIONS}")
    rt = manager.get(t.row.token)
    if rt is None:
        if action == "interrupt":
            raise SessionStateError(f"no drive is running to interrupt (the session is {t.row.phase}, not active)")
        if t.row.phase != "held":
            raise SessionStateError(f"{action} needs an interrupted drive (the session is {t.row.phase})")
        rt = manager.load(t.row.token)  # a held session that was retired as idle
    snap = rt.snapshot()
    step, trial_id = snap.get("step_index"), snap.get("trial_id")
    phase = rt.steer(action)
    _audit(db, t, actor, action, f"step {step}: now {phase}", trial_id if isinstance(trial_id, str) else None)
    return phase


def close(*, db: Session, manager: RuntimeManager, t: Target, actor: str) -> str:
    """Close the session for good: a running drive is interrupted; the page says the session is closed."""
    rt = manager.get(t.row.token)
    if rt is not None:
        trial_id = rt.snapshot().get("trial_id")
        rt.steer("close")
    else:
        if t.row.phase == "closed":
            raise SessionStateError("the session is closed already")
        trial_id = None
        studies.close_row(db=db, row=t.row)
    _audit(db, t, actor, "close", "session closed", trial_id if isinstance(trial_id, str) else None)
    return "closed"


def _detach(manager: RuntimeManager, writer: BatchWriter, token: str, notice: str) -> None:
    """Tell the page of ``token`` ``notice`` and stop its runtime; every buffered row is written after."""
    rt = manager.get(token)
    if rt is not None:
        try:
            rt.steer("detach", notice)
        except SessionStateError:
            pass  # closed already: the page says so
        manager.retire(token)
    writer.flush()


def reissue(*, db: Session, manager: RuntimeManager, writer: BatchWriter, t: Target, actor: str) -> str:
    """A new link for the session; the old one stops working at once (its open page is told). The new token."""
    _detach(manager, writer, t.row.token, NOTICE_RELINKED)
    db.refresh(t.row)  # the runtime may have moved the step as it let go of the drive
    token = studies.reissue_link(db=db, row=t.row)
    _audit(db, t, actor, "reissue", "new link; the old one no longer opens the session")
    return token


def delete(*, db: Session, manager: RuntimeManager, writer: BatchWriter, t: Target, actor: str, confirm: str) -> None:
    """Delete a test session and its rows once ``confirm`` repeats its participant code."""
    if confirm != t.code:
        raise ConfirmationError(f"to delete session {t.row.id}, confirm with its participant code {t.code!r}")
    if not (t.row.is_test or t.study.is_demo):
        studies.delete_session(db=db, row=t.row, study_row=t.study)  # raises NotDeletableError
    _detach(manager, writer, t.row.token, NOTICE_DELETED)
    db.refresh(t.row)
    session_id = t.row.id
    studies.delete_session(db=db, row=t.row, study_row=t.study)
    crud.audit(
        db=db,
        actor=actor,
        action="delete",
        study_id=t.study.id,
        session_id=session_id,
        participant_code=t.code,
        detail="test session deleted with its trials, samples, inputs and answers",
    )
