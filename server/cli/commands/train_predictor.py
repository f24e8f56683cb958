"""``tgld train-predictor``: train the trust estimator's LSTM (paper eq. 10) and write weights plus metadata."""

from __future__ import annotations

import argparse
import hashlib
import logging
from pathlib import Path

from tqdm import tqdm

from tgld.errors import ParameterError
from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario

NAME = "train-predictor"
HELP = "Train the trust predictor LSTM on synthetic drivers or an exported samples.csv; write weights and metadata."

logger = logging.getLogger(__name__)

STYLE_CHECK_TRIALS = 30
"""Test trials of the style classifier's check subset (its metadata; reproduced by a quick test)."""


def register(parser: argparse.ArgumentParser) -> None:
    """Options of the command."""
    parser.add_argument(
        "--model",
        choices=("predictor", "style", "all"),
        default="predictor",
        help="what to train: the LSTM predictor (default), the style classifier, or both",
    )
    parser.add_argument(
        "--samples-csv", type=Path, help="train on an exported HIL samples.csv instead of synthetic data"
    )
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO_PATH, help="scenario file for synthetic data")
    parser.add_argument("--controller", default="gap_acceptance", help="SV controller of the synthetic trials")
    parser.add_argument("--train-trials", type=int, default=600, help="synthetic training trials (default 600)")
    parser.add_argument("--val-trials", type=int, default=150, help="synthetic validation trials (default 150)")
    parser.add_argument("--first-trial", type=int, default=0, help="index of the first synthetic trial (default 0)")
    parser.add_argument("--val-fraction", type=float, default=0.2, help="validation share of CSV trials (default 0.2)")
    parser.add_argument(
        "--epochs", type=int, default=20, help="training epochs (default 20, as for the shipped weights)"
    )
    parser.add_argument("--batch-size", type=int, default=256, help="minibatch size (default 256)")
    parser.add_argument("--lr", type=float, default=3e-3, help="Adam learning rate (default 3e-3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of torch, the split and the shuffling (default 0)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1: faster for this small LSTM)")
    parser.add_argument(
        "--out", type=Path, default=None, help="weights path (default data/models/trust_lstm.pt; metadata beside it)"
    )


def run(args: argparse.Namespace) -> int:
    """Train what ``--model`` names."""
    if args.model in ("predictor", "all"):
        _train_predictor(args)
    if args.model in ("style", "all"):
        _train_style(args)
    return 0


