"""The study protocol inside the server: sessions as page sequences, answers, gamma and trust groups.

The protocol file (``questionnaires.load_protocol``) is loaded once at
start-up and its conditions are checked against ``tgld.scenario.CONTROLLERS``.
Each session stores a snapshot of it, its participant index, its expanded
steps and its counterbalanced block order, so editing the file mid-study
does not renumber sessions already under way (``docs/protocol_server.md``).

Questionnaire steps are answered through the API (``server.answers``, one
transaction); drive steps are run by the session runtime. The step pointer
``sessions.current_step`` only moves forward: the API moves it past a
questionnaire, the runtime past a drive.

This module holds a session's creation from its study's snapshot, that snapshot, and the page
definition of its steps. What the steps mean (phases, labels) is ``server.study_steps``; study
records, participants in bulk, link reissues and deletions are in ``server.studies``.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from questionnaires import (
    DEFAULT_PROTOCOL_PATH,
    Instrument,
    Protocol,
    ProtocolError,
    Step,
    condition_order,
    expand_steps,
    load_instrument,
    load_protocol,
)
from server.errors import SessionStateError, SettingsError
from server.models import Participant, SessionRow, Study, utcnow
from server.security import new_session_token
from server.study_steps import FORM_KINDS, drive_label, phase_for_step, step_from_dict, step_to_dict

logger = logging.getLogger(__name__)

MAX_INDEX_RETRIES = 5
"""Attempts at taking the next participant index when two sessions are created at once."""


@dataclass(frozen=True, slots=True)
class StudyProtocol:
    """The protocol the server creates sessions with, and its instruments."""

    protocol: Protocol
    path: Path
    instruments: Mapping[str, Instrument]


def load_study_protocol(path: Path | None) -> StudyProtocol:
    """Load the protocol file and its instruments; ``SettingsError`` with a clear message when unusable.

    Every condition (blocks and practice) must be one of ``tgld.scenario.CONTROLLERS``.
    """
    from tgld.scenario import CONTROLLERS

    p = Path(path) if path is not None else DEFAULT_PROTOCOL_PATH
    try:
        protocol = load_protocol(p)
    except ProtocolError as err:
        raise SettingsError(f"TGLD_PROTOCOL_PATH: {err}") from None
    check_conditions(protocol, p, CONTROLLERS)
    instruments = {iid: load_instrument(iid) for iid in protocol.instrument_ids()}
    return StudyProtocol(protocol, p, instruments)


def check_conditions(protocol: Protocol, path: Path, controllers: tuple[str, ...]) -> None:
    """``SettingsError`` naming every condition of ``protocol`` that is not a known SV controller."""
    used = list(protocol.blocks.conditions)
    used += [pg.condition for pg in protocol.sequence if pg.kind == "practice"]
    unknown = sorted({c for c in used if c not in controllers})
    if unknown:
        raise SettingsError(
            f"protocol {path}: unknown condition(s) {unknown}; a condition names the SV controller, "
            f"one of {list(controllers)}"
        )


@functools.lru_cache(maxsize=64)
def parse_protocol_snapshot(snapshot: str) -> Protocol:
    """A stored protocol snapshot (a session's or a study's), parsed once per text."""
    return Protocol.model_validate_json(snapshot)


def session_protocol(row: SessionRow) -> tuple[Protocol, list[Step]]:
    """The session's own protocol snapshot and steps."""
    if row.protocol_snapshot is None or row.steps is None:
        raise SessionStateError(f"session {row.id} has no protocol snapshot; call ensure_snapshot first")
    return parse_protocol_snapshot(row.protocol_snapshot), [step_from_dict(s) for s in row.steps]


def ensure_snapshot(*, db: Session, row: SessionRow, protocol: Protocol) -> None:
    """Give a session created before migration 0002 the server's protocol (its steps from step 0)."""
    if row.protocol_snapshot is not None and row.steps is not None:
        return
    _apply_protocol(row, protocol)
    logger.warning(
        "session %d had no protocol snapshot; it now follows protocol %s v%d", row.id, protocol.id, protocol.version
    )
    db.flush()


def _apply_protocol(row: SessionRow, protocol: Protocol) -> None:
    row.protocol_id = protocol.id
    row.protocol_version = protocol.version
    row.protocol_snapshot = protocol.model_dump_json()
    row.steps = [step_to_dict(s) for s in expand_steps(protocol, row.participant_index)]
    row.condition_order = list(condition_order(protocol, row.participant_index))


# -- sessions ------------------------------------------------------------------------------


class DuplicateCodeError(SessionStateError):
    """A participant code that already has a session in its study (the API answers 409)."""


def study_protocol(*, db: Session, study: Study, fallback: Protocol) -> Protocol:
    """The protocol the study's new sessions follow: its snapshot; a study without one takes ``fallback``'s.

    The snapshot is taken when the study is made (``server.studies.create_study``); a study made
    before migration 0004 without sessions, or by a session link on the command line, takes the
    server's protocol at its first session and keeps it.
    """
    if study.protocol_snapshot is None:
        study.protocol_snapshot = fallback.model_dump_json()
        study.protocol_id = fallback.id
        study.protocol_version = fallback.version
        study.counterbalancing = fallback.blocks.order.scheme
        db.flush()
        return fallback
    return parse_protocol_snapshot(study.protocol_snapshot)


