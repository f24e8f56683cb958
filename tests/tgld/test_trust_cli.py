"""``tgld train-predictor`` and ``tgld bench trust`` end to end, on tiny settings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from tgld.trust import predictor as pr


def test_train_predictor_writes_loadable_weights_with_metadata(tmp_path: Path, capsys) -> None:
    out = tmp_path / "m" / "trust_lstm.pt"
    rc = main(["train-predictor", "--train-trials", "4", "--val-trials", "2", "--epochs", "1", "--out", str(out)])
    assert rc == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["source"]["train"] == {"start": 0, "stop": 4, "controller": "gap_acceptance", "data_tag": 40404}
    assert meta["source"]["val"]["start"] == 4
    assert np.isfinite(meta["val_rmse_mps2"])
    p = pr.load(out)
    assert p.predict(np.zeros((p.history, len(meta["features"])), np.float32)).shape == (p.horizon,)
    assert "validation RMSE" in capsys.readouterr().out


def test_train_predictor_from_samples_csv(tmp_path: Path) -> None:
    import csv

    from tgld.drivers import make_driver
    from tgld.episode import SAMPLE_COLUMNS
    from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario
    from tgld.study import run_trial

    sc = load_scenario(DEFAULT_SCENARIO_PATH)
    path = tmp_path / "samples.csv"
    with path.open("w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=("trial_id", *SAMPLE_COLUMNS))
        wr.writeheader()
        for k in range(3):
            res = run_trial(sc, "gap_acceptance", make_driver(0.5, 0.3 * k), np.random.SeedSequence([k]))
            wr.writerows({"trial_id": f"T{k}", **r} for r in res.samples)
    out = tmp_path / "csv_lstm.pt"
    assert main(["train-predictor", "--samples-csv", str(path), "--epochs", "1", "--out", str(out)]) == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["source"] == {"kind": "samples_csv", "path": str(path), "n_trials": 3}


def test_bench_trust_prints_latency_percentiles(capsys) -> None:
    rc = main(["bench", "trust", "--updates", "50", "--rho-trials", "0", "--rmse-trials", "0", "--style-trials", "0"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "p50" in out and "p99" in out and "Z = 100" in out


def test_bench_trust_fits_a_calibration_on_another_scenario_with_its_metadata(tmp_path: Path, capsys) -> None:
    import hashlib

    from tgld.scenario import DEFAULT_SCENARIO_PATH
    from tgld.trust.calibration import load_calibration

    scen = tmp_path / "copy.toml"
    scen.write_bytes(DEFAULT_SCENARIO_PATH.read_bytes() + b"\n# a copy\n")
    out = tmp_path / "cal.json"
    args = ["bench", "trust", "--controller", "tgld", "--scenario", str(scen), "--fit-calibration", str(out)]
    args += ["--fit-trials", "20", "--eval-start", "50000", "--rho-trials", "3", "--thresholds", "5,4"]
    args += ["--updates", "20", "--rmse-trials", "0", "--style-trials", "0", "--no-ablation"]
    assert main(args) == 0
    cal = load_calibration(out)
    assert cal.meta.n == 20 and "10000-10019" in cal.meta.source
    assert cal.meta.scenario_sha256 == hashlib.sha256(scen.read_bytes()).hexdigest()
    assert "delta_x = eps_x 5 m, delta_v = eps_v 4 m/s" in cal.meta.estimator
    printed = capsys.readouterr().out
    assert "trials 50000-50002" in printed and "mean |p_j - tau|" in printed


def test_bench_trust_refuses_bad_thresholds(capsys) -> None:
    assert main(["bench", "trust", "--thresholds", "8", "--updates", "1", "--rho-trials", "0"]) == 2
    assert "--thresholds: expected 'x_m,v_mps'" in capsys.readouterr().err


def test_train_predictor_refuses_nonsense(capsys) -> None:
    assert main(["train-predictor", "--epochs", "0"]) == 2
    assert "error" in capsys.readouterr().err


@pytest.mark.slow
def test_the_estimator_measures_trust() -> None:
    """The reported figure: rho(p_j at merge, tau) >= 0.6 on the 200 evaluation trials, style known.

    Measured 2026-12-18 (round 4: registration 4's start, thresholds (8 m, 4 m/s), calibrated evidence mean):
    rho = 0.646 behind the gap-acceptance SV (gamma 0.3 / 0.5 / 0.7: 0.35 / 0.81 / 0.79); a strict xfail at
    0.462 in round 3. With TGLD in the loop see docs/trust.md 'Round 6' (held out: 0.881-0.889) and the test
    below."""
    from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario
    from tgld.trust import load_default_estimator
    from tgld.trust.evaluate import trust_validity_report

    rep = trust_validity_report(load_scenario(DEFAULT_SCENARIO_PATH), load_default_estimator())
    assert rep["spearman_rho"] >= 0.6


@pytest.mark.slow
def test_the_estimator_meets_both_targets_with_tgld_in_the_loop() -> None:
    """Issue 10 item 2's targets behind TGLD: rho >= 0.6 and mean |p_j - tau| <= 0.15 at the trial's end.

    Trials 70000-70199 were registration 6's held-out range (docs/trust.md, "Round 6"; registration 6's estimator
    gave decisive rho 0.885, mean error 0.106 there); the shipped, corrected estimator was evaluated on 80000-80199
    (registration 7: 0.851, 0.122). Here a regression guard on the spent range 70000-70199, not an evaluation."""
    from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario
    from tgld.trust import load_default_estimator
    from tgld.trust.evaluate import evaluate_online

    ev = evaluate_online(
        load_scenario(DEFAULT_SCENARIO_PATH), load_default_estimator(), range(70_000, 70_200), controller="tgld"
    )
    assert ev.spearman_rho >= 0.6
    assert ev.mean_abs_error <= 0.15
