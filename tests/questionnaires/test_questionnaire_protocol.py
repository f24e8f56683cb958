"""The protocol: loading and its rules, step expansion, AB/BA counterbalancing,
resume, interruptions, and the trust and style thresholds."""

from __future__ import annotations

import copy
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from questionnaires import (
    DEFAULT_PROTOCOL_PATH,
    Instrument,
    Protocol,
    ProtocolError,
    condition_order,
    expand_steps,
    gamma_from_scale,
    load_instrument,
    load_protocol,
    resume_step,
    score,
    step_after_interruption,
    style_from_scale,
    tertile_cut_points,
    trust_group,
)

RAW_DEFAULT: dict[str, Any] = yaml.safe_load(DEFAULT_PROTOCOL_PATH.read_text(encoding="utf-8"))
DEFAULT = load_protocol()


def variant(tmp_path: Path, edit, **kwargs) -> Protocol:
    """Load the default protocol changed by ``edit``."""
    raw = copy.deepcopy(RAW_DEFAULT)
    edit(raw)
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    return load_protocol(path, **kwargs)


def test_default_protocol_sequence() -> None:
    steps = expand_steps(DEFAULT, 0)
    k = DEFAULT.blocks.trials_per_condition
    assert [s.kind for s in steps[:4]] == ["consent", "questionnaire", "questionnaire", "practice"]
    assert [s.instrument_id for s in steps[:3]] == ["consent", "demographics", "dbq_aggressive_violations"]
    assert steps[-1].kind == "end"
    assert [s.index for s in steps] == list(range(len(steps)))
    assert len(steps) == 4 + 2 * (2 * k) + 1
    trials = [s for s in steps if s.kind == "trial"]
    assert [(s.block, s.trial, s.condition) for s in trials] == [(1, t, "tgld") for t in range(1, k + 1)] + [
        (2, t, "baseline") for t in range(1, k + 1)
    ]


def test_trust_questionnaire_follows_every_trial() -> None:
    steps = expand_steps(DEFAULT, 1)
    for s in steps:
        if s.kind == "trial":
            q = steps[s.index + 1]
            assert q.kind == "questionnaire" and q.instrument_id == "jian_trust"
            assert (q.condition, q.block, q.trial, q.rates_step) == (s.condition, s.block, s.trial, s.index)
    assert len({s.key for s in steps}) == len(steps)


def test_practice_uses_its_condition_and_is_not_rated() -> None:
    practice = [s for s in expand_steps(DEFAULT, 0) if s.kind == "practice"]
    assert [(p.condition, p.trial, p.block) for p in practice] == [("baseline", 1, None)]


def test_ab_ba_alternates_by_participant_index() -> None:
    assert condition_order(DEFAULT, 0) == ("tgld", "baseline")
    assert condition_order(DEFAULT, 1) == ("baseline", "tgld")
    assert condition_order(DEFAULT, 2) == ("tgld", "baseline")
    assert [s.condition for s in expand_steps(DEFAULT, 1) if s.kind == "trial"][0] == "baseline"


@given(start=st.integers(0, 10_000), pairs=st.integers(1, 50))
def test_ab_ba_is_balanced_over_an_even_number_of_participants(start: int, pairs: int) -> None:
    orders = Counter(condition_order(DEFAULT, i) for i in range(start, start + 2 * pairs))
    assert orders == {("tgld", "baseline"): pairs, ("baseline", "tgld"): pairs}
    # and so each condition comes first equally often, with the same number of trials per condition
    per_condition = Counter(
        s.condition for i in range(start, start + 2 * pairs) for s in expand_steps(DEFAULT, i) if s.kind == "trial"
    )
    assert per_condition["tgld"] == per_condition["baseline"] == 2 * pairs * DEFAULT.blocks.trials_per_condition


def test_fixed_order_and_trials_per_condition(tmp_path: Path) -> None:
    def edit(raw):
        raw["blocks"]["order"]["scheme"] = "fixed"
        raw["blocks"]["conditions"] = ["baseline", "tgld"]
        raw["blocks"]["trials_per_condition"] = 1

    p = variant(tmp_path, edit)
    for i in range(4):
        assert condition_order(p, i) == ("baseline", "tgld")
    assert [s.key for s in expand_steps(p, 3) if s.block is not None] == [
        "trial:b1:t1",
        "trial:b1:t1:jian_trust",
        "trial:b2:t1",
        "trial:b2:t1:jian_trust",
    ]


@pytest.mark.parametrize("bad", [-1, 1.5, True, "0"])
def test_participant_index_must_be_a_natural_number(bad) -> None:
    with pytest.raises(ProtocolError, match="participant_index"):
        condition_order(DEFAULT, bad)


