"""``tgld calibrate-trust``: refit the calibration of the raw online trust estimate (eq. 15) from a study.

Reads the trials of a study (a simulate folder, an export folder, or ``--database-url`` with
``--study``: the same sources as ``tgld analyze``), pairs each finished trial's raw estimate
(``final_p_j_raw``: since round 4 the evidence mean m of eq. 15 over the interaction, the value the
calibration maps; docs/trust.md) with its questionnaire score (``trust_score``; ``--target trust_latent`` fits a
synthetic study on its ground truth), fits ``tgld.trust.calibration.fit_trust_calibration``
(isotonic, monotone) and writes it with its metadata (source, n, date, fit error) to ``--out``
(default ``data/models/trust_calibration.json``, the file the trust model loads when present).

``--steadiness-weight`` chooses lambda of the evidence e = (m + lambda u) / (1 + lambda) the calibration
maps (round 6, docs/trust.md): ``shipped`` (default) fits on ``final_p_j_raw`` as it is, with the shipped
config's lambda; a number, or ``auto``, recomputes e per trial from its recorded parts
(``final_trust_evidence_mean`` m, ``final_trust_steadiness`` u, ``final_trust_updates`` n; 0.5 where n = 0,
as the estimator does) with ``tgld.trust.estimator.combine_evidence``. ``auto`` takes the lambda of
``tgld.trust.evaluate.STEADINESS_WEIGHT_GRID`` whose calibrated p_j, weighed with the prior as the
estimator weighs it (n0 of the shipped config, against the trial's n), ranks the target best under 2-fold
cross-validation (Spearman rho; ``choose_steadiness_weight``). The calibration records its lambda, and the
server and ``tgld simulate`` run the estimator with it (``tgld.trust.load_default_estimator``).
"""

from __future__ import annotations

import argparse
import math
from datetime import UTC, datetime
from pathlib import Path

from server.analysis_source import TrialSource, load_database, load_folder
from tgld.analysis import TRUST_EVIDENCE_COLUMNS, AnalysisInputError, calibration_evidence, calibration_pairs
from tgld.trust import DEFAULT_CALIBRATION, TrustConfig
from tgld.trust.calibration import fit_trust_calibration, save_calibration
from tgld.trust.estimator import evidence_of_trials
from tgld.trust.evaluate import STEADINESS_WEIGHT_GRID, choose_steadiness_weight

NAME = "calibrate-trust"
HELP = "Refit the calibration of raw p_j (eq. 15) onto a study's questionnaire trust scores, and write it."
DEFAULT_OUT = DEFAULT_CALIBRATION
"""data/models/trust_calibration.json; named by ``tgld.trust``, not by its predictor module, whose import
(torch, about 200 MB) would otherwise reach every ``tgld`` command, ``tgld serve`` included."""
TARGETS = ("trust_score", "trust_latent")
RAW_COLUMNS = ("final_p_j_raw", "final_p_j")
STEADINESS_AUTO = "auto"
STEADINESS_SHIPPED = "shipped"


def steadiness_weight_choice(text: str) -> str | float:
    """``--steadiness-weight``: ``auto``, ``shipped`` or lambda, a finite number >= 0."""
    if text in (STEADINESS_AUTO, STEADINESS_SHIPPED):
        return text
    try:
        lam = float(text)
    except ValueError:
        lam = math.nan
    if not (math.isfinite(lam) and lam >= 0.0):
        raise argparse.ArgumentTypeError(f"must be auto, shipped or a finite number >= 0, got {text!r}")
    return lam


