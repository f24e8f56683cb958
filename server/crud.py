"""Database reads and writes of the API and the CLI. Keyword-only arguments throughout."""

from __future__ import annotations

import logging
import re

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.errors import UnknownSessionError
from server.models import AdminCredential, AuditEntry, Participant, SessionRow, Study
from server.security import generate_password, hash_password, verify_password

logger = logging.getLogger(__name__)

DEMO_STUDY_NAMES = frozenset({"demo"})
"""Studies flagged ``is_demo`` when created (``tgld serve`` makes its demo session in ``demo``)."""


def check_name(kind: str, value: str) -> str:
    """``value`` when it follows ``schemas.NAME_PATTERN`` (the API checks it first); ``ValueError`` otherwise."""
    from server.schemas import NAME_PATTERN

    if not re.fullmatch(NAME_PATTERN, value):
        raise ValueError(f"{kind} {value!r}: use letters, digits, '_', '.' and '-', starting with a letter or a digit")
    return value


def get_or_create_study(*, db: Session, name: str) -> Study:
    """The study called ``name``, created when missing."""
    study = db.scalar(select(Study).where(Study.name == name))
    if study is None:
        study = Study(name=check_name("study name", name), is_demo=name in DEMO_STUDY_NAMES)
        db.add(study)
        db.flush()
    return study


def get_or_create_participant(*, db: Session, study: Study, code: str) -> Participant:
    """The participant ``code`` of ``study``, created when missing."""
    p = db.scalar(select(Participant).where(Participant.study_id == study.id, Participant.code == code))
    if p is None:
        p = Participant(study_id=study.id, code=check_name("participant code", code))
        db.add(p)
        db.flush()
    return p


def get_session_by_token(*, db: Session, token: str) -> SessionRow:
    """The session of ``token``; ``UnknownSessionError`` when there is none."""
    row = db.scalar(select(SessionRow).where(SessionRow.token == token))
    if row is None:
        raise UnknownSessionError("no session has this link; check the link you were given")
    return row


def list_sessions(*, db: Session, study_id: int | None = None) -> list[tuple[SessionRow, str, str]]:
    """Every session (of one study with ``study_id``) with its participant code and study name, newest first."""
    q = (
        select(SessionRow, Participant.code, Study.name)
        .join(Participant, Participant.id == SessionRow.participant_id)
        .join(Study, Study.id == SessionRow.study_id)
        .order_by(SessionRow.id.desc())
    )
    if study_id is not None:
        q = q.where(SessionRow.study_id == study_id)
    return [(r, code, study) for r, code, study in db.execute(q).all()]


def participant_codes(*, db: Session, session_ids: list[int]) -> list[tuple[int, str]]:
    """(session id, participant code) of each of ``session_ids``."""
    q = (
        select(SessionRow.id, Participant.code)
        .join(Participant, Participant.id == SessionRow.participant_id)
        .where(SessionRow.id.in_(session_ids))
    )
    return [(sid, code) for sid, code in db.execute(q).all()]


def session_with_code(*, db: Session, session_id: int) -> tuple[SessionRow, str, Study] | None:
    """The session ``session_id`` with its participant code and study; None when there is none."""
    got = db.execute(
        select(SessionRow, Participant.code, Study)
        .join(Participant, Participant.id == SessionRow.participant_id)
        .join(Study, Study.id == SessionRow.study_id)
        .where(SessionRow.id == session_id)
    ).one_or_none()
    return None if got is None else (got[0], got[1], got[2])


def audit(
    *,
    db: Session,
    actor: str,
    action: str,
    study_id: int | None = None,
    session_id: int | None = None,
    participant_code: str | None = None,
    trial_id: str | None = None,
    detail: str = "",
) -> AuditEntry:
    """Record a researcher's action (who, what, when) in ``audit_log``; committed with the request."""
    entry = AuditEntry(
        actor=actor,
        action=action,
        study_id=study_id,
        session_id=session_id,
        participant_code=participant_code,
        trial_id=trial_id,
        detail=detail,
    )
    db.add(entry)
    db.flush()
    logger.info("audit: %s %s (study %s, session %s) %s", actor, action, study_id, session_id, detail)
    return entry


def list_audit(*, db: Session, study_id: int | None = None, limit: int = 200) -> list[AuditEntry]:
    """The newest ``limit`` audit entries (of one study with ``study_id``), newest first."""
    q = select(AuditEntry).order_by(AuditEntry.id.desc()).limit(limit)
    if study_id is not None:
        q = q.where(AuditEntry.study_id == study_id)
    return list(db.scalars(q))


def ensure_admin(*, db: Session, username: str, password: str | None) -> str | None:
    """Make sure ``username`` can log in.

    With ``password``, its hash is stored (replacing an older one). Without,
    an existing credential is kept, or a password is generated, stored and
    returned so that the caller can show it once. Returns the generated
    password, else None.
    """
    cred = db.scalar(select(AdminCredential).where(AdminCredential.username == username))
    if password is not None:
        if cred is None:
            db.add(AdminCredential(username=username, password_hash=hash_password(password)))
        elif not verify_password(password, cred.password_hash):
            cred.password_hash = hash_password(password)
        db.flush()
        return None
    if cred is not None:
        return None
    generated = generate_password()
    db.add(AdminCredential(username=username, password_hash=hash_password(generated)))
    db.flush()
    return generated


def check_admin(*, db: Session, username: str, password: str) -> bool:
    """Whether the credentials are valid."""
    cred = db.scalar(select(AdminCredential).where(AdminCredential.username == username))
    if cred is None:
        # Hash anyway so that a wrong user name costs as long as a wrong password.
        verify_password(password, hash_password("x"))
        return False
    return verify_password(password, cred.password_hash)
