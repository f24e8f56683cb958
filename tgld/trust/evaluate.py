"""Does the estimator measure trust? Spearman rho between end-of-interaction p_j and the synthetic drivers' latent tau.

Seed ranges are disjoint (``tgld.trust.data``): the predictor trains on
trials 0-599 and validates on 600-749; the intention thresholds are fitted
on the calibration range and rho is reported on the evaluation range, so
no figure is measured on trials that chose a parameter.

Two paths share the estimator's pure core:

- ``evaluate_online`` runs real trials with the estimator in the loop, as
  ``tgld simulate`` would (the reported figure);
- ``replay`` feeds a recorded track through the estimator offline with the
  predictions computed in one batch; it is what makes the threshold grid
  of ``calibrate`` cheap. The SV controller used here (gap acceptance)
  ignores p_j, so a replay sees the same kind of trials as the loop.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import spearmanr

from tgld.drivers import make_driver
from tgld.population import Population
from tgld.scenario import Scenario
from tgld.study import run_trial
from tgld.trust.data import TrialTrack, stack_windows, synthetic_driver_draw
from tgld.trust.estimator import (
    INITIAL_TRUST,
    OnlineTrustEstimator,
    TrustConfig,
    TrustState,
    evidence_of_trials,
    push_history,
    step_with_prediction,
    weigh_with_prior,
)
from tgld.trust.intention import IntentionThresholds

if TYPE_CHECKING:
    from tgld.style import StyleClassifier
    from tgld.trust.predictor import Predictor

CALIBRATION_TRIALS = range(10_000, 10_200)
"""Synthetic trials on which the intention thresholds are chosen."""
EVALUATION_TRIALS = range(20_000, 20_200)
"""Synthetic trials on which rho is reported."""
EVAL_GAMMAS = (0.3, 0.5, 0.7)
"""Styles of the calibration and evaluation drivers (the paper's three)."""
THRESHOLD_GRID_X_M = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
"""Candidate delta_x = eps_x [m], nominal (at W = W0; the estimator scales them by sqrt(W / W0)).
Extended to 5 and 6 m with the noise scaling: a typical driver's sqrt(W / W0) is about 0.6, so
6 m nominal is about 3.6 m applied."""
THRESHOLD_GRID_V_MPS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
"""Candidate delta_v = eps_v [m/s], nominal. Extended to 2.5 and 3 m/s (and delta_x = 3 m) when the
best point of the first grid lay on its edge (2 m/s) after the drivers changed; 4 m/s added with
the noise scaling, as for delta_x; 5, 6 and 8 m/s (and 8, 10 m) after the issue-11 drivers, when the
best point lay on the edge again (docs/trust.md); 10 m/s in round 5, when the best, (8, 8), lay on
the edge: beyond 8 m/s delta_v no longer binds (10, 12, 16 and 24 m/s all score 0.716 at 8 m)."""
STEADINESS_WEIGHT_GRID = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0)
"""Candidate lambda (``TrustConfig.steadiness_weight``: the weight of the steadiness u = W0 / (W0 + W) beside
eq. (15)'s mean m in the evidence), scored by cross-validation at each threshold pair (round 6, docs/trust.md).
Like n0 it does not change the replay (m, u and n are the same for every lambda), so each costs one fit."""
PRIOR_WEIGHT_GRID = (0.0, 5.0, 10.0, 20.0, 40.0)
"""Candidate n0 (the prior's weight in updates) scored by cross-validation beside each threshold pair
(round 5, docs/trust.md). n0 does not change the replay (m and n are the same for every n0), only how
the calibrated evidence is weighed with the prior at the trial's end, so each costs one fit."""


