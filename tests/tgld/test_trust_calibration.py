"""The isotonic calibration of raw p_j (eq. 15) onto the trust scale."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tgld.errors import ParameterError
from tgld.trust.calibration import (
    calibration_from_json,
    calibration_to_json,
    fit_trust_calibration,
    isotonic_fit,
    load_calibration,
    save_calibration,
)

unit = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)


def _fit(raw, target, **kw):
    return fit_trust_calibration(raw, target, source="test", fitted_at="2026-12-16T00:00:00Z", n_min=2, **kw)


def test_pav_pools_violators_into_their_mean():
    x, y, n = isotonic_fit([0.1, 0.2, 0.3, 0.4], [0.2, 0.6, 0.4, 0.8])
    np.testing.assert_allclose(y, [0.2, 0.5, 0.8])
    np.testing.assert_allclose(x, [0.1, 0.25, 0.4])
    assert n.tolist() == [1, 2, 1]


def test_ties_in_raw_get_one_value():
    x, y, _ = isotonic_fit([0.3, 0.3, 0.5], [0.1, 0.5, 0.9])
    np.testing.assert_allclose(x, [0.3, 0.5])
    np.testing.assert_allclose(y, [0.3, 0.9])


def test_a_monotone_scale_error_is_undone():
    rng = np.random.default_rng(0)
    tau = rng.uniform(0.05, 0.95, 400)
    raw = 0.4 * tau**1.5 + 0.02 * rng.standard_normal(400)  # right rank, wrong scale
    raw = np.clip(raw, 0.0, 1.0)
    cal = _fit(raw, tau, target_name="trust_latent")
    err_cal = np.mean(np.abs(cal.apply_array(raw) - tau))
    err_raw = np.mean(np.abs(raw - tau))
    assert err_cal < 0.1 < err_raw
    assert cal.meta.rmse < cal.meta.rmse_identity
    assert cal.meta.n == 400 and cal.meta.target == "trust_latent"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(unit, unit), min_size=3, max_size=60), st.lists(unit, min_size=1, max_size=20))
def test_calibrated_values_are_monotone_and_in_range(pairs, queries):
    raw, target = zip(*pairs, strict=True)
    cal = _fit(raw, target)
    q = np.sort(np.asarray(queries))
    out = cal.apply_array(q)
    assert np.all(np.diff(out) >= -1e-12)
    assert np.all((out >= 0.0) & (out <= 1.0))
    assert [cal.apply(float(v)) for v in q] == pytest.approx(out.tolist())


def test_json_round_trip(tmp_path):
    cal = _fit([0.1, 0.2, 0.5, 0.7], [0.2, 0.3, 0.6, 0.9], scenario_sha256="ab" * 32, estimator="thresholds 8 m")
    assert cal.meta.scenario_sha256 == "ab" * 32
    path = tmp_path / "cal.json"
    save_calibration(cal, path)
    assert load_calibration(path) == cal
    assert calibration_from_json(calibration_to_json(cal)) == cal


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("not json", "not JSON"),
        ('{"format": "other"}', "format"),
        (
            '{"format": "tgld-trust-calibration/2", "knots_raw": [0.5, 0.2], "knots_trust": [0.1, 0.2], "meta": '
            '{"source": "s", "n": 2, "fitted_at": "t", "rmse": 0, "mae": 0, "rmse_identity": 0, "target": "x"}}',
            "strictly increasing",
        ),
        (
            '{"format": "tgld-trust-calibration/2", "knots_raw": [0.1, 0.2], "knots_trust": [0.3, 0.2], "meta": '
            '{"source": "s", "n": 2, "fitted_at": "t", "rmse": 0, "mae": 0, "rmse_identity": 0, "target": "x"}}',
            "non-decreasing",
        ),
        ('{"format": "tgld-trust-calibration/2", "knots_raw": [0.1], "knots_trust": [0.3]}', "missing"),
        # Format 1 mapped the running mean with its prior (rounds 2-3): refused, with the command that refits it.
        ('{"format": "tgld-trust-calibration/1", "knots_raw": [0.1], "knots_trust": [0.3]}', "calibrate-trust"),
    ],
)
def test_bad_files_are_clear_errors(text, fragment):
    with pytest.raises(ParameterError, match=fragment):
        calibration_from_json(text)


def test_bad_input_to_fit_is_a_clear_error():
    with pytest.raises(ParameterError, match="at least 20"):
        fit_trust_calibration([0.1] * 5, [0.2] * 5, source="s", fitted_at="t")
    with pytest.raises(ParameterError, match="3 raw values but 2"):
        _fit([0.1, 0.2, 0.3], [0.1, 0.2])
    with pytest.raises(ParameterError, match=r"\[0, 1\]"):
        _fit([0.1, 1.5, 0.3], [0.1, 0.2, 0.3])


def test_the_cross_validated_score_reads_rank_and_scale_out_of_sample():
    from tgld.trust.evaluate import cross_validated_calibration

    rng = np.random.default_rng(1)
    tau = rng.uniform(0.0, 1.0, 200)
    n = np.full(200, 130.0)
    # Evidence with the right rank on the wrong scale: the held-out fold's calibration undoes the scale,
    # and the prior (20 updates against 130) shrinks it only a little towards 0.5.
    rho, mae = cross_validated_calibration(0.3 * tau**2, n, tau, prior_weight=20.0)
    assert rho > 0.99 and mae < 0.1
    # Evidence unrelated to trust: no rank, and the error of a constant guess (about 0.25 for U[0, 1]).
    rho0, mae0 = cross_validated_calibration(rng.uniform(0.0, 0.4, 200), n, tau, prior_weight=20.0)
    assert abs(rho0) < 0.2 and mae0 > 0.2
    # No evidence at all (n = 0): p_j is the prior whatever the evidence mean.
    rho_prior, mae_prior = cross_validated_calibration(0.3 * tau, np.zeros(200), tau, prior_weight=20.0)
    assert np.isnan(rho_prior)  # a constant p_j has no rank
    assert mae_prior == pytest.approx(np.mean(np.abs(0.5 - tau)))


def test_participant_folds_keep_each_participant_on_one_side():
    from tgld.trust.evaluate import participant_folds

    # Two trials per participant in a row: position folds (i % 2) would split every one of them.
    who = ["A", "A", "B", "B", "C", "C", "A", "D"]
    folds = participant_folds(who)
    assert folds.tolist() == [0, 0, 1, 1, 0, 0, 0, 1]
    for p in set(who):
        assert len({int(f) for f, q in zip(folds, who, strict=True) if q == p}) == 1
    with pytest.raises(ValueError, match="at least 2 participants, got 1"):
        participant_folds(["A", "A", "A"])


def test_the_cross_validated_score_takes_a_fold_assignment_and_keeps_its_default():
    from tgld.trust.evaluate import cross_validated_calibration

    rng = np.random.default_rng(2)
    tau = rng.uniform(0.0, 1.0, 60)
    e, n = np.clip(0.3 * tau + rng.normal(0.0, 0.02, 60), 0.0, 1.0), np.full(60, 100.0)
    by_position = np.arange(60) % 2
    assert cross_validated_calibration(e, n, tau, 20.0, fold_of=by_position) == cross_validated_calibration(
        e, n, tau, 20.0
    )
    blocks = np.repeat([0, 1], 30)
    assert cross_validated_calibration(e, n, tau, 20.0, fold_of=blocks) != cross_validated_calibration(e, n, tau, 20.0)
    with pytest.raises(ValueError, match="every fold a trial"):
        cross_validated_calibration(e, n, tau, 20.0, fold_of=np.zeros(60, dtype=int))
    with pytest.raises(ValueError, match="59 folds for 60 trials"):
        cross_validated_calibration(e, n, tau, 20.0, fold_of=by_position[:59])


def test_an_estimator_refuses_a_calibration_of_another_steadiness_weight() -> None:
    """The map is fitted on the evidence of one lambda; applied to another lambda's evidence it would be wrong."""
    from tgld.errors import ParameterError
    from tgld.trust import OnlineTrustEstimator, TrustConfig, load_predictor
    from tgld.trust.calibration import fit_trust_calibration

    raw = np.linspace(0.0, 1.0, 30)
    cal = fit_trust_calibration(raw, raw, source="test", fitted_at="", steadiness_weight=0.5)
    assert cal.meta.steadiness_weight == 0.5
    pred = load_predictor()
    OnlineTrustEstimator(pred, TrustConfig(steadiness_weight=0.5), calibration=cal)
    with pytest.raises(ParameterError, match="steadiness weight lambda = 0.5"):
        OnlineTrustEstimator(pred, TrustConfig(steadiness_weight=1.0), calibration=cal)