def _sha256(path: Path) -> str:
    """SHA-256 of the scenario file the synthetic data ran on: a reproduce test needs the same bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _train_style(args: argparse.Namespace) -> None:
    """Fit the style classifier on synthetic drivers and report its held-out confusion matrix."""
    import numpy as np

    from tgld import style as st

    if args.samples_csv is not None:
        raise ParameterError(
            "the style classifier trains on synthetic drivers only (recorded data has no style labels)"
        )
    sc = load_scenario(args.scenario)
    x, g = st.synthetic_style_data(
        sc, st.STYLE_TRAIN_TRIALS, args.controller, progress=lambda it, total: tqdm(it, total=total, desc="style train")
    )
    xt, gt = st.synthetic_style_data(
        sc, st.STYLE_TEST_TRIALS, args.controller, progress=lambda it, total: tqdm(it, total=total, desc="style test")
    )
    clf = st.fit_style_classifier(x, g)
    cm = st.confusion_matrix(gt, clf.predict_gamma(xt))
    cm_train = st.confusion_matrix(g, clf.predict_gamma(x))
    from tgld.trust.data import DATA_TAG, hash_arrays

    extra = {
        "model": "multinomial logistic regression on standardised features, L-BFGS",
        "l2_penalty": st.L2_PENALTY,
        "source": {
            "kind": "synthetic",
            "scenario": sc.name,
            "scenario_sha256": _sha256(args.scenario),
            "controller": args.controller,
            "data_tag": DATA_TAG,
            "train": [st.STYLE_TRAIN_TRIALS.start, st.STYLE_TRAIN_TRIALS.stop],
            "test": [st.STYLE_TEST_TRIALS.start, st.STYLE_TEST_TRIALS.stop],
            "trust": "uniform [0, 1]",
        },
        "train_data_hash": hash_arrays(x, g),
        "test_data_hash": hash_arrays(xt, gt),
        "test_confusion": cm.tolist(),
        "test_accuracy": float(np.trace(cm) / cm.sum()),
        # A quick test regenerates these first test trials and reproduces the classes (the slow one, the matrix).
        "check_subset": {
            "n_test_trials": STYLE_CHECK_TRIALS,
            "test_data_hash": hash_arrays(xt[:STYLE_CHECK_TRIALS], gt[:STYLE_CHECK_TRIALS]),
            "predicted_gamma": [float(v) for v in clf.predict_gamma(xt[:STYLE_CHECK_TRIALS])],
        },
        "train_accuracy": float(np.trace(cm_train) / cm_train.sum()),
    }
    path = st.save_style_classifier(clf, extra)
    print("style classifier, held-out confusion matrix:")
    print(st.format_confusion(cm))
    print(f"wrote {path}")


def _train_predictor(args: argparse.Namespace) -> None:
    """Generate or read the data, train, evaluate on the validation split, save."""
    import numpy as np
    import torch

    from tgld.trust import predictor as pr
    from tgld.trust.data import (
        SyntheticSpec,
        hash_arrays,
        read_samples_csv,
        split_tracks,
        stack_windows,
        synthetic_tracks,
    )

    if args.epochs < 1 or args.train_trials < 1 or args.val_trials < 1:
        raise ParameterError("epochs, train-trials and val-trials must be >= 1")
    torch.set_num_threads(max(1, args.threads))
    out = args.out or pr.DEFAULT_WEIGHTS
    h, k = pr.HISTORY_STEPS, pr.HORIZON_STEPS
    if args.samples_csv is not None:
        tracks = read_samples_csv(args.samples_csv, pr.STEP_S)
        if not tracks:
            raise ParameterError(f"{args.samples_csv}: no HV samples found")
        train_tr, val_tr = split_tracks(tracks, args.val_fraction, args.seed)
        source = {"kind": "samples_csv", "path": str(args.samples_csv), "n_trials": len(tracks)}
    else:
        sc = load_scenario(args.scenario)
        train_spec = SyntheticSpec(args.first_trial, args.first_trial + args.train_trials, args.controller)
        val_spec = SyntheticSpec(train_spec.stop, train_spec.stop + args.val_trials, args.controller)
        n_all = args.train_trials + args.val_trials
        with tqdm(total=n_all, desc="simulate", unit="trial") as bar:
            train_tr, val_tr = [], []
            for spec, dest in ((train_spec, train_tr), (val_spec, val_tr)):
                for tr in synthetic_tracks(sc, spec.indices, controller=spec.controller):
                    dest.append(tr)
                    bar.update(1)
        source = {
            "kind": "synthetic",
            "scenario": sc.name,
            "scenario_sha256": _sha256(args.scenario),
            "train": train_spec.to_json(),
            "val": val_spec.to_json(),
        }
    x_tr, y_tr = stack_windows(train_tr, h, k)
    x_va, y_va = stack_windows(val_tr, h, k)
    if len(x_tr) == 0 or len(x_va) == 0:
        raise ParameterError("too little data: need trials longer than the history plus the horizon")
    print(f"windows: {len(x_tr)} train, {len(x_va)} validation ({len(train_tr)} / {len(val_tr)} trials)")
    res = pr.train(
        x_tr,
        y_tr,
        x_va,
        y_va,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        progress=True,
    )
    p = res.predictor
    pred = p.predict_batch(x_va)
    base = pr.constant_accel_baseline(x_va, k)
    by_step = pr.rmse_by_step(pred, y_va)
    base_by_step = pr.rmse_by_step(base, y_va)
    rmse = float(np.sqrt(np.mean((pred.astype(np.float64) - y_va) ** 2)))
    n_check = min(10, len(val_tr))
    x_c, y_c = stack_windows(val_tr[:n_check], h, k)
    check_rmse = float(np.sqrt(np.mean((p.predict_batch(x_c).astype(np.float64) - y_c) ** 2)))
    p.meta.extra.update(
        {
            "source": source,
            "train_data_hash": hash_arrays(x_tr, y_tr),
            "val_data_hash": hash_arrays(x_va, y_va),
            "n_train_windows": int(len(x_tr)),
            "n_val_windows": int(len(x_va)),
            "val_rmse_mps2": rmse,
            "val_rmse_one_step_mps2": float(by_step[0]),
            "val_rmse_by_step_mps2": [float(v) for v in by_step],
            "baseline_const_accel_rmse_mps2": float(np.sqrt(np.mean((base.astype(np.float64) - y_va) ** 2))),
            "baseline_const_accel_rmse_one_step_mps2": float(base_by_step[0]),
            "check_subset": {"n_val_trials": n_check, "val_data_hash": hash_arrays(x_c, y_c), "rmse_mps2": check_rmse},
            "training": {
                "seed": args.seed,
                "epochs": args.epochs,
                "batch_size": args.batch_size,
                "lr": args.lr,
                "train_mse_by_epoch": [round(v, 6) for v in res.train_loss],
                "val_mse_by_epoch": [round(v, 6) for v in res.val_loss],
            },
        }
    )
    json_path = pr.save(p, out)
    print(
        f"validation RMSE over the {k}-step horizon: {rmse:.4f} m/s^2 (constant-acceleration baseline {p.meta.extra['baseline_const_accel_rmse_mps2']:.4f})"
    )
    print(f"one-step RMSE: {by_step[0]:.4f} m/s^2 (baseline {base_by_step[0]:.4f})")
    print(f"wrote {out} and {json_path}")
