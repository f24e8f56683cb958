"""Driving-style classification: the scale-score mapping and the trajectory classifier."""

from __future__ import annotations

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


@pytest.mark.slow
def test_shipped_classifier_reproduces_its_recorded_confusion_matrix() -> None:
    from tgld.scenario import load_scenario

    # The classifier was trained and tested on the shipped scenario at 8c34d8a, before registration 4
    # moved the SV's start; it was not retrained, so its record is reproduced on that scenario (the
    # frozen copy the golden decisions and the predictor's checks share).
    training_scenario = Path(__file__).parent / "data" / "golden_scenario.toml"
    meta = json.loads(DEFAULT_STYLE_MODEL.read_text())
    x, g = synthetic_style_data(load_scenario(training_scenario), STYLE_TEST_TRIALS)
    cm = confusion_matrix(g, load_style_classifier().predict_gamma(x))
    assert cm.tolist() == meta["test_confusion"]
