"""Domain errors of ``questionnaires``. Each subclasses ValueError; only the
server's routes turn them into HTTP errors (a 422 for ``AnswerValidationError``)."""

from __future__ import annotations

from collections.abc import Mapping

FORM_ERROR_KEY = "_form"
"""Key in ``AnswerValidationError.errors`` for a problem with the submission as a
whole (for example, not a JSON object). Item ids never start with ``_``, so it
cannot clash with one."""


class QuestionnaireError(ValueError):
    """Base class of every domain error raised by ``questionnaires``."""


class InstrumentError(QuestionnaireError):
    """An instrument file is missing or invalid. The message names the file, the field and the reason."""


class ProtocolError(QuestionnaireError):
    """A protocol file is missing or invalid, or a protocol function got an invalid argument."""


class AnswerValidationError(QuestionnaireError):
    """A submission has one or more bad answers.

    ``errors`` maps each offending item id to a short message meant to be shown
    to the participant next to that item.
    """

    def __init__(self, instrument_id: str, errors: Mapping[str, str]) -> None:
        self.instrument_id = instrument_id
        self.errors: dict[str, str] = dict(errors)
        detail = "; ".join(f"{k}: {v}" for k, v in self.errors.items())
        n = len(self.errors)
        super().__init__(f"{n} invalid answer{'s' if n != 1 else ''} for instrument {instrument_id!r}: {detail}")
