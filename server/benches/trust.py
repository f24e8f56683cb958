"""``tgld bench trust``: latency of one trust update, whether p_j tracks latent trust, predictor and style accuracy.

Over 400 lines on purpose: it is one benchmark, the trust stack's, and its four measurements share the
estimator, the seed ranges and the result record; each is a function of its own below.

Figures, all on held-out synthetic seed ranges (``tgld.trust.evaluate``):

- p50 / p99 of one ``OnlineTrustEstimator.update`` (Z = 100, H = 2 s) on
  one torch thread, over real worlds of a trial during the interaction,
  with the split into features + LSTM and Monte Carlo;
- Spearman rho between end-of-interaction p_j and the drivers' latent tau,
  and the mean |p_j - tau| (p_j's scale), on the raw evidence e and on
  the calibrated one, with the style known to the estimator and, as an
  ablation, without;
- with ``--fit-calibration OUT``: first fits the isotonic calibration of the
  raw value (the evidence e = (m + lambda u) / (1 + lambda), m the mean of eq. 15) onto tau on the calibration trials
  (10000-10199, ``--fit-trials``), with the chosen ``--controller`` in the loop
  fed the uncalibrated p_j (``--fit-loop raw``) or the ``--calibration`` one,
  writes it to OUT with its metadata (trials, scenario SHA-256, estimator
  settings, date), and evaluates with it;
- ``--scenario`` runs every part on another scenario file, ``--eval-start``
  moves the evaluation trials (held-out ranges of a new round), ``--thresholds``
  overrides the nominal intention thresholds;
- one-step and whole-horizon RMSE of the predictor against the
  constant-acceleration baseline;
- the style classifier's confusion matrix.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tgld.trust.predictor import Predictor

import argparse
import datetime as dt
import hashlib
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from server.benches import Figure, at_least, at_most

HELP = "Trust estimator: p50/p99 of one update, Spearman rho of p_j vs latent trust, predictor RMSE, style confusion."

TARGET_UPDATE_P99_MS = 5.0
"""Budget of one trust update at p99 [ms]."""
TARGET_RHO = 0.6
"""Spearman rho of end-of-interaction p_j against the drivers' latent trust, at least."""
TARGET_MAE = 0.15
"""Mean |p_j - tau| at the trial's end, at most."""

Progress = Callable[[range], Iterable[int]] | None


@dataclass(frozen=True, slots=True)
class TrustLatency:
    """One ``OnlineTrustEstimator.update`` on one torch thread [ms]."""

    z_samples: int
    horizon_s: float
    p50_ms: float
    p99_ms: float
    max_ms: float
    features_lstm_p50_ms: float


@dataclass(frozen=True, slots=True)
class TrustScale:
    """p_j against the latent trust of synthetic drivers, with the estimator in the loop."""

    controller: str
    population: str
    calibration: str
    trials: range
    rho: float
    rho_raw: float
    rho_by_gamma: dict[float, float]
    mae: float
    mae_raw: float
    p_j_min: float
    p_j_max: float
    p_j_mean: float
    rho_classified_style: float | None
    rho_without_style: float | None


@dataclass(frozen=True, slots=True)
class PredictorFit:
    """The LSTM predictor's RMSE against the constant-acceleration baseline [m/s^2]."""

    n_windows: int
    trials: int
    one_step_rmse: float
    one_step_baseline_rmse: float
    horizon_rmse: float
    horizon_baseline_rmse: float


@dataclass(frozen=True, slots=True)
class StyleFit:
    """The style classifier on held-out trials."""

    trials: range
    confusion: str
    """The confusion matrix as text (``tgld.style.format_confusion``)."""
    accuracy: float


