"""Scoring: reverse scoring on known patterns against hand-computed numbers, and
the [0, 1] range of normalised scores."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from questionnaires import AnswerValidationError, Instrument, InstrumentError, load_instrument, score


def jian_answers(values: list[int]) -> dict[str, int]:
    return {f"q{n:02d}": v for n, v in enumerate(values, start=1)}


def test_jian_reverse_scoring_on_a_known_pattern(jian: Instrument) -> None:
    # distrust items 1-5 answered 2,1,3,2,1 -> reversed (8 - x) 6,7,5,6,7 = 31
    # trust items 6-12 answered 6,5,6,7,6,5,4 = 39
    s = score(jian, jian_answers([2, 1, 3, 2, 1, 6, 5, 6, 7, 6, 5, 4]))
    assert s.total == pytest.approx(70 / 12)  # 5.8333
    assert s.normalised == pytest.approx((70 / 12 - 1) / 6)  # 0.8056
    assert s.subscales["trust"] == pytest.approx(39 / 7)  # 5.5714
    assert s.subscales["distrust"] == pytest.approx(9 / 5)  # 1.8, not reversed
    assert s.subscales_normalised["distrust"] == pytest.approx(0.8 / 6)
    assert s.n_items == 12 and s.method == "mean" and s.instrument_id == "jian_trust"


@pytest.mark.parametrize(
    ("values", "total", "trust", "distrust"),
    [
        ([1] * 5 + [7] * 7, 7.0, 7.0, 1.0),  # full trust
        ([7] * 5 + [1] * 7, 1.0, 1.0, 7.0),  # full distrust
        ([4] * 12, 4.0, 4.0, 4.0),  # midpoint
        ([1] * 12, (5 * 7 + 7 * 1) / 12, 1.0, 1.0),  # all "not at all": 3.5, reversal matters
        ([7] * 12, (5 * 1 + 7 * 7) / 12, 7.0, 7.0),  # all "extremely": 4.5
    ],
)
def test_jian_extremes(jian: Instrument, values, total, trust, distrust) -> None:
    s = score(jian, jian_answers(values))
    assert s.total == pytest.approx(total)
    assert s.normalised == pytest.approx((total - 1) / 6)
    assert s.subscales == pytest.approx({"trust": trust, "distrust": distrust})


def test_dbq_mean_and_normalisation() -> None:
    dbq = load_instrument("dbq_aggressive_violations")
    s = score(dbq, {"horn_annoyance": 3, "anger_chase": 1, "anger_hostility": 2})
    assert s.total == pytest.approx(2.0)
    assert s.normalised == pytest.approx(0.2)  # (2 - 1) / 5
    assert dict(s.subscales) == {}


def test_sum_rule_normalises_by_the_possible_range(write_instrument) -> None:
    def edit(raw):
        raw["scoring"]["method"] = "sum"

    ins = load_instrument(write_instrument("dbq_aggressive_violations", edit))
    s = score(ins, {"horn_annoyance": 6, "anger_chase": 1, "anger_hostility": 2})
    assert s.total == 9.0
    assert s.normalised == pytest.approx((9 - 3) / 15)


def test_score_refuses_raw_bad_answers(jian: Instrument) -> None:
    with pytest.raises(AnswerValidationError) as exc:
        score(jian, jian_answers([9] + [4] * 11))
    assert list(exc.value.errors) == ["q01"]


def test_unscored_instrument_cannot_be_scored(demographics: Instrument) -> None:
    with pytest.raises(InstrumentError, match="not scored"):
        score(demographics, {"age_years": 30, "gender": "male", "years_licensed": 5, "annual_mileage_km": 1000})


def test_score_is_immutable(jian: Instrument) -> None:
    s = score(jian, jian_answers([4] * 12))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.total = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        s.subscales["trust"] = 1.0  # type: ignore[index]
    assert s.as_dict()["subscales"] == {"distrust": 4.0, "trust": 4.0}


@given(st.lists(st.integers(1, 7), min_size=12, max_size=12))
def test_jian_normalised_scores_stay_in_unit_interval(values: list[int]) -> None:
    jian = load_instrument("jian_trust")
    s = score(jian, jian_answers(values))
    assert 0.0 <= s.normalised <= 1.0
    assert 1.0 <= s.total <= 7.0
    assert all(0.0 <= v <= 1.0 for v in s.subscales_normalised.values())
    # Total is the item-weighted mix of trust and reversed distrust.
    assert s.total == pytest.approx((7 * s.subscales["trust"] + 5 * (8 - s.subscales["distrust"])) / 12)


@given(st.lists(st.integers(1, 6), min_size=3, max_size=3))
def test_dbq_normalised_scores_stay_in_unit_interval(values: list[int]) -> None:
    dbq = load_instrument("dbq_aggressive_violations")
    s = score(dbq, dict(zip(["horn_annoyance", "anger_chase", "anger_hostility"], values, strict=True)))
    assert 0.0 <= s.normalised <= 1.0
    assert s.normalised == pytest.approx((sum(values) / 3 - 1) / 5)
