"""``tgld bench trust``: latency of one trust update, whether p_j tracks latent trust, predictor and style accuracy.

Figures, all on held-out synthetic seed ranges (``tgld.trust.evaluate``):

- p50 / p99 of one ``OnlineTrustEstimator.update`` (Z = 100, H = 2 s) on
  one torch thread, over real worlds of a trial during the interaction,
  with the split into features + LSTM and Monte Carlo;
- Spearman rho between end-of-interaction p_j and the drivers' latent tau,
  and the mean |p_j - tau| (p_j's scale), on the raw eq. (15) value and on
  the calibrated one, with the style known to the estimator and, as an
  ablation, without;
- with ``--fit-calibration OUT``: first fits the isotonic calibration of raw
  p_j onto tau on the calibration trials (10000-10199, ``--fit-trials``),
  with the chosen ``--controller`` in the loop fed the raw p_j, writes it to
  OUT with its metadata, and evaluates with it;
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
import os
import time
from pathlib import Path

import numpy as np

HELP = "Trust estimator: p50/p99 of one update, Spearman rho of p_j vs latent trust, predictor RMSE, style confusion."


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


def _latency(est, worlds, n_updates: int) -> dict[str, float]:
    from tgld.trust.features import world_features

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
    return {
        "p50_ms": float(np.percentile(times, 50) * ms),
        "p99_ms": float(np.percentile(times, 99) * ms),
        "max_ms": float(times.max() * ms),
        "features_lstm_p50_ms": float(np.percentile(pred, 50) * ms),
    }


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print its figures."""
    import torch

    from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario
    from tgld.trust import TrustConfig, load_default_estimator
    from tgld.trust.evaluate import EVAL_GAMMAS, EVALUATION_TRIALS, evaluate_online, predictor_errors

    torch.set_num_threads(1)
    sc = load_scenario(DEFAULT_SCENARIO_PATH)
    base = TrustConfig()
    cfg = TrustConfig(
        z_samples=args.z,
        horizon_steps=base.horizon_steps,
        thresholds=base.thresholds,
        noise=base.noise,
        prior_weight=base.prior_weight,
    )
    from tgld.trust import default_calibration
    from tgld.trust.calibration import fit_trust_calibration, load_calibration, save_calibration
    from tgld.trust.evaluate import CALIBRATION_TRIALS

    if args.calibration == "shipped":
        cal = default_calibration()
    elif args.calibration == "none":
        cal = None
    else:
        cal = load_calibration(Path(args.calibration))
    est = load_default_estimator(0.5, config=cfg, calibration=cal if cal is not None else False)
    if args.fit_calibration is not None:
        from tqdm import tqdm

        fit_idx = range(CALIBRATION_TRIALS.start, CALIBRATION_TRIALS.start + args.fit_trials)
        if fit_idx.stop > CALIBRATION_TRIALS.stop:
            print(f"tgld bench trust: error: --fit-trials must be <= {len(CALIBRATION_TRIALS)}")
            return 2
        from tgld.population import load_population

        fit_pop = load_population(args.population)
        raw_est = load_default_estimator(0.5, config=cfg, calibration=False)
        fit_ev = evaluate_online(
            sc,
            raw_est,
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
                f"controller {args.controller} fed the raw p_j, population {fit_pop.name}, "
                "latent trust tau of the synthetic drivers"
            ),
            fitted_at=dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            target_name="latent trust tau (synthetic drivers)",
        )
        save_calibration(cal, args.fit_calibration)
        print(
            f"calibration fitted on trials {fit_idx.start}-{fit_idx.stop - 1} ({args.controller} in the loop, raw p_j): "
            f"n = {cal.meta.n}, {len(cal.knots_raw)} knots, MAE {cal.meta.mae:.3f} (identity RMSE "
            f"{cal.meta.rmse_identity:.3f}, fitted RMSE {cal.meta.rmse:.3f}); raw rho {fit_ev.spearman_rho_raw:+.3f}, "
            f"raw mean |p_j - tau| {fit_ev.mean_abs_error_raw:.3f}; wrote {args.fit_calibration}"
        )
        est = load_default_estimator(0.5, config=cfg, calibration=cal)
    print(
        f"trust update latency (Z = {cfg.z_samples}, H = {cfg.horizon_steps * est.predictor.step_s:.1f} s, 1 thread):"
    )
    lat = _latency(est, _interaction_worlds(sc, 200), args.updates)
    load1 = os.getloadavg()[0]
    print(f"  (1-min load average {load1:.2f} on {os.cpu_count()} cores: the p99 is the scheduler's as much as ours)")
    print(
        f"  p50 {lat['p50_ms']:.3f} ms   p99 {lat['p99_ms']:.3f} ms   max {lat['max_ms']:.3f} ms"
        f"   (features + LSTM alone p50 {lat['features_lstm_p50_ms']:.3f} ms)   target p99 <= 5 ms"
    )

    if args.calibrate:
        from tqdm import tqdm

        from tgld.trust.data import synthetic_tracks
        from tgld.trust.evaluate import CALIBRATION_TRIALS, calibrate

        tracks = list(
            tqdm(
                synthetic_tracks(sc, CALIBRATION_TRIALS, gammas=EVAL_GAMMAS),
                total=len(CALIBRATION_TRIALS),
                desc="calibration trials",
            )
        )
        best, grid = calibrate(_learned(est.predictor), tracks, base)
        print(
            f"threshold grid on calibration trials {CALIBRATION_TRIALS.start}-{CALIBRATION_TRIALS.stop - 1} (delta = eps):"
        )
        for x_m, v_mps, rho in grid:
            print(f"  delta_x = {x_m:.1f} m, delta_v = {v_mps:.1f} m/s: rho = {rho:+.3f}")
        t = best.thresholds
        print(
            f"  best: delta_x = {t.delta_x_m} m, delta_v = {t.delta_v_mps} m/s (shipped: {base.thresholds.delta_x_m} m, {base.thresholds.delta_v_mps} m/s)"
        )

    if args.rho_trials > 0:
        from tqdm import tqdm

        idx = range(EVALUATION_TRIALS.start, EVALUATION_TRIALS.start + args.rho_trials)
        from tgld.population import load_population

        pop = load_population(args.population)
        ev = evaluate_online(
            sc,
            est,
            idx,
            controller=args.controller,
            progress=lambda it: tqdm(it, desc="evaluation trials"),
            population=pop,
        )
        by = ", ".join(f"gamma {g}: {r:+.3f}" for g, r in ev.rho_by_gamma().items())
        cal_name = "none (raw)" if est.calibration is None else f"{len(est.calibration.knots_raw)} knots"
        print(
            f"trust scale with {args.controller} in the loop, population {pop.name}, calibration {cal_name}, "
            f"trials {idx.start}-{idx.stop - 1}:"
        )
        print(
            f"  Spearman rho(p_j at merge, latent tau): calibrated {ev.spearman_rho:+.3f}  ({by}), "
            f"raw {ev.spearman_rho_raw:+.3f}  target >= 0.6"
        )
        print(
            f"  mean |p_j - tau| at the trial's end: calibrated {ev.mean_abs_error:.3f}, raw {ev.mean_abs_error_raw:.3f}"
            "  target <= 0.15"
        )
        print(f"  p_j range {ev.p_j.min():.3f}-{ev.p_j.max():.3f}, mean {ev.p_j.mean():.3f}")
        if not args.no_ablation:
            cl = evaluate_online(
                sc, est, idx, style="classified", progress=lambda it: tqdm(it, desc="classified-style trials")
            )
            print(f"  style classified from a practice trial: rho = {cl.spearman_rho:+.3f}")
            ab = evaluate_online(
                sc,
                est,
                idx,
                controller=args.controller,
                style="none",
                progress=lambda it: tqdm(it, desc="ablation trials"),
            )
            print(f"  ablation, style unknown (reference gamma = 0.5): rho = {ab.spearman_rho:+.3f}")

    if args.rmse_trials > 0:
        from tgld.trust.data import synthetic_tracks

        idx = range(EVALUATION_TRIALS.start, EVALUATION_TRIALS.start + args.rmse_trials)
        tracks = list(synthetic_tracks(sc, idx, gammas=EVAL_GAMMAS))
        e = predictor_errors(_learned(est.predictor), tracks)
        print(f"predictor RMSE on {e.n_windows} held-out windows ({len(tracks)} trials):")
        print(
            f"  one step (0.1 s): LSTM {e.one_step_rmse_mps2:.4f} m/s^2, constant acceleration {e.one_step_baseline_rmse_mps2:.4f} m/s^2"
        )
        print(
            f"  whole 2 s horizon: LSTM {e.horizon_rmse_mps2:.4f} m/s^2, constant acceleration {e.horizon_baseline_rmse_mps2:.4f} m/s^2"
        )

    if args.style_trials > 0:
        from tgld.style import (
            STYLE_TEST_TRIALS,
            confusion_matrix,
            format_confusion,
            load_style_classifier,
            synthetic_style_data,
        )

        clf = load_style_classifier()
        idx = range(STYLE_TEST_TRIALS.start, STYLE_TEST_TRIALS.start + args.style_trials)
        x, g = synthetic_style_data(sc, idx)
        print(f"style classifier on held-out trials {idx.start}-{idx.stop - 1}:")
        print(format_confusion(confusion_matrix(g, clf.predict_gamma(x))))
    return 0
