"""Driving-style classification: the scale-score mapping and the trajectory classifier."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tgld.errors import ModelWeightsError, ParameterError
from tgld.style import (
    DEFAULT_STYLE_MODEL,
    STYLE_CLASSES,
    STYLE_FEATURE_NAMES,
    STYLE_TEST_TRIALS,
    confusion_matrix,
    fit_style_classifier,
    gamma_from_scale_score,
    load_style_classifier,
    segment_features,
    synthetic_style_data,
)
from tgld.trust.data import hash_arrays

TRAINING_SCENARIO = Path(__file__).parent / "data" / "trust_scenario_round5.toml"
"""The scenario the shipped classifier was trained and tested on: a frozen copy of the shipped one at round 5
(docs/trust.md, "Round 5"), shared with the predictor's checks; its metadata records the SHA-256."""


@pytest.mark.parametrize(
    ("score", "gamma"), [(0.0, 0.3), (0.33, 0.3), (1 / 3, 0.5), (0.5, 0.5), (0.66, 0.5), (2 / 3, 0.7), (1.0, 0.7)]
)
def test_scale_score_thresholds(score: float, gamma: float) -> None:
    assert gamma_from_scale_score(score) == gamma


@given(a=st.floats(0.0, 1.0), b=st.floats(0.0, 1.0))
def test_scale_mapping_is_monotone_and_in_the_classes(a: float, b: float) -> None:
    lo, hi = sorted((a, b))
    assert gamma_from_scale_score(lo) <= gamma_from_scale_score(hi)
    assert gamma_from_scale_score(a) in STYLE_CLASSES


@pytest.mark.parametrize("bad", [-0.01, 1.01, math.nan, math.inf, "0.5"])
def test_scale_score_out_of_range_is_refused(bad) -> None:
    with pytest.raises(ParameterError):
        gamma_from_scale_score(bad)


def test_custom_cuts() -> None:
    assert gamma_from_scale_score(0.45, cuts=(0.5, 0.8)) == 0.3
    with pytest.raises(ParameterError):
        gamma_from_scale_score(0.5, cuts=(0.8, 0.5))


def test_segment_features_of_steady_following() -> None:
    n = 50
    f = segment_features(np.full(n, 15.0), np.zeros(n), np.full(n, 30.0), np.full(n, 15.0), 0.1)
    d = dict(zip(STYLE_FEATURE_NAMES, f, strict=True))
    assert d["accel_std_mps2"] == 0.0 and d["jerk_abs_max_mps3"] == 0.0
    assert d["thw_mean_s"] == pytest.approx(2.0) and d["thw_min_s"] == pytest.approx(2.0)
    assert d["speed_mean_mps"] == 15.0 and d["speed_dev_leader_mean_mps"] == 0.0


def test_segment_without_leader_reads_free_driving() -> None:
    n = 20
    f = segment_features(np.full(n, 15.0), np.zeros(n), np.full(n, np.nan), np.zeros(n), 0.1)
    assert dict(zip(STYLE_FEATURE_NAMES, f, strict=True))["thw_min_s"] == 10.0


def test_classifier_recovers_separable_classes() -> None:
    rng = np.random.default_rng(0)
    d = len(STYLE_FEATURE_NAMES)
    centres = rng.normal(0, 3, size=(3, d))
    g = np.repeat(STYLE_CLASSES, 100)
    x = np.concatenate([c + rng.normal(0, 0.5, size=(100, d)) for c in centres])
    clf = fit_style_classifier(x, g)
    p = clf.predict_proba(x)
    assert np.allclose(p.sum(axis=1), 1.0)
    cm = confusion_matrix(g, clf.predict_gamma(x))
    assert np.trace(cm) == 300


def test_shipped_classifier_loads_and_its_metadata_is_complete() -> None:
    clf = load_style_classifier()
    meta = json.loads(DEFAULT_STYLE_MODEL.read_text())
    assert clf.classes == STYLE_CLASSES
    for key in ("test_confusion", "test_accuracy", "train_data_hash", "test_data_hash", "source"):
        assert key in meta


def test_missing_or_mismatched_classifier_raises(tmp_path: Path) -> None:
    with pytest.raises(ModelWeightsError, match="not found"):
        load_style_classifier(tmp_path / "none.json")
    d = json.loads(DEFAULT_STYLE_MODEL.read_text())
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**d, "features": ["speed"]}))
    with pytest.raises(ModelWeightsError, match="features"):
        load_style_classifier(bad)
    bad.write_text(json.dumps({**d, "coef": [[1.0, 2.0]]}))
    with pytest.raises(ModelWeightsError, match="shape"):
        load_style_classifier(bad)
    bad.write_text("{")
    with pytest.raises(ModelWeightsError, match="unreadable"):
        load_style_classifier(bad)


def test_the_training_scenario_copy_is_the_one_the_classifier_records() -> None:
    recorded = json.loads(DEFAULT_STYLE_MODEL.read_text())["source"]["scenario_sha256"]
    assert hashlib.sha256(TRAINING_SCENARIO.read_bytes()).hexdigest() == recorded, (
        f"the classifier was trained on a scenario with SHA-256 {recorded}; freeze a copy of it under "
        "tests/tgld/data/ and name it in TRAINING_SCENARIO"
    )


def test_shipped_classifier_reproduces_its_recorded_check_subset() -> None:
    from tgld.scenario import load_scenario

    chk = json.loads(DEFAULT_STYLE_MODEL.read_text())["check_subset"]
    trials = range(STYLE_TEST_TRIALS.start, STYLE_TEST_TRIALS.start + chk["n_test_trials"])
    x, g = synthetic_style_data(load_scenario(TRAINING_SCENARIO), trials)
    assert hash_arrays(x, g) == chk["test_data_hash"]  # the simulator regenerates the same data
    assert load_style_classifier().predict_gamma(x).tolist() == chk["predicted_gamma"]


@pytest.mark.slow
def test_shipped_classifier_reproduces_its_recorded_confusion_matrix() -> None:
    from tgld.scenario import load_scenario

    # The classifier was trained and tested on the shipped scenario of round 5 (registration 4's start);
    # its record is reproduced on a frozen copy of that file, whose SHA-256 the metadata records (the test
    # below), so a later scenario change leaves this test meaningful.
    training_scenario = TRAINING_SCENARIO
    meta = json.loads(DEFAULT_STYLE_MODEL.read_text())
    x, g = synthetic_style_data(load_scenario(training_scenario), STYLE_TEST_TRIALS)
    cm = confusion_matrix(g, load_style_classifier().predict_gamma(x))
    assert cm.tolist() == meta["test_confusion"]