@dataclass(frozen=True, slots=True)
class TrustEvaluation:
    """End-of-interaction trust estimates of a set of synthetic trials."""

    tau: np.ndarray
    """Latent trust of each trial [-]."""
    gamma: np.ndarray
    """Style of each trial [-]."""
    p_j: np.ndarray
    """p_j at merge completion (or at the end) [-], calibrated when the estimator has a calibration."""
    p_j_raw: np.ndarray | None = None
    """The evidence e behind ``p_j``, before calibration [-] (None: the same as ``p_j``)."""

    @property
    def raw(self) -> np.ndarray:
        """The evidence e of each trial, before calibration (``p_j`` when no separate raw values were kept) [-]."""
        return self.p_j if self.p_j_raw is None else self.p_j_raw

    @property
    def spearman_rho(self) -> float:
        """Spearman rank correlation of p_j with tau."""
        return float(spearmanr(self.p_j, self.tau)[0])

    @property
    def spearman_rho_raw(self) -> float:
        """Spearman rank correlation of the raw p_j with tau."""
        return float(spearmanr(self.raw, self.tau)[0])

    @property
    def mean_abs_error(self) -> float:
        """Mean |p_j - tau| at the trial's end: p_j's scale, not only its rank [-]."""
        return float(np.mean(np.abs(self.p_j - self.tau)))

    @property
    def mean_abs_error_raw(self) -> float:
        """Mean |raw p_j - tau| at the trial's end [-]."""
        return float(np.mean(np.abs(self.raw - self.tau)))

    def rho_by_gamma(self) -> dict[float, float]:
        """Spearman rho within each style."""
        out = {}
        for g in np.unique(self.gamma):
            m = self.gamma == g
            out[float(g)] = float(spearmanr(self.p_j[m], self.tau[m])[0]) if m.sum() > 2 else float("nan")
        return out


def online_windows(features: np.ndarray, history: int) -> np.ndarray:
    """The history windows the online estimator builds at each update of a track, shape (n, history, F)."""
    hist = None
    out = np.empty((len(features), history, features.shape[1]), np.float32)
    for i, f in enumerate(features):
        hist = push_history(hist, f, history)
        out[i] = hist
    return out


def replay(
    cfg: TrustConfig,
    gamma: float,
    features: np.ndarray,
    a_star: np.ndarray,
    windows: np.ndarray,
    step_s: float,
    rng: np.random.Generator,
) -> TrustState:
    """Run the estimator's core over a recorded track with precomputed predictions; the final state."""
    state = TrustState(alpha=cfg.noise.alpha, beta=cfg.noise.beta)
    for i in range(len(features)):
        state = step_with_prediction(cfg, gamma, state, features[i], windows[i], a_star[i], step_s, rng)
    return state


@dataclass(frozen=True, slots=True)
class GridPoint:
    """One threshold pair of the grid, scored on the calibration tracks."""

    delta_x_m: float
    """delta_x = eps_x, nominal [m]."""
    delta_v_mps: float
    """delta_v = eps_v, nominal [m/s]."""
    rho: float
    """Spearman rho of the calibrated end-of-trial p_j with tau, 2-fold cross-validated (the rule since round 4)."""
    mae: float
    """Mean |p_j - tau| of the same cross-validated p_j [-]."""
    rho_running_mean: float
    """Spearman rho of the uncalibrated running mean (rounds 1-3's criterion), for comparison."""
    by_prior_weight: tuple[CrossValidatedScore, ...] = ()
    """The same cross-validated figures for each n0 of ``PRIOR_WEIGHT_GRID`` at ``steadiness_weight``."""
    steadiness_weight: float = 0.0
    """lambda of the evidence that ``rho``/``mae`` score: the best of ``STEADINESS_WEIGHT_GRID`` at this pair."""
    by_steadiness_weight: tuple[CrossValidatedScore, ...] = ()
    """The cross-validated figures for each lambda of ``STEADINESS_WEIGHT_GRID`` (at the config's n0)."""


@dataclass(frozen=True, slots=True)
class CrossValidatedScore:
    """Cross-validated figures of the calibrated end-of-trial p_j at one value of a parameter (n0 or lambda)."""

    value: float
    """The parameter's value (n0 in updates, or lambda)."""
    rho: float
    """Spearman rho with tau, 2-fold cross-validated."""
    mae: float
    """Mean |p_j - tau|, 2-fold cross-validated [-]."""