def test_a_calibration_file_without_a_steadiness_weight_is_refused_unless_lambda_0_is_asked_for(tmp_path) -> None:
    """Files written before round 6 have no ``steadiness_weight``: they mapped m (lambda 0) at their round's
    thresholds. The shipped estimator (lambda 4) refuses one, also through ``load_default_estimator``; an explicit
    lambda-0 config (a comparison with an older round) takes it. A bad recorded lambda is a clear error."""
    import json

    from tgld.errors import ParameterError
    from tgld.trust import TrustConfig, load_default_estimator
    from tgld.trust.calibration import calibration_from_json, calibration_to_json, fit_trust_calibration

    raw = np.linspace(0.0, 1.0, 30)
    doc = json.loads(calibration_to_json(fit_trust_calibration(raw, raw, source="test", fitted_at="")))
    del doc["meta"]["steadiness_weight"]
    old = calibration_from_json(json.dumps(doc))
    assert old.meta.steadiness_weight is None
    with pytest.raises(ParameterError, match="predates trust round 6"):
        load_default_estimator(0.5, calibration=old)
    assert load_default_estimator(0.5, config=TrustConfig(steadiness_weight=0.0), calibration=old).calibration is old
    for bad in ("4", -1.0, True, float("nan")):
        doc["meta"]["steadiness_weight"] = bad
        with pytest.raises(ParameterError, match="steadiness_weight"):
            calibration_from_json(json.dumps(doc))
