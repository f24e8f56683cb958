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
import gc
import time
from dataclasses import dataclass

import numpy as np

from server.benches import Figure, at_most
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


@dataclass(frozen=True, slots=True)
class Latency:
    """Percentiles of a set of decision latencies [ms]."""

    n: int
    p50_ms: float
    p99_ms: float
    max_ms: float

    @classmethod
    def of(cls, latencies_ms) -> Latency:
        lat = np.asarray(latencies_ms, dtype=float)
        if lat.size == 0:
            return cls(0, float("nan"), float("nan"), float("nan"))
        return cls(int(lat.size), float(np.percentile(lat, 50)), float(np.percentile(lat, 99)), float(lat.max()))


@dataclass(frozen=True, slots=True)
class ControllerTiming:
    """One controller's on-ramp decisions: timed live in the episodes, and replayed back to back."""

    name: str
    decisions: int
    live: Latency
    replay: Latency


@dataclass(frozen=True, slots=True)
class ControllerResult:
    """The figures of one ``tgld bench controller`` run."""

    episodes: int
    repeats: int
    pinning: str
    timings: tuple[ControllerTiming, ...]

    @property
    def worst_p99_ms(self) -> float:
        return max(max(t.live.p99_ms, t.replay.p99_ms) for t in self.timings)

    def figures(self) -> tuple[Figure, ...]:
        out = []
        for t in self.timings:
            note = f"{t.decisions} on-ramp decisions from {self.episodes} episodes"
            out.append(
                at_most(f"{t.name} decision p99, live (in episode, GC on)", t.live.p99_ms, "ms", TARGET_P99_MS, note)
            )
            out.append(Figure(f"{t.name} decision p50, live", t.live.p50_ms, "ms"))
            out.append(at_most(f"{t.name} decision p99, replay x{self.repeats}", t.replay.p99_ms, "ms", TARGET_P99_MS))
        return tuple(out)


def register(parser: argparse.ArgumentParser) -> None:
    """Options of ``tgld bench controller``."""
    parser.add_argument("--episodes", type=int, default=12, help="episodes to sample decisions from (default 12)")
    parser.add_argument("--repeats", type=int, default=5, help="timings per sampled decision (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampled episodes (default 0)")


class _Recorder:
    """Wraps a controller; keeps (context, state) of every on-ramp decision and times it live."""

    def __init__(self, inner, sink: list, live_ms: list) -> None:
        self._inner = inner
        self.name = inner.name
        self._sink = sink
        self._live = live_ms

    def init_state(self):
        return self._inner.init_state()

    def decide(self, ctx: DecisionContext, state, rng):
        sv = ctx.world.vehicle(ctx.sv_vid)
        on_ramp = sv.lane == RAMP_LANE and sv.plan is None
        t0 = time.perf_counter_ns()
        out = self._inner.decide(ctx, state, rng)
        if on_ramp:
            self._live.append((time.perf_counter_ns() - t0) * 1e-6)
            self._sink.append((ctx, state))
        return out


def sample_contexts(trust_aware: bool, episodes: int, seed: int, live_ms: list | None = None) -> list:
    """(context, state) pairs of on-ramp decisions from ``episodes`` real trials.

    ``live_ms`` collects the latency of each of those decisions as it happened in the episode.
    """
    scenario = load_scenario()
    sink: list = []
    live = [] if live_ms is None else live_ms
    rng = np.random.default_rng(seed)
    for i in range(episodes):
        gamma = (0.3, 0.5, 0.7)[i % 3]
        driver = make_driver(gamma, float(rng.uniform(0.05, 0.95)))
        ctrl = _Recorder(make_tgld_controller(trust_aware), sink, live)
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


def _line(label: str, lat: Latency) -> str:
    return f"    {label:34s} n={lat.n:6d}  p50 {lat.p50_ms:.3f} ms  p99 {lat.p99_ms:.3f} ms  max {lat.max_ms:.3f} ms"


def measure(episodes: int, repeats: int, seed: int = 0) -> ControllerResult:
    """Sample and time both controllers.

    Two figures per controller. "live": each on-ramp decision timed as it happened inside the
    episodes (the real heap, garbage collection included). "replay": the sampled decisions timed
    again back to back; the sampled fixtures are moved to the permanent GC generation first
    (``gc.freeze``), as a server does with its start-up state, so that the thousands of kept
    snapshots, which no real decision holds, do not inflate full collections.
    """
    pinning = pin_one_core()
    timings = []
    for trust_aware, name in ((True, "tgld"), (False, "baseline")):
        live: list[float] = []
        samples = sample_contexts(trust_aware, episodes, seed, live)
        gc.collect()
        gc.freeze()
        try:
            lat = time_decisions(trust_aware, samples, repeats)
        finally:
            gc.unfreeze()
        timings.append(ControllerTiming(name, len(samples), Latency.of(live), Latency.of(lat)))
    return ControllerResult(episodes=episodes, repeats=repeats, pinning=pinning, timings=tuple(timings))


def run(args: argparse.Namespace) -> int:
    """Sample, time and print (see ``measure``)."""
    r = measure(args.episodes, args.repeats, args.seed)
    print(f"tgld bench controller: {r.pinning}")
    for t in r.timings:
        print(f"  {t.name}: {t.decisions} on-ramp decisions from {args.episodes} episodes")
        print(_line("live (in episode, GC on)", t.live))
        print(_line(f"replay x{args.repeats} (fixtures frozen, GC on)", t.replay))
    worst = r.worst_p99_ms
    verdict = "within" if worst <= TARGET_P99_MS else "OVER"
    print(f"  target p99 <= {TARGET_P99_MS:.1f} ms: {verdict} (worst p99 {worst:.3f} ms)")
    return 0