def cross_validated_calibration(
    evidence: np.ndarray,
    n_interaction: np.ndarray,
    tau: np.ndarray,
    prior_weight: float,
    folds: int = 2,
    fold_of: np.ndarray | None = None,
) -> tuple[float, float]:
    """(rho, mean |p_j - tau|) of the calibrated p_j when each fold's calibration is fitted on the other folds.

    The calibration is the shipped procedure (isotonic fit of tau on the end-of-trial evidence e,
    ``fit_trust_calibration``), and p_j weighs it with the prior as the estimator does
    (``calibrated_trust``). Folds are by position (i % folds) unless ``fold_of`` gives each trial's fold in
    0..folds-1 (``participant_folds``: a live study's trials of one participant are not independent, so they
    must not sit on both sides), so the result is deterministic. Cross-validated because a grid point scored
    on a calibration fitted to the same trials would be scored in sample.
    """
    from tgld.trust.calibration import fit_trust_calibration

    m = np.asarray(evidence, dtype=float)
    n = np.asarray(n_interaction, dtype=float)
    t = np.asarray(tau, dtype=float)
    if fold_of is None:
        fold = np.arange(m.size) % folds
    else:
        fold = np.asarray(fold_of)
        if fold.shape != m.shape:
            raise ValueError(f"fold_of: {fold.size} folds for {m.size} trials")
        empty = [k for k in range(folds) if not np.any(fold == k)]
        if empty or not np.all((fold >= 0) & (fold < folds)):
            raise ValueError(
                f"fold_of: every trial needs a fold in 0..{folds - 1} and every fold a trial (empty: {empty})"
            )
    p = np.empty(m.size)
    for k in range(folds):
        train, test = fold != k, fold == k
        cal = fit_trust_calibration(m[train], t[train], source="cross-validation", fitted_at="", n_min=2)
        p[test] = weigh_with_prior(cal.apply_array(m[test]), n[test], prior_weight)
    rho = float(spearmanr(p, t)[0]) if np.ptp(p) > 0.0 else float("nan")  # a constant p_j has no rank
    return rho, float(np.mean(np.abs(p - t)))


def participant_folds(participants: Sequence[str], folds: int = 2) -> np.ndarray:
    """Fold (0..folds-1) of each trial such that all trials of a participant share one: participants take the
    folds in turn, in the order they first appear (deterministic). ValueError for fewer participants than folds.
    """
    order: dict[str, int] = {}
    for p in participants:
        order.setdefault(p, len(order))
    if len(order) < folds:
        raise ValueError(f"{folds} folds by participant need at least {folds} participants, got {len(order)}")
    return np.array([order[p] % folds for p in participants], dtype=int)


def choose_steadiness_weight(
    evidence_mean: np.ndarray,
    steadiness_u: np.ndarray,
    n_interaction: np.ndarray,
    target: np.ndarray,
    prior_weight: float,
    grid: tuple[float, ...] = STEADINESS_WEIGHT_GRID,
    fold_of: np.ndarray | None = None,
) -> tuple[float, tuple[CrossValidatedScore, ...]]:
    """lambda of ``grid`` whose evidence e = (m + lambda u) / (1 + lambda), calibrated and weighed with the prior
    (``cross_validated_calibration`` with 2 folds: ``fold_of``, e.g. ``participant_folds``, or by position
    i % 2 when None), ranks ``target`` best (Spearman rho), and the
    score of every grid value. Ties go to the first, the smallest lambda of the ascending grid; a lambda whose
    p_j is constant (no rank) scores NaN and is chosen only when all do.

    ``tgld calibrate-trust --steadiness-weight auto``: a study's trials' end-of-interaction parts m, u and n
    (``final_trust_evidence_mean``, ``final_trust_steadiness``, ``final_trust_updates``) against its trust scores.
    """
    m = np.asarray(evidence_mean, dtype=float)
    u = np.asarray(steadiness_u, dtype=float)
    n = np.asarray(n_interaction, dtype=float)
    t = np.asarray(target, dtype=float)
    scores = tuple(
        CrossValidatedScore(
            lam, *cross_validated_calibration(evidence_of_trials(m, u, n, lam), n, t, prior_weight, fold_of=fold_of)
        )
        for lam in grid
    )
    best = max(scores, key=lambda r: r.rho if np.isfinite(r.rho) else -np.inf)
    return best.value, scores