@dataclass(frozen=True, slots=True)
class TrustResult:
    """The figures of one ``tgld bench trust`` run (None: that part was skipped)."""

    latency: TrustLatency
    scale: TrustScale | None
    predictor: PredictorFit | None
    style: StyleFit | None

    def figures(self) -> tuple[Figure, ...]:
        lat = self.latency
        out = [
            at_most(
                f"trust update p99 (Z = {lat.z_samples}, H = {lat.horizon_s:.1f} s, 1 thread)",
                lat.p99_ms,
                "ms",
                TARGET_UPDATE_P99_MS,
                f"p50 {lat.p50_ms:.3f} ms; features + LSTM alone p50 {lat.features_lstm_p50_ms:.3f} ms",
            )
        ]
        if (sc := self.scale) is not None:
            where = f"{sc.controller} SV, population {sc.population}, trials {sc.trials.start}-{sc.trials.stop - 1}"
            out.append(at_least("Spearman rho(p_j at merge, latent tau), calibrated", sc.rho, "", TARGET_RHO, where))
            out.append(at_least("Spearman rho, raw evidence e", sc.rho_raw, "", TARGET_RHO))
            out.append(at_most("mean |p_j - tau| at the trial's end, calibrated", sc.mae, "", TARGET_MAE))
            if sc.rho_classified_style is not None:
                out.append(Figure("rho, style classified from a practice trial", sc.rho_classified_style, ""))
            if sc.rho_without_style is not None:
                out.append(Figure("rho, ablation: style unknown (gamma 0.5)", sc.rho_without_style, ""))
        if (pf := self.predictor) is not None:
            note = f"{pf.n_windows} held-out windows of {pf.trials} trials"
            ratio = pf.horizon_rmse / pf.horizon_baseline_rmse if pf.horizon_baseline_rmse else math.nan
            out.append(Figure("predictor RMSE, whole 2 s horizon (LSTM)", pf.horizon_rmse, "m/s^2", note=note))
            out.append(at_most("predictor RMSE ratio LSTM / constant acceleration, 2 s", ratio, "x", 1.0))
            out.append(Figure("predictor RMSE, one step 0.1 s (LSTM)", pf.one_step_rmse, "m/s^2"))
        if (st := self.style) is not None:
            n = len(st.trials)
            out.append(Figure("style classifier accuracy", st.accuracy, "", note=f"{n} held-out trials"))
        return tuple(out)


def _learned(predictor: object) -> Predictor:
    """The estimator's predictor as the learned LSTM the offline evaluation needs (the shipped one is)."""
    from tgld.trust.predictor import Predictor

    if not isinstance(predictor, Predictor):
        raise TypeError(f"the offline evaluation needs the learned predictor, not {type(predictor).__name__}")
    return predictor


