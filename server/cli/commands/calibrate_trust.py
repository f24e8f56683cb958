"""``tgld calibrate-trust``: refit the calibration of the raw online trust estimate (eq. 15) from a study.

Reads the trials of a study (a simulate folder, an export folder, or ``--database-url`` with
``--study``: the same sources as ``tgld analyze``), pairs each finished trial's raw estimate
(``final_p_j_raw``: since round 4 the evidence mean m of eq. 15 over the interaction, the value the
calibration maps; docs/trust.md) with its questionnaire score (``trust_score``; ``--target trust_latent`` fits a
synthetic study on its ground truth), fits ``tgld.trust.calibration.fit_trust_calibration``
(isotonic, monotone) and writes it with its metadata (source, n, date, fit error) to ``--out``
(default ``data/models/trust_calibration.json``, the file the trust model loads when present).
"""

from __future__ import annotations

import argparse
from datetime import UTC, datetime
from pathlib import Path

from server.analysis_source import load_database, load_folder
from tgld.analysis import AnalysisInputError, calibration_pairs
from tgld.trust import DEFAULT_CALIBRATION, TrustConfig
from tgld.trust.calibration import fit_trust_calibration, save_calibration

NAME = "calibrate-trust"
HELP = "Refit the calibration of raw p_j (eq. 15) onto a study's questionnaire trust scores, and write it."
DEFAULT_OUT = DEFAULT_CALIBRATION
"""data/models/trust_calibration.json; named by ``tgld.trust``, not by its predictor module, whose import
(torch, about 200 MB) would otherwise reach every ``tgld`` command, ``tgld serve`` included."""
TARGETS = ("trust_score", "trust_latent")
RAW_COLUMNS = ("final_p_j_raw", "final_p_j")


def register(parser: argparse.ArgumentParser) -> None:
    """``tgld calibrate-trust [DIR | --database-url URL --study NAME] [--target T] [--out PATH]``."""
    parser.add_argument(
        "dir",
        type=Path,
        nargs="?",
        metavar="DIR",
        help="output folder of `tgld simulate` or `tgld export` (holds trials.csv)",
    )
    parser.add_argument("--database-url", help="read the study database instead of a folder (with --study)")
    parser.add_argument("--study", help="study name (with --database-url)")
    parser.add_argument(
        "--target",
        choices=TARGETS,
        default="trust_score",
        help="what p_j is calibrated onto: the questionnaire score (default) or, for a synthetic "
        "study, the latent trust",
    )
    parser.add_argument(
        "--raw-column",
        choices=RAW_COLUMNS,
        default="final_p_j_raw",
        help="the raw estimate: final_p_j_raw (the evidence mean of eq. 15 before calibration, default); "
        "final_p_j only for data recorded with a constant trust model or before calibration existed (then it "
        "holds the running mean with its prior, so the fit is approximate)",
    )
    parser.add_argument("--n-min", type=int, default=20, help="fewest trials to fit on (default 20)")
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help="where to write the calibration (default data/models/trust_calibration.json)",
    )


def run(args: argparse.Namespace) -> int:
    """Read the study, fit, write; print the fit's figures."""
    if args.database_url is not None:
        if args.dir is not None:
            raise AnalysisInputError("give either DIR or --database-url, not both")
        if not args.study:
            raise AnalysisInputError("--database-url needs --study NAME")
        from server.db import make_engine

        engine = make_engine(args.database_url)
        try:
            source = load_database(engine, args.study)
        finally:
            engine.dispose()
        label = f"study {args.study}"
    elif args.dir is not None:
        if args.study is not None:
            raise AnalysisInputError("--study needs --database-url")
        source = load_folder(args.dir)
        label = str(args.dir)
    else:
        raise AnalysisInputError("give DIR (a simulate or export folder) or --database-url URL --study NAME")
    pairs = calibration_pairs(source.rows, source=source.label, raw_column=args.raw_column, target=args.target)
    cal = fit_trust_calibration(
        pairs.raw,
        pairs.target,
        source=f"{label} ({args.raw_column} on {args.target})",
        fitted_at=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        target_name=args.target,
        n_min=args.n_min,
        # The exported raw values are the evidence of the estimator that ran the study: the shipped one.
        steadiness_weight=TrustConfig().steadiness_weight,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_calibration(cal, args.out)
    m = cal.meta
    print(
        f"{source.label}: fitted on {m.n} of {pairs.n_trials} finished trials, {len(cal.knots_raw)} knots; "
        f"RMSE {m.rmse:.3f} (uncalibrated {m.rmse_identity:.3f}), MAE {m.mae:.3f}"
    )
    print(f"wrote {args.out}")
    return 0