def _free_demo_code(db: Session, study: Study, code: str) -> str:
    """``code`` or, when taken, ``code-2``, ``code-3``, ...: a demo study's repeated code (``tgld serve``'s)."""
    taken = set(db.scalars(select(Participant.code).where(Participant.study_id == study.id)))
    k, out = 2, code
    while out in taken:
        out = f"{code}-{k}"[:64]
        k += 1
    return out


def create_session(
    *,
    db: Session,
    participant_code: str,
    study_name: str,
    protocol: Protocol,
    default_gamma: float,
    is_test: bool = False,
) -> SessionRow:
    """A new session with a fresh token, the next participant index of its study and the study's steps.

    The session follows its study's protocol snapshot (``protocol`` when the study is new or has
    none). A participant code has one session per study: a code already used gets
    ``DuplicateCodeError`` (reissue its link instead), and a unique constraint on the session's
    participant keeps two concurrent creations of one code from both succeeding. In a demo study a
    used code becomes ``CODE-2``, ``CODE-3``, ... instead (``tgld serve`` makes a fresh demo).

    The participant index is the number of sessions the study had before this
    one (creation order, 0-based). A unique constraint on (study, index)
    keeps two concurrent creations from sharing an index; the loser retries.
    """
    from server import crud

    study = crud.get_or_create_study(db=db, name=study_name)
    return create_session_in(
        db=db,
        study=study,
        participant_code=participant_code,
        protocol=protocol,
        default_gamma=default_gamma,
        is_test=is_test,
    )


def _refuse_taken(db: Session, study: Study, code: str) -> None:
    taken = db.scalar(
        select(SessionRow.id)
        .join(Participant, Participant.id == SessionRow.participant_id)
        .where(Participant.study_id == study.id, Participant.code == code)
    )
    if taken is not None:
        raise DuplicateCodeError(
            f"participant code {code!r} already has a session in study {study.name!r} (session {taken}); "
            "choose another code, or reissue that session's link"
        )


def create_session_in(
    *, db: Session, study: Study, participant_code: str, protocol: Protocol, default_gamma: float, is_test: bool = False
) -> SessionRow:
    """``create_session`` in a study row already at hand (the bulk creation makes many)."""
    from server import crud

    protocol = study_protocol(db=db, study=study, fallback=protocol)
    if study.is_demo:
        participant_code = _free_demo_code(db, study, participant_code)
    _refuse_taken(db, study, participant_code)
    try:
        with db.begin_nested():
            participant = crud.get_or_create_participant(db=db, study=study, code=participant_code)
    except IntegrityError:  # the same code created concurrently
        _refuse_taken(db, study, participant_code)
        raise
    for _attempt in range(MAX_INDEX_RETRIES):
        index = db.scalar(select(func.count()).select_from(SessionRow).where(SessionRow.study_id == study.id))
        row = SessionRow(
            token=new_session_token(),
            participant_id=participant.id,
            study_id=study.id,
            participant_index=int(index or 0),
            gamma=default_gamma,
            gamma_source="default",
            phase="questionnaire",
            current_step=0,
            is_test=is_test,
            step_started_at=utcnow(),
        )
        _apply_protocol(row, protocol)
        row.phase = phase_for_step([step_from_dict(s) for s in row.steps or []], 0)
        try:
            with db.begin_nested():
                db.add(row)
                db.flush()
        except IntegrityError:
            _refuse_taken(db, study, participant_code)  # the same code's session made concurrently
            logger.info("participant index %s of study %s taken concurrently; retrying", index, study.name)
            continue
        logger.info(
            "session %d created for participant %s in study %s (index %d, order %s)",
            row.id,
            participant_code,
            study.name,
            row.participant_index,
            row.condition_order,
        )
        return row
    raise SessionStateError(f"could not assign a participant index in study {study.name!r}; try again")


def public_step(row: SessionRow, study: StudyProtocol) -> dict[str, Any]:
    """The current step as the participant page renders it (no condition: the participant stays blind)."""
    protocol, steps = session_protocol(row)
    return step_view(steps, row.current_step, protocol, study)


def step_view(steps: list[Step], index: int, protocol: Protocol, study: StudyProtocol) -> dict[str, Any]:
    """The page definition of step ``index``."""
    n = len(steps)
    if index >= n:
        return {
            "index": index,
            "n_steps": n,
            "kind": "end",
            "key": "end",
            "instrument": None,
            "message": protocol.end_message,
            "drive_label": None,
        }
    step = steps[index]
    instrument = None
    if step.kind in FORM_KINDS:
        instrument = instrument_for(study, step.instrument_id).model_dump(mode="json")
    return {
        "index": step.index,
        "n_steps": n,
        "kind": step.kind,
        "key": step.key,
        "instrument": instrument,
        "message": protocol.end_message if step.kind == "end" else None,
        "drive_label": drive_label(steps, index),
    }


def instrument_for(study: StudyProtocol, iid: str | None) -> Instrument:
    """The instrument a consent or questionnaire step names (the study's loaded one, else from its file)."""
    assert iid is not None, "every consent and questionnaire step names its instrument"
    return study.instruments[iid] if iid in study.instruments else load_instrument(iid)