def register(parser: argparse.ArgumentParser) -> None:
    """Options of the benchmark."""
    parser.add_argument("--updates", type=int, default=2000, help="timed updates (default 2000)")
    parser.add_argument("--z", type=int, default=100, help="Monte Carlo samples Z (default 100)")
    parser.add_argument(
        "--controller",
        default="gap_acceptance",
        help="SV controller of the evaluation trials (default gap_acceptance, as in calibration; tgld closes the loop)",
    )
    parser.add_argument(
        "--population", default=None, help="synthetic drivers of the rho trials (default: the default population)"
    )
    parser.add_argument("--rho-trials", type=int, default=200, help="evaluation trials for rho (default 200, 0 skips)")
    parser.add_argument(
        "--rmse-trials", type=int, default=100, help="held-out trials for the RMSE (default 100, 0 skips)"
    )
    parser.add_argument(
        "--style-trials",
        type=int,
        default=300,
        help="held-out trials for the style confusion matrix (default 300, 0 skips)",
    )
    parser.add_argument(
        "--no-ablation", action="store_true", help="skip rho with the classified style and without style"
    )
    parser.add_argument(
        "--calibrate", action="store_true", help="also re-run the threshold grid on the calibration range"
    )
    parser.add_argument(
        "--calibration",
        default="shipped",
        help="trust calibration applied in the loop: shipped (data/models/trust_calibration.json if present), "
        "none (raw eq. 15), or a JSON path (default shipped)",
    )
    parser.add_argument(
        "--fit-calibration",
        type=Path,
        default=None,
        metavar="OUT",
        help="fit the isotonic calibration of raw p_j onto latent trust on the calibration trials first, "
        "with --controller in the loop fed the raw p_j; write it to OUT and evaluate with it",
    )
    parser.add_argument(
        "--fit-trials", type=int, default=200, help="calibration trials of the fit, from 10000 (default 200)"
    )
    parser.add_argument(
        "--fit-loop",
        choices=("raw", "calibration"),
        default="raw",
        help="what the controller is fed in the fit's trials: the uncalibrated p_j (raw, default) or p_j with "
        "the --calibration map (one step of the fixed point: the fit's trials driven as the evaluation's)",
    )
    parser.add_argument(
        "--scenario",
        type=Path,
        default=None,
        help="scenario file of every trial (default data/scenarios/onramp_merge.toml)",
    )
    parser.add_argument(
        "--eval-start",
        type=int,
        default=None,
        help="first evaluation trial (default 20000; a new round's held-out range, e.g. 50000)",
    )
    parser.add_argument(
        "--thresholds",
        default=None,
        metavar="DX,DV",
        help="nominal intention thresholds delta = eps as 'x_m,v_mps' (default: the shipped ones)",
    )
    parser.add_argument(
        "--steadiness-weight",
        type=float,
        default=None,
        metavar="LAMBDA",
        help="weight of the HV's steadiness W0 / (W0 + W) beside eq. (15) in the evidence (default: the loaded "
        "calibration's, else the shipped one)",
    )


def _interaction_worlds(scenario, n_worlds: int):
    """Worlds at trust-update ticks of one synthetic trial, while the SV's blinker is on."""
    from tgld.drivers import DriverState, driver_step, make_driver
    from tgld.episode import EpisodeConfig, advance, start_episode
    from tgld.sim import World
    from tgld.vehicle import BLINKER_LEFT, ROLE_SV

    cfg = EpisodeConfig.from_scenario(scenario, "gap_acceptance", hv_gamma=0.5)
    rng = np.random.default_rng(0)
    ep = start_episode(cfg, rng)
    drv, ds = make_driver(0.5, 0.5), DriverState()
    worlds: list[World] = []
    stride = scenario.rates.ticks_per_trust_update
    while not ep.ended and len(worlds) < n_worlds:
        cmd, ds = driver_step(drv, ds, ep.world, cfg.dt_s, rng)
        ep, _ = advance(ep, cfg, cmd, rng)
        w = ep.world
        sv = next(v for v in w.vehicles if v.role == ROLE_SV)
        if w.tick % stride == 0 and sv.blinker == BLINKER_LEFT:
            worlds.append(w)
    return worlds


def measure_latency(scenario, est, n_updates: int) -> TrustLatency:
    """p50/p99 of one update over real worlds of a trial during the interaction, and the features + LSTM split."""
    from tgld.trust.features import world_features

    worlds = _interaction_worlds(scenario, 200)
    rng = np.random.default_rng(1)
    state = est.init_state()
    for w in worlds[:30]:  # warm up torch and fill the window
        _, state = est.update(state, w, rng)
    times = np.empty(n_updates)
    for i in range(n_updates):
        w = worlds[i % len(worlds)]
        t0 = time.perf_counter_ns()
        _, state = est.update(state, w, rng)
        times[i] = time.perf_counter_ns() - t0
    # The split: features + LSTM alone.
    pred = np.empty(min(n_updates, 500))
    hist = state.history
    for i in range(len(pred)):
        t0 = time.perf_counter_ns()
        world_features(worlds[i % len(worlds)])
        est.predictor.predict(hist)
        pred[i] = time.perf_counter_ns() - t0
    ms = 1e-6
    return TrustLatency(
        z_samples=est.config.z_samples,
        horizon_s=est.config.horizon_steps * est.predictor.step_s,
        p50_ms=float(np.percentile(times, 50) * ms),
        p99_ms=float(np.percentile(times, 99) * ms),
        max_ms=float(times.max() * ms),
        features_lstm_p50_ms=float(np.percentile(pred, 50) * ms),
    )


