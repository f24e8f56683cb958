"""Answer validation: a clean, complete record, or per-item messages for every
missing, out-of-range, malformed or unknown answer."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from questionnaires import (
    FORM_ERROR_KEY,
    AnswerValidationError,
    Instrument,
    load_instrument,
    validate_answers,
)
from questionnaires.scoring import MSG_MISSING, MSG_MUST_TICK, MSG_UNKNOWN

GOOD_DEMOGRAPHICS = {"age_years": 34, "gender": "female", "years_licensed": 12.5, "annual_mileage_km": 15000}


def errors_of(instrument: Instrument, answers: object) -> dict[str, str]:
    with pytest.raises(AnswerValidationError) as exc:
        validate_answers(instrument, answers)  # type: ignore[arg-type]
    assert isinstance(exc.value, ValueError)
    assert exc.value.instrument_id == instrument.id
    return exc.value.errors


def test_good_demographics_pass_through(demographics: Instrument) -> None:
    assert validate_answers(demographics, GOOD_DEMOGRAPHICS) == GOOD_DEMOGRAPHICS


def test_form_strings_are_parsed(demographics: Instrument) -> None:
    clean = validate_answers(
        demographics, {"age_years": " 34 ", "gender": "male", "years_licensed": "0.5", "annual_mileage_km": "8000"}
    )
    assert clean == {"age_years": 34, "gender": "male", "years_licensed": 0.5, "annual_mileage_km": 8000}
    assert isinstance(clean["age_years"], int)


def test_every_problem_is_reported_per_item_at_once(demographics: Instrument) -> None:
    errors = errors_of(
        demographics,
        {"age_years": "abc", "gender": "robot", "years_licensed": -1, "shoe_size": 44},
    )
    assert errors == {
        "age_years": "Enter a number using digits only, not 'abc'.",
        "gender": "Choose one of the options.",
        "years_licensed": "Enter a number from 0 to 80 years.",
        "annual_mileage_km": MSG_MISSING,
        "shoe_size": MSG_UNKNOWN,
    }


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (15, "Enter a whole number from 16 to 100 years."),
        (101, "Enter a whole number from 16 to 100 years."),
        (34.5, "Enter a whole number from 16 to 100 years."),
        (True, "Enter a number."),
        ([34], "Enter a number."),
        ("nan", "Enter a finite number."),
        ("inf", "Enter a finite number."),
        ("1,5", "Enter a number using digits only, not '1,5'."),
        ("", MSG_MISSING),
        ("   ", MSG_MISSING),
        (None, MSG_MISSING),
    ],
)
def test_age_answers(demographics: Instrument, value: object, message: str) -> None:
    errors = errors_of(demographics, {**GOOD_DEMOGRAPHICS, "age_years": value})
    assert errors == {"age_years": message}


def test_thousands_separator_is_not_guessed(demographics: Instrument) -> None:
    # "20,000 km" must not become 20.0 km.
    errors = errors_of(demographics, {**GOOD_DEMOGRAPHICS, "annual_mileage_km": "20,000"})
    assert set(errors) == {"annual_mileage_km"}


def test_bounds_are_inclusive(demographics: Instrument) -> None:
    for age in (16, 100):
        assert validate_answers(demographics, {**GOOD_DEMOGRAPHICS, "age_years": age})["age_years"] == age
    assert validate_answers(demographics, {**GOOD_DEMOGRAPHICS, "annual_mileage_km": 200000})["annual_mileage_km"]


def test_likert_answers(jian: Instrument) -> None:
    good = {i.id: 4 for i in jian.items}
    assert validate_answers(jian, good) == good
    assert validate_answers(jian, {**good, "q01": "7", "q02": 1.0})["q01"] == 7
    for bad in (0, 8, 3.5, "x", True, "4.5"):
        assert errors_of(jian, {**good, "q03": bad}) == {"q03": "Choose a whole number from 1 to 7."}


def test_missing_likert_items_each_get_a_message(jian: Instrument) -> None:
    errors = errors_of(jian, {"q01": 3})
    assert set(errors) == {f"q{n:02d}" for n in range(2, 13)}
    assert set(errors.values()) == {MSG_MISSING}


def test_consent_needs_the_box_ticked() -> None:
    consent = load_instrument("consent")
    assert validate_answers(consent, {"agree": True}) == {"agree": True}
    assert validate_answers(consent, {"agree": "on"}) == {"agree": True}
    assert errors_of(consent, {}) == {"agree": MSG_MUST_TICK}
    assert errors_of(consent, {"agree": False}) == {"agree": MSG_MUST_TICK}
    assert errors_of(consent, {"agree": "maybe"}) == {"agree": "Tick the box or leave it empty."}


def test_not_a_mapping_is_a_form_error(jian: Instrument) -> None:
    errors = errors_of(jian, [1, 2, 3])
    assert list(errors) == [FORM_ERROR_KEY]


def test_optional_items_are_present_as_none(write_instrument) -> None:
    def edit(raw):
        raw["items"].append({"id": "comment", "type": "text", "text": "Anything else?", "required": False})
        raw["items"].append({"id": "newsletter", "type": "checkbox", "text": "Tell me more", "required": False})

    ins = load_instrument(write_instrument("demographics", edit))
    clean = validate_answers(ins, GOOD_DEMOGRAPHICS)
    assert clean["comment"] is None and clean["newsletter"] is False
    assert validate_answers(ins, {**GOOD_DEMOGRAPHICS, "comment": "  hi  "})["comment"] == "hi"
    too_long = "x" * 1001
    assert errors_of(ins, {**GOOD_DEMOGRAPHICS, "comment": too_long}) == {
        "comment": "Please shorten this to at most 1000 characters (now 1001)."
    }


def test_error_message_summarises_the_items(demographics: Instrument) -> None:
    with pytest.raises(AnswerValidationError, match=r"2 invalid answers for instrument 'demographics'.*age_years"):
        validate_answers(demographics, {"gender": "male", "years_licensed": 1})


answer_value = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-10, 300000),
    st.floats(allow_nan=True, allow_infinity=True),
    # a fixed alphabet: the full-unicode strategy needs a slow one-off charmap build on a fresh checkout
    st.text(alphabet="0123456789 .,-+eE_abcnif", max_size=8),
    st.sampled_from(["female", "male", "another", "prefer_not_to_say", "4", " 7 ", "1e3"]),
)


@given(
    st.dictionaries(
        st.sampled_from(["age_years", "gender", "years_licensed", "annual_mileage_km", "extra"]), answer_value
    )
)
def test_validation_is_total_and_idempotent(raw: dict[str, object]) -> None:
    """Any input either fails with per-item messages, or gives a complete record
    that validates to itself (so a repeated submission changes nothing)."""
    ins = load_instrument("demographics")
    try:
        clean = validate_answers(ins, raw)
    except AnswerValidationError as exc:
        assert exc.errors and all(isinstance(m, str) and m for m in exc.errors.values())
        assert set(exc.errors) <= set(raw) | {i.id for i in ins.items}
        return
    assert list(clean) == [i.id for i in ins.items]
    assert validate_answers(ins, clean) == clean
    for value in clean.values():
        assert not (isinstance(value, float) and not math.isfinite(value))
