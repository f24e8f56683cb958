"""``tgld calibrate-trust``: refit the calibration of the online trust estimate's raw evidence from a study.

Reads the trials of a study (a simulate folder, an export folder, or ``--database-url`` with
``--study``: the same sources as ``tgld analyze``), pairs each finished trial's raw value
(``final_p_j_raw``: since trust round 6 the evidence e = (m + lambda u) / (1 + lambda), m in rounds 4-5; the
value the calibration maps, docs/trust.md) with its questionnaire score (``trust_score``; ``--target
trust_latent`` fits a synthetic study on its ground truth), fits ``tgld.trust.calibration.fit_trust_calibration``
(isotonic, monotone) and writes it with its metadata (source, n, date, fit error, lambda) to ``--out``
(default ``data/models/trust_calibration.json``, the file the trust model loads when present). Trials without
any interaction update (n = 0: e is the prior convention 0.5, which the estimator never maps) are left out
wherever n is recorded.

``--steadiness-weight`` chooses lambda (round 6, docs/trust.md): ``recorded`` (default; ``shipped`` is its
deprecated alias) fits on ``final_p_j_raw`` as it is, with the lambda that produced it, inferred from the
recorded parts (``final_trust_evidence_mean`` m, ``final_trust_steadiness`` u, ``final_trust_updates`` n;
``tgld.analysis.recorded_evidence``: lambda = (e - m) / (u - e), one value for all trials, else an error), or
0 for data recorded before the parts were (rounds 4-5) and for ``--raw-column final_p_j``. A number, or
``auto``, recomputes e per trial from its parts with ``tgld.trust.estimator.combine_evidence``. ``auto`` takes
the lambda of ``tgld.trust.evaluate.STEADINESS_WEIGHT_GRID`` whose calibrated p_j, weighed with the prior as
the estimator weighs it (n0 of the shipped config, against the trial's n), ranks the target best under 2-fold
cross-validation with folds by participant (by position when the rows name no participant; Spearman rho;
``choose_steadiness_weight``). The calibration records its lambda, and the server and ``tgld simulate`` run
the estimator with it (``tgld.trust.load_default_estimator``).
"""

from __future__ import annotations

import argparse
import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from server.analysis_source import TrialSource, load_database, load_folder
from tgld.analysis import TRUST_EVIDENCE_COLUMNS, AnalysisInputError, calibration_evidence, recorded_evidence
from tgld.trust import DEFAULT_CALIBRATION, TrustConfig
from tgld.trust.calibration import fit_trust_calibration, save_calibration
from tgld.trust.estimator import evidence_of_trials
from tgld.trust.evaluate import STEADINESS_WEIGHT_GRID, choose_steadiness_weight, participant_folds

NAME = "calibrate-trust"
HELP = "Refit the calibration of the raw trust evidence e onto a study's questionnaire trust scores, and write it."
DEFAULT_OUT = DEFAULT_CALIBRATION
"""data/models/trust_calibration.json; named by ``tgld.trust``, not by its predictor module, whose import
(torch, about 200 MB) would otherwise reach every ``tgld`` command, ``tgld serve`` included."""
TARGETS = ("trust_score", "trust_latent")
RAW_COLUMNS = ("final_p_j_raw", "final_p_j")
STEADINESS_AUTO = "auto"
STEADINESS_RECORDED = "recorded"
STEADINESS_SHIPPED = "shipped"
"""Deprecated alias of ``recorded``: it used to stamp the shipped lambda whatever lambda produced the data."""