def measure_scale(
    scenario,
    est,
    trials: int,
    *,
    controller: str,
    population: str | None,
    ablation: bool,
    progress: Callable[[str], Progress] = lambda _desc: None,
    start: int | None = None,
) -> TrustScale:
    """rho and |p_j - tau| on the evaluation trials (from ``start``, default 20000); with ``ablation``, also
    classified style and no style."""
    from tgld.population import load_population
    from tgld.trust.evaluate import EVALUATION_TRIALS, evaluate_online

    first = EVALUATION_TRIALS.start if start is None else start
    idx = range(first, first + trials)
    pop = load_population(population)
    ev = evaluate_online(
        scenario, est, idx, controller=controller, progress=progress("evaluation trials"), population=pop
    )
    classified = without = None
    if ablation:
        classified = evaluate_online(
            scenario, est, idx, style="classified", progress=progress("classified-style trials")
        ).spearman_rho
        without = evaluate_online(
            scenario, est, idx, controller=controller, style="none", progress=progress("ablation trials")
        ).spearman_rho
    return TrustScale(
        controller=controller,
        population=pop.name,
        calibration="none (raw)" if est.calibration is None else f"{len(est.calibration.knots_raw)} knots",
        trials=idx,
        rho=float(ev.spearman_rho),
        rho_raw=float(ev.spearman_rho_raw),
        rho_by_gamma={float(g): float(r) for g, r in ev.rho_by_gamma().items()},
        mae=float(ev.mean_abs_error),
        mae_raw=float(ev.mean_abs_error_raw),
        p_j_min=float(ev.p_j.min()),
        p_j_max=float(ev.p_j.max()),
        p_j_mean=float(ev.p_j.mean()),
        rho_classified_style=None if classified is None else float(classified),
        rho_without_style=None if without is None else float(without),
    )


def measure_predictor(scenario, est, trials: int) -> PredictorFit:
    """One-step and whole-horizon RMSE of the LSTM on held-out trials, beside constant acceleration."""
    from tgld.trust.data import synthetic_tracks
    from tgld.trust.evaluate import EVAL_GAMMAS, EVALUATION_TRIALS, predictor_errors

    idx = range(EVALUATION_TRIALS.start, EVALUATION_TRIALS.start + trials)
    tracks = list(synthetic_tracks(scenario, idx, gammas=EVAL_GAMMAS))
    e = predictor_errors(_learned(est.predictor), tracks)
    return PredictorFit(
        n_windows=e.n_windows,
        trials=len(tracks),
        one_step_rmse=e.one_step_rmse_mps2,
        one_step_baseline_rmse=e.one_step_baseline_rmse_mps2,
        horizon_rmse=e.horizon_rmse_mps2,
        horizon_baseline_rmse=e.horizon_baseline_rmse_mps2,
    )


def measure_style(scenario, trials: int) -> StyleFit:
    """The shipped style classifier's confusion matrix on held-out trials."""
    from tgld.style import (
        STYLE_TEST_TRIALS,
        confusion_matrix,
        format_confusion,
        load_style_classifier,
        synthetic_style_data,
    )

    clf = load_style_classifier()
    idx = range(STYLE_TEST_TRIALS.start, STYLE_TEST_TRIALS.start + trials)
    x, g = synthetic_style_data(scenario, idx)
    cm = confusion_matrix(g, clf.predict_gamma(x))
    return StyleFit(trials=idx, confusion=format_confusion(cm), accuracy=float(np.trace(cm) / max(1, cm.sum())))