def test_resume_continues_at_first_step_not_completed() -> None:
    steps = expand_steps(DEFAULT, 0)
    assert resume_step(steps, []) == steps[0]
    assert resume_step(steps, range(6)) == steps[6]
    # a gap (a step left unfinished) wins over later completed steps
    assert resume_step(steps, [0, 1, 3, 4]) == steps[2]
    assert resume_step(steps, range(len(steps))) is None


def test_interrupted_trial_repeat_then_continue(tmp_path: Path) -> None:
    steps = expand_steps(DEFAULT, 0)
    trial = next(s for s in steps if s.kind == "trial")
    assert DEFAULT.interrupted_trial.policy == "repeat" and DEFAULT.interrupted_trial.max_attempts == 3
    assert step_after_interruption(DEFAULT, trial, 1) == trial.index
    assert step_after_interruption(DEFAULT, trial, 2) == trial.index
    assert step_after_interruption(DEFAULT, trial, 3) == trial.index + 1

    p = variant(tmp_path, lambda r: r["interrupted_trial"].update(policy="continue"))
    assert step_after_interruption(p, trial, 1) == trial.index + 1
    with pytest.raises(ProtocolError, match="only a drive"):
        step_after_interruption(p, steps[0], 1)


def test_trust_group_threshold_is_inclusive_midpoint() -> None:
    assert DEFAULT.trust.threshold_normalised == 0.5
    assert trust_group(DEFAULT, 0.5) == "high"
    assert trust_group(DEFAULT, 0.4999) == "low"
    assert trust_group(DEFAULT, 1.0) == "high" and trust_group(DEFAULT, 0.0) == "low"
    jian = load_instrument("jian_trust")
    neutral = score(jian, {f"q{n:02d}": 4 for n in range(1, 13)})
    assert trust_group(DEFAULT, neutral.normalised) == "high"  # mean 4 = midpoint
    for bad in (-0.1, 1.1, float("nan")):
        with pytest.raises(ProtocolError):
            trust_group(DEFAULT, bad)


def test_gamma_bands() -> None:
    assert DEFAULT.style.gammas == [0.3, 0.5, 0.7]
    assert gamma_from_scale(DEFAULT, 0.0) == 0.3
    assert gamma_from_scale(DEFAULT, 0.2999) == 0.3
    assert gamma_from_scale(DEFAULT, 0.3) == 0.5  # a cut point belongs to the upper band
    assert gamma_from_scale(DEFAULT, 0.6999) == 0.5
    assert gamma_from_scale(DEFAULT, 0.7) == 0.7
    assert gamma_from_scale(DEFAULT, 1.0) == 0.7
    assert style_from_scale(DEFAULT, 0.1) == "defensive" and style_from_scale(DEFAULT, 0.9) == "aggressive"


def test_default_bands_split_every_possible_dbq_score_symmetrically() -> None:
    # Three items on 1..6 give item sums 3..18; the default cut points must not
    # sit on any of them and must treat both ends of the scale alike.
    dbq = load_instrument("dbq_aggressive_violations")
    ids = [i.id for i in dbq.items]
    by_sum = {}
    for total in range(3, 19):
        values = [1, 1, 1]
        rest = total - 3
        for k in range(3):
            add = min(5, rest)
            values[k] += add
            rest -= add
        s = score(dbq, dict(zip(ids, values, strict=True)))
        assert all(abs(s.normalised - c) > 1e-6 for c in DEFAULT.style.cut_points_normalised)
        by_sum[total] = gamma_from_scale(DEFAULT, s.normalised)
    assert [t for t, g in by_sum.items() if g == 0.3] == list(range(3, 8))
    assert [t for t, g in by_sum.items() if g == 0.5] == list(range(8, 14))
    assert [t for t, g in by_sum.items() if g == 0.7] == list(range(14, 19))


@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_gamma_is_monotone_in_the_score(a: float, b: float) -> None:
    lo, hi = sorted((a, b))
    assert gamma_from_scale(DEFAULT, lo) <= gamma_from_scale(DEFAULT, hi)
    assert gamma_from_scale(DEFAULT, lo) in (0.3, 0.5, 0.7)


def test_two_band_style_like_the_paper(tmp_path: Path) -> None:
    def edit(raw):
        raw["style"].update(cut_points_normalised=[0.25], gammas=[0.3, 0.7], labels=["defensive", "aggressive"])

    p = variant(tmp_path, edit)
    assert gamma_from_scale(p, 0.2) == 0.3 and gamma_from_scale(p, 0.25) == 0.7