def steadiness_weight_choice(text: str) -> str | float:
    """``--steadiness-weight``: ``auto``, ``recorded`` (``shipped``, its deprecated alias) or lambda, a finite
    number >= 0."""
    if text in (STEADINESS_AUTO, STEADINESS_RECORDED, STEADINESS_SHIPPED):
        return text
    try:
        lam = float(text)
    except ValueError:
        lam = math.nan
    if not (math.isfinite(lam) and lam >= 0.0):
        raise argparse.ArgumentTypeError(f"must be auto, recorded or a finite number >= 0, got {text!r}")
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
        default=STEADINESS_RECORDED,
        metavar="{auto,recorded,LAMBDA}",
        help="lambda of the evidence e = (m + lambda u) / (1 + lambda) the calibration maps: recorded (default; "
        "shipped is a deprecated alias) fits on the raw column as it is, with the lambda that produced it, inferred "
        "from final_trust_evidence_mean (m), final_trust_steadiness (u) and final_trust_updates (n) as "
        "(e - m) / (u - e), or 0 for data without them (trust rounds 4-5) and for --raw-column final_p_j; a number "
        f"recomputes e per trial from m and u; auto takes the lambda of {{{grid}}} whose calibrated p_j (weighed "
        "with the prior against n, as the estimator does) has the best 2-fold cross-validated Spearman rho with "
        "the target, folds by participant, and prints every score. Trials with n = 0 are left out. The file "
        "records lambda; the estimator runs with it",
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


def _auto_folds(participant: tuple[str, ...] | None) -> np.ndarray | None:
    """Folds of ``auto``'s cross-validation: by participant (one participant's trials are not independent), or
    None (by position) with a line saying so when the rows name no participant."""
    if participant is None:
        print("no participant column: folds by position (i % 2), so one participant's trials may sit in both")
        return None
    try:
        return participant_folds(participant)
    except ValueError as err:
        raise AnalysisInputError(f"--steadiness-weight auto: {err}") from None


def run(args: argparse.Namespace) -> int:
    """Read the study, find or choose lambda, fit, write; print the fit's figures (and every lambda's score with
    auto)."""
    source, label = _load(args)
    choice = args.steadiness_weight
    fitted_at = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    if choice in (STEADINESS_RECORDED, STEADINESS_SHIPPED):
        if choice == STEADINESS_SHIPPED:
            print("--steadiness-weight shipped is deprecated: it is recorded (the lambda that produced the data)")
        rec = recorded_evidence(source.rows, source=source.label, raw_column=args.raw_column, target=args.target)
        raw, target, n_trials, n_idle, lam = rec.raw, rec.target, rec.n_trials, rec.n_idle, rec.steadiness_weight
        print(rec.note if rec.note is not None else f"recorded lambda: {rec.basis}")
        print(f"lambda = {lam:g}")
        what = args.raw_column
    else:
        if args.raw_column != "final_p_j_raw":
            raise AnalysisInputError(
                f"--steadiness-weight {choice} recomputes final_p_j_raw from its parts; it cannot use --raw-column "
                f"{args.raw_column}"
            )
        ev = calibration_evidence(source.rows, source=source.label, target=args.target)
        if choice == STEADINESS_AUTO:
            folds = _auto_folds(ev.participant)
            lam, scores = choose_steadiness_weight(
                ev.evidence_mean, ev.steadiness, ev.n_updates, ev.target, TrustConfig().prior_weight, fold_of=folds
            )
            by = "by position" if folds is None else "by participant"
            print(f"steadiness weight lambda, 2-fold cross-validated ({by}) calibrated p_j against {args.target}:")
            for sc in scores:
                mark = "  <- chosen" if sc.value == lam else ""
                print(f"  lambda {sc.value:g}: Spearman rho {sc.rho:.3f}, mean |p_j - target| {sc.mae:.3f}{mark}")
        else:
            lam = float(choice)
        print(f"lambda = {lam:g}")
        raw = evidence_of_trials(ev.evidence_mean, ev.steadiness, ev.n_updates, lam)
        target, n_trials, n_idle = ev.target, ev.n_trials, ev.n_idle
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
    if n_idle:
        print(
            f"left out {n_idle} finished trials with no interaction update (n = 0: their evidence is the prior 0.5, "
            "a point the estimator never maps)"
        )
    print(
        f"{source.label}: fitted on {m.n} of {n_trials} finished trials, {len(cal.knots_raw)} knots, "
        f"lambda {m.steadiness_weight:g}; RMSE {m.rmse:.3f} (uncalibrated {m.rmse_identity:.3f}), MAE {m.mae:.3f}"
    )
    print(f"wrote {args.out}")
    return 0
