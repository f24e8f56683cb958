"""Answer validation and scoring: pure functions of an instrument and a dict.

``validate_answers`` is all-or-nothing: it returns a complete, clean record
(every item id present, ``None`` for a skipped optional item) or raises
``AnswerValidationError`` with one message per bad item, so nothing partial
can be stored as complete. It is idempotent: validating its own output
returns the same dict, which makes a repeated submission harmless.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from questionnaires.errors import FORM_ERROR_KEY, AnswerValidationError, InstrumentError
from questionnaires.instrument import (
    CheckboxItem,
    ChoiceItem,
    Instrument,
    Item,
    LikertItem,
    NumberItem,
    TextItem,
)

Answer = int | float | str | bool | None
"""A validated answer: int (likert, integer number), float (number), str (choice value, text), bool (checkbox)."""

MSG_MISSING = "This question needs an answer."
MSG_UNKNOWN = "This is not a question of this questionnaire."
MSG_MUST_TICK = "Please tick this box to continue."

# HTML forms and some JS send booleans as these strings.
_TRUE_STRINGS = frozenset({"true", "on", "yes", "1"})
_FALSE_STRINGS = frozenset({"false", "off", "no", "0"})


class _Invalid(Exception):
    """One item's problem; the message is shown to the participant."""


def _is_blank(value: object) -> bool:
    return value is None or (isinstance(value, str) and value.strip() == "")


def _as_number(value: object) -> float:
    # bool is an int subclass in Python: True must not pass as the answer 1.
    if isinstance(value, bool):
        raise _Invalid("Enter a number.")
    if isinstance(value, int | float):
        number = float(value)
    elif isinstance(value, str):
        try:
            # No comma handling: "20,000" could mean 20000 or 20.0, and guessing corrupts data.
            number = float(value.strip())
        except ValueError:
            raise _Invalid(f"Enter a number using digits only, not {value.strip()!r}.") from None
    else:
        raise _Invalid("Enter a number.")
    if not math.isfinite(number):
        raise _Invalid("Enter a finite number.")
    return number