def measure(
    *,
    updates: int = 2000,
    rho_trials: int = 200,
    rmse_trials: int = 100,
    style_trials: int = 300,
    controller: str = "gap_acceptance",
    ablation: bool = True,
) -> TrustResult:
    """The benchmark with the shipped estimator and calibration, Z = 100 (what ``tgld bench`` reports)."""
    import torch

    from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario
    from tgld.trust import default_calibration, load_default_estimator

    torch.set_num_threads(1)
    sc = load_scenario(DEFAULT_SCENARIO_PATH)
    cal = default_calibration()
    est = load_default_estimator(0.5, calibration=cal if cal is not None else False)
    return TrustResult(
        latency=measure_latency(sc, est, updates),
        scale=measure_scale(sc, est, rho_trials, controller=controller, population=None, ablation=ablation)
        if rho_trials > 0
        else None,
        predictor=measure_predictor(sc, est, rmse_trials) if rmse_trials > 0 else None,
        style=measure_style(sc, style_trials) if style_trials > 0 else None,
    )


def _thresholds(text: str | None, base):
    """``--thresholds 'x_m,v_mps'`` as symmetric ``IntentionThresholds`` (``base`` when not given)."""
    from tgld.errors import ParameterError
    from tgld.trust import IntentionThresholds

    if text is None:
        return base
    try:
        x_m, v_mps = (float(v) for v in text.split(","))
    except ValueError:
        raise ParameterError(f"--thresholds: expected 'x_m,v_mps', e.g. '8,6', got {text!r}") from None
    return IntentionThresholds(x_m, v_mps, x_m, v_mps)