def calibrate(
    predictor: Predictor,
    tracks: list[TrialTrack],
    base: TrustConfig | None = None,
    seed: int = 0,
    progress: Callable[[list[tuple[float, float]]], Iterable[tuple[float, float]]] | None = None,
) -> tuple[TrustConfig, list[GridPoint]]:
    """Choose the symmetric thresholds (delta = eps) and the steadiness weight lambda maximising the
    cross-validated rho of the calibrated p_j.

    Rounds 1-3 maximised rho of the uncalibrated running mean; since round 4 the controller gets the
    calibrated p_j (``calibrated_trust``), so that is what is scored (``cross_validated_calibration``).
    Since round 6 each threshold pair is scored at every lambda of ``STEADINESS_WEIGHT_GRID`` (the replay does
    not depend on lambda) and keeps its best; the n0 figures are at that lambda.
    """
    base = base or TrustConfig()
    pre = []
    for tr in tracks:
        w = online_windows(tr.features, predictor.history)
        pre.append((tr, w, predictor.predict_batch(w)))
    taus = np.array([tr.trust for tr in tracks])
    grid = [(x, v) for x in THRESHOLD_GRID_X_M for v in THRESHOLD_GRID_V_MPS]
    results = []
    for x_m, v_mps in progress(grid) if progress else grid:
        cfg = replace(base, thresholds=IntentionThresholds(x_m, v_mps, x_m, v_mps))
        rng = np.random.default_rng(seed)
        states = [replay(cfg, tr.gamma, tr.features, a, w, predictor.step_s, rng) for tr, w, a in pre]
        m = np.array([s.evidence_mean for s in states])
        u = np.array([s.steadiness_u for s in states])
        n = np.array([s.n_interaction for s in states])

        best_value, by_lam = choose_steadiness_weight(m, u, n, taus, cfg.prior_weight)
        best_lam = next(s for s in by_lam if s.value == best_value)
        e = evidence_of_trials(m, u, n, best_lam.value)
        # One cross-validation per n0; the config's own n0 is scored once (above) even when it is in the grid.
        scores = {n0: cross_validated_calibration(e, n, taus, n0) for n0 in PRIOR_WEIGHT_GRID if n0 != cfg.prior_weight}
        scores[cfg.prior_weight] = (best_lam.rho, best_lam.mae)
        by_n0 = tuple(CrossValidatedScore(n0, *scores[n0]) for n0 in PRIOR_WEIGHT_GRID)
        rho_r = float(spearmanr(np.array([s.p_j for s in states]), taus)[0])
        results.append(GridPoint(x_m, v_mps, best_lam.rho, best_lam.mae, rho_r, by_n0, best_lam.value, by_lam))
    best = max(results, key=lambda r: r.rho if np.isfinite(r.rho) else -np.inf)
    thresholds = IntentionThresholds(best.delta_x_m, best.delta_v_mps, best.delta_x_m, best.delta_v_mps)
    return replace(base, thresholds=thresholds, steadiness_weight=best.steadiness_weight), results