def test_tertile_cut_points() -> None:
    low, high = tertile_cut_points([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert (low, high) == pytest.approx((0.2, 0.4))
    with pytest.raises(ProtocolError, match="too tied"):
        tertile_cut_points([0.0] * 9)
    with pytest.raises(ProtocolError, match="at least 3"):
        tertile_cut_points([0.2, 0.4])


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda r: r.update(colour="red"), "colour: unknown key"),
        (lambda r: r["blocks"].update(trials_per_condition=0), "blocks.trials_per_condition"),
        (lambda r: r["blocks"]["order"].update(scheme="latin"), "blocks.order.scheme"),
        (lambda r: r["blocks"].update(conditions=["tgld", "baseline", "gap_acceptance"]), "ab_ba needs exactly 2"),
        (lambda r: r["blocks"].update(conditions=["tgld", "tgld"]), "conditions must be unique"),
        (lambda r: r["trust"].update(threshold_normalised=1.5), "trust.threshold_normalised"),
        (lambda r: r["style"].update(cut_points_normalised=[0.6, 0.3]), "strictly increasing"),
        (lambda r: r["style"].update(gammas=[0.3, 0.7]), "gammas: need 3 values"),
        (lambda r: r["style"].update(gammas=[0.7, 0.5, 0.3]), "gammas must be strictly increasing"),
        (lambda r: r["interrupted_trial"].update(policy="skip"), "interrupted_trial.policy"),
        (lambda r: r["sequence"].pop(), "exactly one 'end'"),
        (lambda r: r["sequence"].insert(0, {"kind": "blocks"}), "exactly one 'blocks'"),
        (
            lambda r: r["sequence"].insert(0, {"kind": "questionnaire", "instrument": "demographics"}),
            "consent page, if any, must come first",
        ),
        (lambda r: r["sequence"].pop(2), "must be a questionnaire page before the first drive"),
        (lambda r: r["trust"].update(instrument="dbq_aggressive_violations"), "questionnaire_after_trial"),
        (lambda r: r["sequence"][3].update(kind="warmup"), r"sequence\[3\] \(kind warmup\): Input tag 'warmup'"),
        (lambda r: r["sequence"][3].update(drives=0), r"sequence\[3\] \(kind practice\)\.drives"),
    ],
)
def test_bad_protocols_are_rejected_with_the_field(tmp_path: Path, edit, needle: str) -> None:
    with pytest.raises(ProtocolError, match=needle):
        variant(tmp_path, edit)


def test_instruments_are_checked_against_the_directory(tmp_path: Path, instruments_dir: Path) -> None:
    (instruments_dir / "demographics.yaml").unlink()
    with pytest.raises(ProtocolError, match="unknown instrument 'demographics'"):
        variant(tmp_path, lambda r: None, instruments_dir=instruments_dir)


def test_unscored_style_instrument_is_rejected(tmp_path: Path) -> None:
    def edit(raw):
        raw["style"]["instrument"] = "demographics"

    with pytest.raises(ProtocolError, match="style.instrument: instrument 'demographics' is not scored"):
        variant(tmp_path, edit)


def test_consent_instrument_needs_a_required_checkbox(tmp_path: Path) -> None:
    with pytest.raises(ProtocolError, match="no required checkbox"):
        variant(tmp_path, lambda r: r["sequence"][0].update(instrument="demographics"))


def test_rated_practice_adds_a_questionnaire_per_drive(tmp_path: Path) -> None:
    def edit(raw):
        raw["sequence"][3].update(drives=2, questionnaire="jian_trust")

    steps = expand_steps(variant(tmp_path, edit), 0)
    practice = [s for s in steps if s.block is None and s.trial is not None]
    assert [(s.kind, s.trial, s.rates_step) for s in practice] == [
        ("practice", 1, None),
        ("questionnaire", 1, 3),
        ("practice", 2, None),
        ("questionnaire", 2, 5),
    ]


def test_a_page_listed_twice_gets_unique_keys(tmp_path: Path) -> None:
    def edit(raw):
        # pre- and post-study trust ratings, beside the per-trial ones
        raw["sequence"].insert(3, {"kind": "questionnaire", "instrument": "jian_trust"})
        raw["sequence"].insert(-1, {"kind": "questionnaire", "instrument": "jian_trust"})
        raw["sequence"].insert(-1, {"kind": "practice", "drives": 1, "condition": "tgld"})

    steps = expand_steps(variant(tmp_path, edit), 0)
    keys = [s.key for s in steps]
    assert len(set(keys)) == len(keys)
    assert keys.count("questionnaire:jian_trust") == 1 and "questionnaire:jian_trust:2" in keys
    assert "practice:1:2" in keys


def test_protocol_and_instrument_snapshots_round_trip_through_json() -> None:
    assert Protocol.model_validate_json(DEFAULT.model_dump_json()) == DEFAULT
    jian = load_instrument("jian_trust")
    assert Instrument.model_validate_json(jian.model_dump_json()) == jian
