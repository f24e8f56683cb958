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
"""

from questionnaires.errors import (
    FORM_ERROR_KEY,
    AnswerValidationError,
    InstrumentError,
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
from questionnaires.scoring import Answer, Score, score, validate_answers

__all__ = [
    "FORM_ERROR_KEY",
    "INSTRUMENTS_DIR",
    "STATUS_DRAFT",
    "STATUS_PUBLISHED",
    "Answer",
    "AnswerValidationError",
    "Instrument",
    "InstrumentError",
    "QuestionnaireError",
    "Score",
    "list_instruments",
    "load_instrument",
    "score",
    "validate_answers",
]