def estimator_settings(cfg) -> str:
    """The estimator settings a calibration's raw values depend on, for its metadata."""
    t = cfg.thresholds
    return (
        f"nominal thresholds delta_x = eps_x {t.delta_x_m:g} m, delta_v = eps_v {t.delta_v_mps:g} m/s "
        f"(x sqrt(W / W0): {cfg.noise_scaled_thresholds}), n0 {cfg.prior_weight:g}, steadiness weight lambda "
        f"{cfg.steadiness_weight:g}, response window "
        f"{cfg.response_window_s} s, W residual {cfg.noise_residual}, Z {cfg.z_samples}"
    )


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print its figures."""
    import torch

    from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario
    from tgld.trust import TrustConfig, load_default_estimator
    from tgld.trust.evaluate import EVAL_GAMMAS, evaluate_online

    torch.set_num_threads(1)
    scenario_path = DEFAULT_SCENARIO_PATH if args.scenario is None else Path(args.scenario)
    sc = load_scenario(scenario_path)
    scenario_sha = hashlib.sha256(Path(scenario_path).read_bytes()).hexdigest()
    print(f"scenario {scenario_path} (sha256 {scenario_sha[:12]})")
    from tgld.trust import default_calibration
    from tgld.trust.calibration import fit_trust_calibration, load_calibration, save_calibration
    from tgld.trust.evaluate import CALIBRATION_TRIALS

    if args.calibration == "shipped":
        cal = default_calibration()
    elif args.calibration == "none":
        cal = None
    else:
        cal = load_calibration(Path(args.calibration))
    base = TrustConfig()
    # lambda: as given, else the loaded calibration's (a refitted file may carry another), else the shipped one.
    if args.steadiness_weight is not None:
        lam = args.steadiness_weight
    elif cal is not None and cal.meta.steadiness_weight is not None:
        lam = cal.meta.steadiness_weight
    else:
        lam = base.steadiness_weight
    cfg = TrustConfig(
        z_samples=args.z,
        horizon_steps=base.horizon_steps,
        thresholds=_thresholds(args.thresholds, base.thresholds),
        noise=base.noise,
        prior_weight=base.prior_weight,
        steadiness_weight=lam,
    )
    est = load_default_estimator(0.5, config=cfg, calibration=cal if cal is not None else False)
    if args.fit_calibration is not None:
        from tqdm import tqdm

        fit_idx = range(CALIBRATION_TRIALS.start, CALIBRATION_TRIALS.start + args.fit_trials)
        if fit_idx.stop > CALIBRATION_TRIALS.stop:
            print(f"tgld bench trust: error: --fit-trials must be <= {len(CALIBRATION_TRIALS)}")
            return 2
        from tgld.population import load_population

        fit_pop = load_population(args.population)
        in_loop = "raw" if args.fit_loop == "raw" or cal is None else f"calibrated ({args.calibration})"
        loop_est = est if in_loop != "raw" else load_default_estimator(0.5, config=cfg, calibration=False)
        fit_ev = evaluate_online(
            sc,
            loop_est,
            fit_idx,
            controller=args.controller,
            progress=lambda it: tqdm(it, desc="calibration trials"),
            population=fit_pop,
        )
        cal = fit_trust_calibration(
            fit_ev.raw,
            fit_ev.tau,
            source=(
                f"tgld bench trust --fit-calibration: synthetic calibration trials {fit_idx.start}-{fit_idx.stop - 1}, "
                f"controller {args.controller} fed the {in_loop} p_j, population {fit_pop.name}, scenario "
                f"{Path(scenario_path).name}; raw = end-of-trial evidence e = (m + lambda u) / (1 + lambda), m the mean of "
                f"eq. (15), u = W0 / (W0 + W), lambda {cfg.steadiness_weight:g}; "
                "target the latent trust tau of the synthetic drivers"
            ),
            fitted_at=dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            target_name="latent trust tau (synthetic drivers)",
            scenario_sha256=scenario_sha,
            estimator=estimator_settings(cfg),
            steadiness_weight=cfg.steadiness_weight,
        )
        save_calibration(cal, args.fit_calibration)
        print(
            f"calibration fitted on trials {fit_idx.start}-{fit_idx.stop - 1} ({args.controller} in the loop, "
            f"{in_loop} p_j): n = {cal.meta.n}, {len(cal.knots_raw)} knots, MAE of c(e) {cal.meta.mae:.3f} "
            f"(identity RMSE {cal.meta.rmse_identity:.3f}, fitted RMSE {cal.meta.rmse:.3f}); raw rho "
            f"{fit_ev.spearman_rho_raw:+.3f}, raw mean |e - tau| {fit_ev.mean_abs_error_raw:.3f}; in the loop: "
            f"rho {fit_ev.spearman_rho:+.3f}, mean |p_j - tau| {fit_ev.mean_abs_error:.3f}; wrote {args.fit_calibration}"
        )
        est = load_default_estimator(0.5, config=cfg, calibration=cal)
    print(
        f"trust update latency (Z = {cfg.z_samples}, H = {cfg.horizon_steps * est.predictor.step_s:.1f} s, 1 thread):"
    )
    lat = measure_latency(sc, est, args.updates)
    load1 = os.getloadavg()[0]
    print(f"  (1-min load average {load1:.2f} on {os.cpu_count()} cores: the p99 is the scheduler's as much as ours)")
    print(
        f"  p50 {lat.p50_ms:.3f} ms   p99 {lat.p99_ms:.3f} ms   max {lat.max_ms:.3f} ms"
        f"   (features + LSTM alone p50 {lat.features_lstm_p50_ms:.3f} ms)   target p99 <= {TARGET_UPDATE_P99_MS:g} ms"
    )

    if args.calibrate:
        from tqdm import tqdm

        from tgld.trust.data import synthetic_tracks
        from tgld.trust.evaluate import CALIBRATION_TRIALS, calibrate

        tracks = list(
            tqdm(
                synthetic_tracks(sc, CALIBRATION_TRIALS, controller=args.controller, gammas=EVAL_GAMMAS),
                total=len(CALIBRATION_TRIALS),
                desc="calibration trials",
            )
        )
        best, grid = calibrate(_learned(est.predictor), tracks, cfg)
        print(
            f"threshold grid on calibration trials {CALIBRATION_TRIALS.start}-{CALIBRATION_TRIALS.stop - 1} "
            f"({args.controller} SV with p_j held at 0.5, default population; delta = eps):"
        )
        for g in grid:
            print(
                f"  delta_x = {g.delta_x_m:.1f} m, delta_v = {g.delta_v_mps:.1f} m/s: calibrated p_j, 2-fold "
                f"cross-validated: rho = {g.rho:+.3f}, mean |p_j - tau| = {g.mae:.3f} (best lambda "
                f"{g.steadiness_weight:g}); uncalibrated running mean rho = {g.rho_running_mean:+.3f}"
            )
        t = best.thresholds
        print(
            f"  best: delta_x = {t.delta_x_m} m, delta_v = {t.delta_v_mps} m/s, lambda = {best.steadiness_weight:g} "
            f"(shipped: {base.thresholds.delta_x_m} m, {base.thresholds.delta_v_mps} m/s, lambda {base.steadiness_weight:g})"
        )
        best_point = next(g for g in grid if (g.delta_x_m, g.delta_v_mps) == (t.delta_x_m, t.delta_v_mps))
        print(f"  steadiness weight lambda at the best thresholds (n0 {cfg.prior_weight:g}), 2-fold cross-validated:")
        for s in best_point.by_steadiness_weight:
            print(f"    lambda = {s.value:g}: rho = {s.rho:+.3f}, mean |p_j - tau| = {s.mae:.3f}")
        print(
            f"  prior weight n0 at the best thresholds and lambda (shipped n0 {cfg.prior_weight:g}), 2-fold "
            "cross-validated:"
        )
        for s in best_point.by_prior_weight:
            print(f"    n0 = {s.value:g}: rho = {s.rho:+.3f}, mean |p_j - tau| = {s.mae:.3f}")

    if args.rho_trials > 0:
        from tqdm import tqdm

        scale = measure_scale(
            sc,
            est,
            args.rho_trials,
            controller=args.controller,
            population=args.population,
            ablation=not args.no_ablation,
            progress=lambda desc: lambda it: tqdm(it, desc=desc),
            start=args.eval_start,
        )
        by = ", ".join(f"gamma {g}: {r:+.3f}" for g, r in scale.rho_by_gamma.items())
        print(
            f"trust scale with {scale.controller} in the loop, population {scale.population}, calibration "
            f"{scale.calibration}, trials {scale.trials.start}-{scale.trials.stop - 1}:"
        )
        print(
            f"  Spearman rho(p_j at merge, latent tau): calibrated {scale.rho:+.3f}  ({by}), "
            f"raw {scale.rho_raw:+.3f}  target >= {TARGET_RHO:g}"
        )
        print(
            f"  mean |p_j - tau| at the trial's end: calibrated {scale.mae:.3f}, raw {scale.mae_raw:.3f}"
            f"  target <= {TARGET_MAE:g}"
        )
        print(f"  p_j range {scale.p_j_min:.3f}-{scale.p_j_max:.3f}, mean {scale.p_j_mean:.3f}")
        if scale.rho_classified_style is not None:
            print(f"  style classified from a practice trial: rho = {scale.rho_classified_style:+.3f}")
        if scale.rho_without_style is not None:
            print(f"  ablation, style unknown (reference gamma = 0.5): rho = {scale.rho_without_style:+.3f}")

    if args.rmse_trials > 0:
        e = measure_predictor(sc, est, args.rmse_trials)
        print(f"predictor RMSE on {e.n_windows} held-out windows ({e.trials} trials):")
        print(
            f"  one step (0.1 s): LSTM {e.one_step_rmse:.4f} m/s^2, constant acceleration {e.one_step_baseline_rmse:.4f} m/s^2"
        )
        print(
            f"  whole 2 s horizon: LSTM {e.horizon_rmse:.4f} m/s^2, constant acceleration {e.horizon_baseline_rmse:.4f} m/s^2"
        )

    if args.style_trials > 0:
        st = measure_style(sc, args.style_trials)
        print(f"style classifier on held-out trials {st.trials.start}-{st.trials.stop - 1}:")
        print(st.confusion)
    return 0