def register(parser: argparse.ArgumentParser) -> None:
    """``tgld calibrate-trust [DIR | --database-url URL --study NAME] [--target T] [--steadiness-weight W]
    [--out PATH]``."""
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
        help="the raw estimate: final_p_j_raw (the estimator's evidence before calibration, default); "
        "final_p_j only for data recorded with a constant trust model or before calibration existed (then it "
        "holds the running mean with its prior, so the fit is approximate)",
    )
    grid = ", ".join(f"{v:g}" for v in STEADINESS_WEIGHT_GRID)
    parser.add_argument(
        "--steadiness-weight",
        type=steadiness_weight_choice,
        default=STEADINESS_SHIPPED,
        metavar="{auto,shipped,LAMBDA}",
        help="lambda of the evidence e = (m + lambda u) / (1 + lambda) the calibration maps: shipped (default) fits "
        f"on final_p_j_raw as it is, with the shipped lambda ({TrustConfig().steadiness_weight:g}); a number "
        "recomputes e per trial from final_trust_evidence_mean (m) and final_trust_steadiness (u); auto takes "
        f"the lambda of {{{grid}}} whose calibrated p_j (weighed with the prior against final_trust_updates, as "
        "the estimator does) has the best 2-fold cross-validated Spearman rho with the target, and prints every "
        "score. The file records lambda; the estimator runs with it",
    )
    parser.add_argument("--n-min", type=int, default=20, help="fewest trials to fit on (default 20)")
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help="where to write the calibration (default data/models/trust_calibration.json)",
    )


def _load(args: argparse.Namespace) -> tuple[TrialSource, str]:
    """The study's trials (a folder, or the database with ``--study``) and a label for the metadata."""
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
    return source, label


def run(args: argparse.Namespace) -> int:
    """Read the study, choose lambda, fit, write; print the fit's figures (and every lambda's score with auto)."""
    source, label = _load(args)
    choice = args.steadiness_weight
    fitted_at = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    if choice == STEADINESS_SHIPPED:
        pairs = calibration_pairs(source.rows, source=source.label, raw_column=args.raw_column, target=args.target)
        raw, target, n_trials = pairs.raw, pairs.target, pairs.n_trials
        # The exported raw values are the evidence of the estimator that ran the study: the shipped one.
        lam = TrustConfig().steadiness_weight
        what = args.raw_column
    else:
        if args.raw_column != "final_p_j_raw":
            raise AnalysisInputError(
                f"--steadiness-weight {choice} recomputes final_p_j_raw from its parts; it cannot use --raw-column "
                f"{args.raw_column}"
            )
        ev = calibration_evidence(source.rows, source=source.label, target=args.target)
        if choice == STEADINESS_AUTO:
            lam, scores = choose_steadiness_weight(
                ev.evidence_mean, ev.steadiness, ev.n_updates, ev.target, TrustConfig().prior_weight
            )
            print(f"steadiness weight lambda, 2-fold cross-validated calibrated p_j against {args.target}:")
            for sc in scores:
                mark = "  <- chosen" if sc.value == lam else ""
                print(f"  lambda {sc.value:g}: Spearman rho {sc.rho:.3f}, mean |p_j - target| {sc.mae:.3f}{mark}")
        else:
            lam = float(choice)
        print(f"lambda = {lam:g}")
        raw = evidence_of_trials(ev.evidence_mean, ev.steadiness, ev.n_updates, lam)
        target, n_trials = ev.target, ev.n_trials
        what = f"evidence of {', '.join(TRUST_EVIDENCE_COLUMNS)} at lambda {lam:g}"
    cal = fit_trust_calibration(
        raw,
        target,
        source=f"{label} ({what} on {args.target})",
        fitted_at=fitted_at,
        target_name=args.target,
        n_min=args.n_min,
        steadiness_weight=lam,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_calibration(cal, args.out)
    m = cal.meta
    print(
        f"{source.label}: fitted on {m.n} of {n_trials} finished trials, {len(cal.knots_raw)} knots, "
        f"lambda {m.steadiness_weight:g}; RMSE {m.rmse:.3f} (uncalibrated {m.rmse_identity:.3f}), MAE {m.mae:.3f}"
    )
    print(f"wrote {args.out}")
    return 0
