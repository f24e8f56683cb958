"""Study records and their participants: create and list studies, sessions in bulk, links, reissue, delete.

A session's protocol life is ``server.study`` (its creation and pages), ``server.study_steps`` and
``server.answers``; this module is the researcher's side of a study. Every function takes the
request's DB session and leaves the commit to the caller; steering a live session
(``server.steering``) calls the runtime too.
"""

from __future__ import annotations

import re
import string
from collections import Counter
from dataclasses import dataclass

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from questionnaires import Protocol
from server import crud, study
from server.errors import SessionStateError
from server.models import (
    Decision,
    EventRow,
    InputMessage,
    Participant,
    Response,
    Sample,
    SessionRow,
    Study,
    TickTiming,
    Trial,
    TrialMetricsRow,
)
from server.security import new_session_token

MAX_BULK_SESSIONS = 500
"""Most sessions one bulk request creates (a study of 36 needs one request)."""
PATTERN_FIELD = "n"
"""The one replacement field of a code pattern: ``P{n:03d}`` gives P001, P002, ..."""


class DuplicateStudyError(SessionStateError):
    """A study of that name exists already (409)."""


class CodeListError(ValueError):
    """A code pattern or pasted list that gives no usable codes; the message says why (422)."""


class NotDeletableError(SessionStateError):
    """Only test sessions and the sessions of demo studies can be deleted (409)."""


@dataclass(frozen=True, slots=True)
class ConditionTally:
    """Sessions of one condition order in a study."""

    condition_order: tuple[str, ...]
    sessions: int
    completed: int
    """Sessions at the end of their protocol (phase ``done``); test sessions are not counted."""


def create_study(
    *,
    db: Session,
    name: str,
    protocol: Protocol,
    description: str = "",
    target_n: int | None = None,
    is_demo: bool = False,
) -> Study:
    """A new study with a snapshot of ``protocol``; ``DuplicateStudyError`` when the name is taken."""
    crud.check_name("study name", name)
    if db.scalar(select(Study.id).where(Study.name == name)) is not None:
        raise DuplicateStudyError(f"a study named {name!r} exists already; choose another name")
    row = Study(
        name=name,
        description=description,
        target_n=target_n,
        is_demo=is_demo or name in crud.DEMO_STUDY_NAMES,
        protocol_id=protocol.id,
        protocol_version=protocol.version,
        protocol_snapshot=protocol.model_dump_json(),
        counterbalancing=protocol.blocks.order.scheme,
    )
    db.add(row)
    db.flush()
    return row


def session_counts(*, db: Session) -> dict[int, tuple[int, int]]:
    """Study id -> (sessions, sessions done)."""
    out: dict[int, tuple[int, int]] = {}
    for sid, phase, n in db.execute(
        select(SessionRow.study_id, SessionRow.phase, func.count()).group_by(SessionRow.study_id, SessionRow.phase)
    ):
        total, done = out.get(sid, (0, 0))
        out[sid] = (total + n, done + (n if phase == "done" else 0))
    return out


# -- codes -------------------------------------------------------------------------------


def codes_from_pattern(pattern: str, count: int, start: int = 1) -> list[str]:
    """``count`` codes from ``pattern`` with ``{n}`` (a format field: ``P{n:03d}``) numbered from ``start``."""
    if not 1 <= count <= MAX_BULK_SESSIONS:
        raise CodeListError(f"make between 1 and {MAX_BULK_SESSIONS} sessions at once (asked for {count})")
    fields = [f for _lit, f, _spec, _conv in string.Formatter().parse(pattern) if f is not None]
    if fields != [PATTERN_FIELD]:
        raise CodeListError(
            f"the pattern {pattern!r} needs exactly one {{n}} field (for example P{{n:03d}} gives P001, P002, ...)"
        )
    try:
        codes = [pattern.format(n=n) for n in range(start, start + count)]
    except (ValueError, IndexError, KeyError) as err:
        raise CodeListError(f"the pattern {pattern!r} cannot be filled in: {err}") from None
    return check_codes(codes)


