"""Questionnaire instruments as data files, with loading, validation and scoring,
and the study protocol (the session as a page sequence).

Pure: pydantic and pyyaml only, no I/O beyond reading the YAML files, no clock.
Full guide: ``docs/questionnaires.md``.

Instruments (``questionnaires/instruments/*.yaml``)::

    ins = load_instrument("jian_trust")          # by id, or load_instrument(Path("my.yaml"))
    list_instruments()                           # ['consent', 'dbq_aggressive_violations', ...]
    clean = validate_answers(ins, answers)       # dict item_id -> answer; every item present
    s = score(ins, clean)                        # Score(total, normalised, subscales, ...)

``validate_answers`` raises ``AnswerValidationError`` (a ``ValueError``) whose
``.errors`` maps item id -> participant-facing message; answer it with a 422 and
show each message next to its item. A problem with the whole submission is
under ``FORM_ERROR_KEY``. ``score`` re-validates, and raises ``InstrumentError``
for an unscored instrument (check ``ins.is_scored``).

Protocol (``data/protocols/default.yaml``)::

    p = load_protocol()                          # or load_protocol(path)
    steps = expand_steps(p, participant_index)   # list[Step], index 0..n-1
    resume_step(steps, completed_indices)        # first step not completed, or None
    condition_order(p, participant_index)        # ('tgld', 'baseline') or reversed
    trust_group(p, s.normalised)                 # 'high' | 'low'
    gamma_from_scale(p, s.normalised)            # 0.3 | 0.5 | 0.7 (default bands)
    style_from_scale(p, s.normalised)            # 'defensive' | 'normal' | 'aggressive'
    step_after_interruption(p, step, attempts)   # index to run next after a disconnect
    step_after_collision(p, step, attempts)      # index to run next after a collision

``participant_index`` is the 0-based position of the participant in the study
(for example the number of sessions created before theirs); AB/BA alternates on it.
"""

from questionnaires.errors import (
    FORM_ERROR_KEY,
    AnswerValidationError,
    InstrumentError,
    ProtocolError,
    QuestionnaireError,
)
from questionnaires.instrument import (
    INSTRUMENTS_DIR,
    STATUS_DRAFT,
    STATUS_PUBLISHED,
    Instrument,
    list_instruments,
    load_instrument,
)
from questionnaires.protocol import (
    DEFAULT_PROTOCOL_PATH,
    Protocol,
    Step,
    condition_order,
    expand_steps,
    gamma_from_scale,
    load_protocol,
    resume_step,
    step_after_collision,
    step_after_interruption,
    style_from_scale,
    tertile_cut_points,
    trust_group,
)
from questionnaires.scoring import Answer, Score, score, validate_answers

__all__ = [
    "DEFAULT_PROTOCOL_PATH",
    "FORM_ERROR_KEY",
    "INSTRUMENTS_DIR",
    "STATUS_DRAFT",
    "STATUS_PUBLISHED",
    "Answer",
    "AnswerValidationError",
    "Instrument",
    "InstrumentError",
    "Protocol",
    "ProtocolError",
    "QuestionnaireError",
    "Score",
    "Step",
    "condition_order",
    "expand_steps",
    "gamma_from_scale",
    "list_instruments",
    "load_instrument",
    "load_protocol",
    "resume_step",
    "score",
    "step_after_collision",
    "step_after_interruption",
    "style_from_scale",
    "tertile_cut_points",
    "trust_group",
    "validate_answers",
]
