"""The LSTM predictor: training lowers the validation loss, shipped weights reproduce their metadata, bad weights fail loudly."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tgld.errors import ModelWeightsError
from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario
from tgld.trust import predictor as pr
from tgld.trust.data import SyntheticSpec, hash_arrays, read_samples_csv, stack_windows, synthetic_tracks
from tgld.trust.features import FEATURE_NAMES

META = json.loads(pr.DEFAULT_WEIGHTS.with_suffix(".json").read_text())


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO_PATH)


TRAINING_SCENARIO = Path(__file__).parent / "data" / "trust_scenario_round5.toml"
"""The scenario the shipped weights were trained and checked on: a frozen copy of the shipped one at round 5
(registration 4's start, the SV level with HV1; docs/trust.md, "Round 5"). The weights' metadata records its
SHA-256, so when the shipped scenario changes, the recorded errors still reproduce here, and a retrain on a new
scenario fails ``test_the_training_scenario_copy_is_the_one_the_weights_record`` until a copy of it is frozen."""


@pytest.fixture(scope="module")
def training_scenario():
    return load_scenario(TRAINING_SCENARIO)


def test_the_training_scenario_copy_is_the_one_the_weights_record() -> None:
    recorded = META["source"]["scenario_sha256"]
    assert hashlib.sha256(TRAINING_SCENARIO.read_bytes()).hexdigest() == recorded, (
        f"the weights were trained on a scenario with SHA-256 {recorded}; freeze a copy of it under tests/tgld/data/ "
        "and name it in TRAINING_SCENARIO"
    )


def _val_tracks(scenario, n: int | None = None):
    v = META["source"]["val"]
    spec = SyntheticSpec(v["start"], v["stop"] if n is None else v["start"] + n, v["controller"])
    return list(synthetic_tracks(scenario, spec.indices, controller=spec.controller))


def test_training_on_a_tiny_generated_dataset_lowers_the_validation_loss(scenario) -> None:
    tracks = list(synthetic_tracks(scenario, range(900_000, 900_008)))
    h, k = pr.HISTORY_STEPS, pr.HORIZON_STEPS
    x_tr, y_tr = stack_windows(tracks[:6], h, k)
    x_va, y_va = stack_windows(tracks[6:], h, k)
    res = pr.train(x_tr, y_tr, x_va, y_va, epochs=3, seed=0, hidden=16)
    assert len(res.val_loss) == 4
    assert min(res.val_loss[1:]) < res.val_loss[0]
    assert res.train_loss[-1] < res.train_loss[0]


def test_training_is_seeded(scenario) -> None:
    tracks = list(synthetic_tracks(scenario, range(900_010, 900_013)))
    x, y = stack_windows(tracks, pr.HISTORY_STEPS, pr.HORIZON_STEPS)
    a = pr.train(x[:300], y[:300], x[300:400], y[300:400], epochs=1, seed=5, hidden=8)
    b = pr.train(x[:300], y[:300], x[300:400], y[300:400], epochs=1, seed=5, hidden=8)
    assert a.val_loss == b.val_loss


def test_metadata_records_what_loading_needs() -> None:
    for key in (
        "features",
        "feature_mean",
        "feature_std",
        "history_steps",
        "horizon_steps",
        "train_data_hash",
        "val_data_hash",
        "val_rmse_mps2",
        "torch_version",
    ):
        assert key in META
    assert tuple(META["features"]) == FEATURE_NAMES
    assert pr.DEFAULT_WEIGHTS.stat().st_size < 200_000  # small


def test_shipped_weights_reproduce_their_recorded_check_error(training_scenario) -> None:
    chk = META["check_subset"]
    x, y = stack_windows(
        _val_tracks(training_scenario, chk["n_val_trials"]), META["history_steps"], META["horizon_steps"]
    )
    assert hash_arrays(x, y) == chk["val_data_hash"]  # the simulator regenerates the same data
    p = pr.load()
    rmse = float(np.sqrt(np.mean((p.predict_batch(x).astype(np.float64) - y) ** 2)))
    assert rmse == pytest.approx(chk["rmse_mps2"], rel=1e-4)


@pytest.mark.slow
def test_shipped_weights_reproduce_their_recorded_validation_error(training_scenario) -> None:
    x, y = stack_windows(_val_tracks(training_scenario), META["history_steps"], META["horizon_steps"])
    assert hash_arrays(x, y) == META["val_data_hash"]
    p = pr.load()
    rmse = float(np.sqrt(np.mean((p.predict_batch(x).astype(np.float64) - y) ** 2)))
    assert rmse == pytest.approx(META["val_rmse_mps2"], rel=1e-4)
    assert rmse < META["baseline_const_accel_rmse_mps2"]


def _copy(tmp_path: Path) -> Path:
    dst = tmp_path / "trust_lstm.pt"
    shutil.copy(pr.DEFAULT_WEIGHTS, dst)
    shutil.copy(pr.DEFAULT_WEIGHTS.with_suffix(".json"), dst.with_suffix(".json"))
    return dst


def _edit_meta(path: Path, **changes) -> None:
    j = path.with_suffix(".json")
    d = json.loads(j.read_text())
    d.update(changes)
    j.write_text(json.dumps(d))


def test_missing_weights_raise(tmp_path: Path) -> None:
    with pytest.raises(ModelWeightsError, match="not found"):
        pr.load(tmp_path / "nope.pt")
    w = _copy(tmp_path)
    w.with_suffix(".json").unlink()
    with pytest.raises(ModelWeightsError, match="metadata"):
        pr.load(w)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"features": list(FEATURE_NAMES[::-1])}, "features"),
        ({"feature_std": [1.0] * (len(FEATURE_NAMES) - 1)}, "feature_std"),
        ({"hidden_units": 64}, "architecture"),
        ({"horizon_steps": 30}, "architecture"),
        ({"format_version": 99}, "format_version"),
        ({"step_s": 0.05}, "step_s"),
    ],
)
def test_mismatched_metadata_raises(tmp_path: Path, changes: dict, match: str) -> None:
    w = _copy(tmp_path)
    _edit_meta(w, **changes)
    with pytest.raises(ModelWeightsError, match=match):
        pr.load(w)


def test_corrupt_weights_raise(tmp_path: Path) -> None:
    w = _copy(tmp_path)
    w.write_bytes(b"not a torch file")
    with pytest.raises(ModelWeightsError, match="cannot be read"):
        pr.load(w)


def test_loader_of_the_package_raises_too(tmp_path: Path) -> None:
    from tgld.trust import load_default_estimator

    with pytest.raises(ModelWeightsError):
        load_default_estimator(0.5, weights=tmp_path / "absent.pt")


def test_samples_csv_round_trip(tmp_path: Path, scenario) -> None:
    """An exported samples.csv (with trial_id) gives the same features as the simulator's rows."""
    import csv

    from tgld.drivers import make_driver
    from tgld.episode import SAMPLE_COLUMNS
    from tgld.study import run_trial

    res = run_trial(scenario, "gap_acceptance", make_driver(0.5, 0.5), np.random.SeedSequence([1]), sample_every=1)
    path = tmp_path / "samples.csv"
    with path.open("w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=("trial_id", *SAMPLE_COLUMNS))
        wr.writeheader()
        for r in res.samples:
            wr.writerow({"trial_id": "T1", **r})
            wr.writerow({"trial_id": "T2", **r})
    tracks = read_samples_csv(path)
    assert [t.trial_id for t in tracks] == ["T1", "T2"]
    ref = next(iter(synthetic_tracks(scenario, range(0, 1))))
    assert tracks[0].features.shape[1] == ref.features.shape[1]
    # 60 Hz rows are thinned to the 10 Hz trust rate.
    assert np.allclose(np.diff(tracks[0].t_s), 0.1, atol=1e-6)