def parse_code_list(text: str) -> list[str]:
    """The codes of a pasted list: one per line, or separated by commas, semicolons or spaces."""
    codes = [c for c in re.split(r"[\s,;]+", text) if c]
    if not codes:
        raise CodeListError("the list holds no codes; paste one code per line")
    if len(codes) > MAX_BULK_SESSIONS:
        raise CodeListError(f"make at most {MAX_BULK_SESSIONS} sessions at once (the list holds {len(codes)})")
    return check_codes(codes)


def check_codes(codes: list[str]) -> list[str]:
    """``codes`` when each is a valid code and none repeats; ``CodeListError`` naming the bad ones."""
    from server.schemas import NAME_PATTERN

    bad = [c for c in codes if len(c) > 64 or not re.fullmatch(NAME_PATTERN, c)]
    if bad:
        raise CodeListError(
            f"not a valid participant code: {', '.join(repr(c) for c in bad[:10])}; use letters, digits, "
            "'_', '.' and '-' (at most 64), starting with a letter or a digit"
        )
    repeated = sorted(c for c, k in Counter(codes).items() if k > 1)
    if repeated:
        raise CodeListError(f"these codes appear more than once: {', '.join(repeated[:10])}")
    return codes


def create_sessions(
    *, db: Session, study_row: Study, codes: list[str], protocol: Protocol, default_gamma: float, is_test: bool
) -> list[SessionRow]:
    """One session per code, all or none: a code the study has already refuses the whole batch (409)."""
    taken = sorted(
        db.scalars(
            select(Participant.code)
            .join(SessionRow, SessionRow.participant_id == Participant.id)
            .where(Participant.study_id == study_row.id, Participant.code.in_(codes))
        )
    )
    if taken and not study_row.is_demo:
        raise study.DuplicateCodeError(
            f"study {study_row.name!r} has these participant codes already: {', '.join(taken[:20])}"
            f"{' ...' if len(taken) > 20 else ''}; nothing was created"
        )
    return [
        study.create_session_in(
            db=db, study=study_row, participant_code=c, protocol=protocol, default_gamma=default_gamma, is_test=is_test
        )
        for c in codes
    ]


# -- links -------------------------------------------------------------------------------


def reissue_link(*, db: Session, row: SessionRow) -> str:
    """A new token for the session; the old link stops working at once. Returns the new token."""
    row.token = new_session_token()
    db.flush()
    return row.token


def close_row(*, db: Session, row: SessionRow) -> None:
    """Close a session that has no live runtime: its row says ``closed`` (``server.steering`` closes live ones)."""
    row.phase = "closed"
    db.flush()


def delete_session(*, db: Session, row: SessionRow, study_row: Study) -> None:
    """Delete a test session (or a demo study's) and every row it made; ``NotDeletableError`` otherwise.

    The caller has stopped its runtime and flushed its writer first, so no buffered row arrives later.
    """
    if not (row.is_test or study_row.is_demo):
        raise NotDeletableError(
            f"session {row.id} is a study session, not a test session: only test sessions and demo studies' "
            "sessions can be deleted (close it instead)"
        )
    trial_ids = select(Trial.id).where(Trial.session_id == row.id).scalar_subquery()
    for model in (TrialMetricsRow, Sample, Decision, EventRow, TickTiming):
        db.execute(delete(model).where(model.trial_id.in_(trial_ids)))
    db.execute(delete(InputMessage).where(InputMessage.session_id == row.id))
    db.execute(delete(Response).where(Response.session_id == row.id))
    db.execute(delete(Trial).where(Trial.session_id == row.id))
    participant_id = row.participant_id
    db.delete(row)
    db.flush()
    db.execute(delete(Participant).where(Participant.id == participant_id))
    db.flush()


# -- tallies -----------------------------------------------------------------------------


def tally_conditions(*, db: Session, study_id: int) -> list[ConditionTally]:
    """Sessions and completed participants per condition order (test sessions left out), orders sorted."""
    per: dict[tuple[str, ...], list[int]] = {}
    for order, phase in db.execute(
        select(SessionRow.condition_order, SessionRow.phase).where(
            SessionRow.study_id == study_id, SessionRow.is_test.is_(False)
        )
    ):
        n = per.setdefault(tuple(order), [0, 0])
        n[0] += 1
        n[1] += phase == "done"
    return [ConditionTally(k, v[0], v[1]) for k, v in sorted(per.items())]