def evaluate_online(
    scenario: Scenario,
    estimator: OnlineTrustEstimator,
    indices: range = EVALUATION_TRIALS,
    *,
    controller: str = "gap_acceptance",
    gammas: tuple[float, ...] = EVAL_GAMMAS,
    style: str = "true",
    progress: Callable[[range], Iterable[int]] | None = None,
    population: Population | None = None,
) -> TrustEvaluation:
    """Run synthetic trials with the estimator in the loop (drivers from ``population``, default if None).

    ``style`` is what the estimator is told about gamma: ``"true"`` (the
    driver's), ``"classified"`` (the shipped style classifier's reading of a
    separate practice trial of the same driver, as in the live protocol) or
    ``"none"`` (0.5 for everyone: the ablation without style).
    """
    if style not in ("true", "classified", "none"):
        raise ValueError(f"style: unknown {style!r}")
    clf = None
    if style == "classified":
        from tgld.style import load_style_classifier

        clf = load_style_classifier()
    taus, gams, ps, raws = [], [], [], []
    seq_iter = progress(indices) if progress else indices
    for i in seq_iter:
        seq, gamma, tau = synthetic_driver_draw(i, gammas)
        if style == "true":
            g_est = gamma
        elif style == "none":
            g_est = INITIAL_TRUST
        else:
            assert clf is not None  # loaded above for style == "classified"
            g_est = practice_trial_gamma(scenario, clf, gamma, tau, i, controller)
        est = estimator.with_gamma(g_est)
        drv = make_driver(gamma, tau, population)
        res = run_trial(scenario, controller, drv, seq, trust_model=est, sample_every=10_000)
        taus.append(tau)
        gams.append(gamma)
        ps.append(res.final_p_j)
        raws.append(res.final_p_j_raw)
    return TrustEvaluation(np.array(taus), np.array(gams), np.array(ps), np.array(raws))


def practice_trial_gamma(
    scenario: Scenario, clf: StyleClassifier, gamma: float, tau: float, index: int, controller: str
) -> float:
    """gamma the style classifier reads from a practice trial of driver (gamma, tau) with its own seed."""
    from tgld.style import track_style_features
    from tgld.trust.data import DATA_TAG
    from tgld.trust.features import rows_to_tracks

    seq = np.random.SeedSequence([DATA_TAG, index, 1])  # a different start and different noise
    stride = scenario.rates.ticks_per_trust_update
    res = run_trial(scenario, controller, make_driver(gamma, tau), seq, sample_every=stride)
    _, feats = rows_to_tracks(res.samples, 1.0 / scenario.rates.trust_hz)[""]
    return float(clf.predict_gamma(track_style_features(feats))[0])


@dataclass(frozen=True, slots=True)
class PredictorErrors:
    """RMSE of the predictor and of the constant-acceleration baseline on held-out windows [m/s^2]."""

    one_step_rmse_mps2: float
    one_step_baseline_rmse_mps2: float
    horizon_rmse_mps2: float
    horizon_baseline_rmse_mps2: float
    n_windows: int


def predictor_errors(predictor: Predictor, tracks: list[TrialTrack]) -> PredictorErrors:
    """One-step and whole-horizon RMSE against the constant-acceleration baseline."""
    x, y = stack_windows(tracks, predictor.history, predictor.horizon)
    pred = predictor.predict_batch(x).astype(np.float64)
    base = np.repeat(x[:, -1, 1][:, None], predictor.horizon, axis=1).astype(np.float64)

    def rmse(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.sqrt(np.mean((a - b) ** 2)))

    return PredictorErrors(
        rmse(pred[:, 0], y[:, 0]), rmse(base[:, 0], y[:, 0]), rmse(pred, y), rmse(base, y), int(len(x))
    )


def trust_validity_report(
    scenario: Scenario,
    estimator: OnlineTrustEstimator,
    n_trials: int = 200,
    *,
    style: str = "true",
    progress: Callable[[range], Iterable[int]] | None = None,
) -> dict[str, float | int | str]:
    """The figures ``tgld analyze`` can print: rho(p_j at merge, tau) on the evaluation range, overall and by style."""
    idx = range(EVALUATION_TRIALS.start, EVALUATION_TRIALS.start + n_trials)
    ev = evaluate_online(scenario, estimator, idx, style=style, progress=progress)
    out: dict[str, float | int | str] = {
        "trials": f"{idx.start}-{idx.stop - 1}",
        "n_trials": n_trials,
        "style_source": style,
        "spearman_rho": ev.spearman_rho,
        "p_j_mean": float(ev.p_j.mean()),
    }
    for g, r in ev.rho_by_gamma().items():
        out[f"spearman_rho_gamma_{g}"] = r
    return out