def _format_bound(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else str(x)


def _check_likert(item: LikertItem, value: object, lo: int, hi: int) -> int:
    msg = f"Choose a whole number from {lo} to {hi}."
    try:
        number = _as_number(value)
    except _Invalid:
        raise _Invalid(msg) from None
    if not number.is_integer() or not lo <= number <= hi:
        raise _Invalid(msg)
    return int(number)


def _check_number(item: NumberItem, value: object) -> int | float:
    number = _as_number(value)
    lo, hi = _format_bound(item.min), _format_bound(item.max)
    unit = f" {item.unit}" if item.unit else ""
    if item.integer and not number.is_integer():
        raise _Invalid(f"Enter a whole number from {lo} to {hi}{unit}.")
    if not item.min <= number <= item.max:
        whole = "whole number" if item.integer else "number"
        raise _Invalid(f"Enter a {whole} from {lo} to {hi}{unit}.")
    return int(number) if item.integer else number


def _check_choice(item: ChoiceItem, value: object) -> str:
    if not isinstance(value, str) or value not in item.values:
        raise _Invalid("Choose one of the options.")
    return value


def _check_text(item: TextItem, value: object) -> str:
    if not isinstance(value, str):
        raise _Invalid("Enter text.")
    text = value.strip()
    if len(text) > item.max_length:
        raise _Invalid(f"Please shorten this to at most {item.max_length} characters (now {len(text)}).")
    return text


def _check_checkbox(item: CheckboxItem, value: object) -> bool:
    if isinstance(value, bool):
        ticked = value
    elif isinstance(value, str) and value.strip().lower() in _TRUE_STRINGS | _FALSE_STRINGS:
        ticked = value.strip().lower() in _TRUE_STRINGS
    else:
        raise _Invalid("Tick the box or leave it empty.")
    if item.required and not ticked:
        raise _Invalid(MSG_MUST_TICK)
    return ticked


def _check(instrument: Instrument, item: Item, value: object) -> Answer:
    if isinstance(item, LikertItem):
        assert instrument.scale is not None  # the schema requires a scale when there are likert items
        return _check_likert(item, value, instrument.scale.min, instrument.scale.max)
    if isinstance(item, NumberItem):
        return _check_number(item, value)
    if isinstance(item, ChoiceItem):
        return _check_choice(item, value)
    if isinstance(item, TextItem):
        return _check_text(item, value)
    return _check_checkbox(item, value)


def validate_answers(instrument: Instrument, answers: Mapping[str, Any]) -> dict[str, Answer]:
    """Check a submission against ``instrument``.

    Returns a dict with every item id, in item order: the clean answer, or
    ``None`` for a skipped optional item (an unticked optional checkbox is
    ``False``). Raises ``AnswerValidationError`` whose ``errors`` maps each bad
    item id (missing, out of range, malformed, unknown) to a message.
    """
    if not isinstance(answers, Mapping):
        raise AnswerValidationError(
            instrument.id, {FORM_ERROR_KEY: "The answers must be sent as an object of item id to answer."}
        )
    errors: dict[str, str] = {}
    clean: dict[str, Answer] = {}
    for item in instrument.items:
        value = answers.get(item.id)
        if isinstance(item, CheckboxItem) and value is None:
            # An unticked HTML checkbox is simply absent from the form.
            value = False
        if _is_blank(value):
            if item.required:
                errors[item.id] = MSG_MISSING
            else:
                clean[item.id] = None
            continue
        try:
            clean[item.id] = _check(instrument, item, value)
        except _Invalid as exc:
            errors[item.id] = str(exc)
    known = {i.id for i in instrument.items}
    for key in answers:
        if key not in known:
            errors[str(key)] = MSG_UNKNOWN
    if errors:
        raise AnswerValidationError(instrument.id, errors)
    return clean


def _frozen(d: dict[str, float]) -> Mapping[str, float]:
    return MappingProxyType(dict(d))


@dataclass(frozen=True, slots=True)
class Score:
    """A scored response. Scale units are the instrument's points (1..7 for Jian et al.)."""

    instrument_id: str
    """Id of the scored instrument."""
    method: str
    """Scoring rule: ``mean`` or ``sum`` of the Likert items after reversing."""
    total: float
    """The score by the rule [scale points, or sum of points]."""
    normalised: float
    """``total`` mapped linearly onto [0, 1]: 0 at the lowest possible score, 1 at the highest."""
    n_items: int
    """Number of Likert items scored."""
    subscales: Mapping[str, float] = field(default_factory=lambda: _frozen({}))
    """Subscale id -> score by the same rule over its items, reversed or not as the subscale says."""
    subscales_normalised: Mapping[str, float] = field(default_factory=lambda: _frozen({}))
    """Subscale id -> that subscale score mapped onto [0, 1]."""

    def as_dict(self) -> dict[str, object]:
        """Plain JSON-ready dict, for storage and export."""
        return {
            "instrument_id": self.instrument_id,
            "method": self.method,
            "total": self.total,
            "normalised": self.normalised,
            "n_items": self.n_items,
            "subscales": dict(self.subscales),
            "subscales_normalised": dict(self.subscales_normalised),
        }


def _aggregate(values: list[int], method: str, lo: int, hi: int) -> tuple[float, float]:
    """Score and its [0, 1] normalisation for one set of item values on the lo..hi scale."""
    n = len(values)
    if method == "mean":
        total = sum(values) / n
        normalised = (total - lo) / (hi - lo)
    else:
        total = float(sum(values))
        normalised = (total - n * lo) / (n * (hi - lo))
    # Clamp only float round-off; valid answers cannot leave the range.
    return total, min(1.0, max(0.0, normalised))


def score(instrument: Instrument, validated_answers: Mapping[str, Any]) -> Score:
    """Score a response.

    Reverse-flagged items count as ``min + max - answer`` (8 - answer on a
    1..7 scale). The answers are validated again first (cheap, idempotent), so a
    raw submission can never be scored. Raises ``InstrumentError`` for an
    unscored instrument and ``AnswerValidationError`` for bad answers.
    """
    if not instrument.is_scored:
        raise InstrumentError(f"instrument {instrument.id!r} is not scored (scoring.method is none)")
    answers = validate_answers(instrument, validated_answers)
    assert instrument.scale is not None  # scored instruments have likert items, hence a scale
    lo, hi = instrument.scale.min, instrument.scale.max
    method = instrument.scoring.method

    def value(item: LikertItem, apply_reverse: bool) -> int:
        raw = answers[item.id]
        assert isinstance(raw, int)
        return lo + hi - raw if (item.reverse and apply_reverse) else raw

    items = instrument.likert_items
    total, normalised = _aggregate([value(i, True) for i in items], method, lo, hi)
    subscales: dict[str, float] = {}
    subscales_normalised: dict[str, float] = {}
    for sub in instrument.subscales:
        values = [value(i, sub.apply_reverse) for i in items if i.subscale == sub.id]
        subscales[sub.id], subscales_normalised[sub.id] = _aggregate(values, method, lo, hi)
    return Score(
        instrument_id=instrument.id,
        method=method,
        total=total,
        normalised=normalised,
        n_items=len(items),
        subscales=_frozen(subscales),
        subscales_normalised=_frozen(subscales_normalised),
    )
