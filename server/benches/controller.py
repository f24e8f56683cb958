"""``tgld bench controller``: latency of one SV decision of the TGLD controller and its baseline, on one core.

Decision contexts are sampled from real episodes: trials of the default scenario (randomised
starts, synthetic drivers of every style and a spread of trust) are run, and every context at
which the controller decided while the SV was still on the ramp (the decisions that play the
game: every candidate gap, cooperative and Stackelberg sub-games, trust reward, record) is
kept with the controller state of that moment. Each kept decision is then timed
``--repeats`` times with ``time.perf_counter_ns``; p50 and p99 are over all timings.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from server.benches.sim import pin_one_core
from tgld.controllers import DecisionContext
from tgld.controllers.tgld import make_tgld_controller
from tgld.drivers import DriverState, driver_step, make_driver
from tgld.episode import EpisodeConfig, advance, start_episode
from tgld.road import RAMP_LANE
from tgld.scenario import load_scenario
from tgld.study import trial_seed

HELP = "p50/p99 latency of one TGLD (and baseline) SV decision over decisions sampled from real episodes."

TARGET_P99_MS = 2.0
"""Latency budget of one decision at p99 [ms]."""


def register(parser: argparse.ArgumentParser) -> None:
    """Options of ``tgld bench controller``."""
    parser.add_argument("--episodes", type=int, default=12, help="episodes to sample decisions from (default 12)")
    parser.add_argument("--repeats", type=int, default=5, help="timings per sampled decision (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampled episodes (default 0)")


class _Recorder:
    """Wraps a controller and keeps (context, state) of every on-ramp decision."""

    def __init__(self, inner, sink: list) -> None:
        self._inner = inner
        self.name = inner.name
        self._sink = sink

    def init_state(self):
        return self._inner.init_state()

    def decide(self, ctx: DecisionContext, state, rng):
        sv = ctx.world.vehicle(ctx.sv_vid)
        if sv.lane == RAMP_LANE and sv.plan is None:
            self._sink.append((ctx, state))
        return self._inner.decide(ctx, state, rng)


def sample_contexts(trust_aware: bool, episodes: int, seed: int) -> list:
    """(context, state) pairs of on-ramp decisions from ``episodes`` real trials."""
    scenario = load_scenario()
    sink: list = []
    rng = np.random.default_rng(seed)
    for i in range(episodes):
        gamma = (0.3, 0.5, 0.7)[i % 3]
        driver = make_driver(gamma, float(rng.uniform(0.05, 0.95)))
        ctrl = _Recorder(make_tgld_controller(trust_aware), sink)
        _run_with(scenario, ctrl, driver, trial_seed(seed, i, 0))
    return sink


def _run_with(scenario, controller, driver, seq) -> None:
    """One randomised trial through ``tgld.episode.advance`` (the path ``tgld simulate`` runs)."""
    cfg = EpisodeConfig(scenario, controller, hv_gamma=driver.gamma)
    rng = np.random.default_rng(seq)
    ep = start_episode(cfg, rng)
    ds = DriverState()
    while not ep.ended:
        cmd, ds = driver_step(driver, ds, ep.world, cfg.dt_s, rng)
        ep, _ = advance(ep, cfg, cmd, rng)


def time_decisions(trust_aware: bool, samples: list, repeats: int) -> np.ndarray:
    """Latencies [ms] of deciding every sampled context ``repeats`` times."""
    ctrl = make_tgld_controller(trust_aware)
    rng = np.random.default_rng(0)
    for ctx, st in samples[:50]:  # warm up caches and lazy imports
        ctrl.decide(ctx, st, rng)
    out = np.empty(len(samples) * repeats)
    k = 0
    clock = time.perf_counter_ns
    for _ in range(repeats):
        for ctx, st in samples:
            t0 = clock()
            ctrl.decide(ctx, st, rng)
            out[k] = (clock() - t0) * 1e-6
            k += 1
    return out


def run(args: argparse.Namespace) -> int:
    """Sample, time and print."""
    print(f"tgld bench controller: {pin_one_core()}")
    worst = 0.0
    for trust_aware, name in ((True, "tgld"), (False, "baseline")):
        samples = sample_contexts(trust_aware, args.episodes, args.seed)
        lat = time_decisions(trust_aware, samples, args.repeats)
        p50, p99, mx = np.percentile(lat, 50), np.percentile(lat, 99), lat.max()
        worst = max(worst, p99)
        print(
            f"  {name:8s} {len(samples):5d} on-ramp decisions x {args.repeats}: "
            f"p50 {p50:.3f} ms  p99 {p99:.3f} ms  max {mx:.3f} ms"
        )
    verdict = "within" if worst <= TARGET_P99_MS else "OVER"
    print(f"  target p99 <= {TARGET_P99_MS:.1f} ms: {verdict}")
    return 0
