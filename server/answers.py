"""A questionnaire page's answers: validated, scored and stored in one transaction, and the session moved past it.

The style scale sets the session's gamma (``questionnaires.gamma_from_scale``); a trust page after
a drive gives that drive's trust group. The page definitions are ``server.study.step_view``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from questionnaires import gamma_from_scale, score, style_from_scale, trust_group, validate_answers
from server.errors import SessionClosedError, SessionStateError
from server.models import Response, SessionRow, Trial, as_utc, utcnow
from server.study import StudyProtocol, instrument_for, session_protocol
from server.study_steps import FORM_KINDS, phase_for_step

logger = logging.getLogger(__name__)


class UnknownStepError(SessionStateError):
    """The session has no step with this index."""


def _same_answers(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    # Stored answers went through JSON: compare in that form (int 5 and float 5.0 stay distinct in type).
    return json.loads(json.dumps(a, sort_keys=True)) == json.loads(json.dumps(b, sort_keys=True))


def _result(resp: Response) -> dict[str, Any]:
    return {
        "response_id": resp.id,
        "step_index": resp.step_index,
        "instrument": resp.instrument,
        "submitted_at": as_utc(resp.submitted_at).isoformat(),
        "next_step_index": resp.step_index + 1,
    }


@dataclass(frozen=True, slots=True)
class Submitted:
    """What a questionnaire submission did."""

    body: dict[str, Any]
    """The participant-facing answer (the same for a repeated submission)."""
    repeated: bool
    """True when the step had been answered already with these answers."""
    next_step: int
    gamma: float
    gamma_source: str
    style_label: str | None


def submit_answers(*, db: Session, row: SessionRow, step_index: int, answers: Any, study: StudyProtocol) -> Submitted:
    """Validate, score and store the answers of step ``step_index``, and move the session past it.

    All or nothing: ``AnswerValidationError`` (per-item messages) stores
    nothing. A repeat of an answered step with the same answers returns the
    stored response unchanged; different answers get ``SessionStateError``.
    A step that is not the current one gets ``SessionStateError`` too.
    """
    protocol, steps = session_protocol(row)
    if row.phase == "closed":
        raise SessionClosedError("the researcher has closed this session; nothing more can be submitted")
    if not 0 <= step_index < len(steps):
        raise UnknownStepError(f"this session has no step {step_index}")
    step = steps[step_index]
    if step.kind not in FORM_KINDS:
        raise SessionStateError(f"step {step_index} is a {step.kind} page, not a questionnaire")
    ins = instrument_for(study, step.instrument_id)
    clean = validate_answers(ins, answers)  # raises AnswerValidationError: nothing is stored

    def existing() -> Response | None:
        return db.scalar(select(Response).where(Response.session_id == row.id, Response.step_index == step_index))

    def repeat(resp: Response) -> Submitted:
        if not _same_answers(resp.answers, clean):
            raise SessionStateError("this page was already answered; its answers cannot be changed")
        return Submitted(_result(resp), True, step_index + 1, row.gamma, row.gamma_source, row.style_label)

    prior = existing()
    if prior is not None:
        return repeat(prior)
    if step_index != row.current_step:
        raise SessionStateError(
            f"step {step_index} is not the current page (the session is at step {row.current_step})"
        )
    scores = score(ins, clean) if ins.is_scored else None
    trial = None
    if step.rates_step is not None:
        trial = db.scalar(
            select(Trial)
            .where(Trial.session_id == row.id, Trial.step_index == step.rates_step)
            .order_by(Trial.attempt.desc(), Trial.started_at.desc())
            .limit(1)
        )
    resp = Response(
        session_id=row.id,
        trial_id=trial.id if trial is not None else None,
        step_index=step_index,
        instrument=ins.id,
        instrument_version=ins.version,
        step_key=step.key,
        answers=clean,
        scores=scores.as_dict() if scores is not None else {},
    )
    try:
        with db.begin_nested():
            db.add(resp)
            db.flush()
    except IntegrityError:
        # The same page submitted twice at once: the other request stored it.
        prior = existing()
        if prior is None:
            raise
        return repeat(prior)

    if scores is not None and ins.id == protocol.style.instrument and step.rates_step is None:
        g = gamma_from_scale(protocol, scores.normalised)
        row.gamma_scale = g
        row.gamma = g
        row.gamma_source = "scale"
        row.style_label = style_from_scale(protocol, scores.normalised)
        logger.info("session %d: gamma %.2f (%s) from the %s scale", row.id, g, row.style_label, ins.id)
    if scores is not None and trial is not None and ins.id == protocol.trust.instrument:
        trial.trust_score_normalised = scores.normalised
        trial.trust_group = trust_group(protocol, scores.normalised)
    row.current_step = step_index + 1
    row.step_started_at = utcnow()
    row.phase = phase_for_step(steps, row.current_step)
    db.flush()
    return Submitted(_result(resp), False, row.current_step, row.gamma, row.gamma_source, row.style_label)
