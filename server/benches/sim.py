"""``tgld bench sim``: simulated seconds per wall-clock second, on one core, beside highway-env's merge-v0.

Figures, measured in one run:
- ``physics``: ``tgld.sim.step`` alone on the default scenario (IDM for every
  vehicle, no controller), at the scenario's rate (60 Hz);
- ``episode``: whole trials through ``tgld.episode.advance`` with a synthetic
  HV driver and an SV controller deciding at 10 Hz (what ``tgld simulate``
  runs);
- ``highway-env merge-v0`` (when the optional ``bench`` extra is installed):
  15 Hz simulation, 1 Hz policy, rendering off, the IDLE action; each
  ``env.step`` advances one simulated second.
The process is pinned to one CPU (``sched_setaffinity``) where the OS allows.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from server.benches import Figure, at_least
from tgld.drivers import make_driver
from tgld.scenario import initial_world, load_scenario
from tgld.sim import step
from tgld.study import run_trial

HELP = "Sim-seconds per wall-second of the default scenario, and of highway-env merge-v0 when installed."

TARGET_RATIO = 10.0
"""Whole episodes must simulate at least this many times faster than highway-env merge-v0."""


@dataclass(frozen=True, slots=True)
class SimResult:
    """The figures of one ``tgld bench sim`` run [sim-s per wall-s]."""

    physics_sps: float
    episode_sps: float
    highway_env_sps: float | None
    """None when highway-env (the ``bench`` extra) is not installed."""
    controller: str
    seconds: float
    pinning: str

    def figures(self) -> tuple[Figure, ...]:
        hw = self.highway_env_sps
        out = [
            Figure("tgld physics step (60 Hz, 4 vehicles, IDM)", self.physics_sps, "sim-s/wall-s"),
            Figure(f"tgld episode ({self.controller} SV, synthetic HV)", self.episode_sps, "sim-s/wall-s"),
        ]
        if hw is None:
            out.append(Figure("highway-env merge-v0", math.nan, "sim-s/wall-s", note="not installed"))
            out.append(at_least("ratio episode / highway-env", math.nan, "x", TARGET_RATIO, "highway-env missing"))
            return tuple(out)
        out.append(Figure("highway-env merge-v0 (15 Hz sim, 1 Hz policy)", hw, "sim-s/wall-s"))
        out.append(Figure("ratio physics / highway-env", self.physics_sps / hw, "x"))
        out.append(at_least("ratio episode / highway-env", self.episode_sps / hw, "x", TARGET_RATIO))
        return tuple(out)


def register(parser: argparse.ArgumentParser) -> None:
    """Options of ``tgld bench sim``."""
    parser.add_argument("--seconds", type=float, default=5.0, help="wall time per measurement (default 5)")
    parser.add_argument("--controller", default="gap_acceptance", help="SV controller of the episode figure")


def pin_one_core() -> str:
    """Pin this process to one CPU; returns a description."""
    if hasattr(os, "sched_setaffinity"):
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    return "not pinned (no sched_setaffinity)"


def bench_physics(budget_s: float) -> float:
    """Sim-seconds per wall-second of the bare physics step."""
    scenario = load_scenario()
    dt = scenario.rates.dt_s
    sim_s = 0.0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < budget_s:
        w = initial_world(scenario)
        for _ in range(int(30.0 / dt)):
            w = step(w, {}, dt)
        sim_s += w.t_s
    return sim_s / (time.perf_counter() - t0)


def bench_episode(budget_s: float, controller: str) -> float:
    """Sim-seconds per wall-second of whole trials (driver + controller + physics)."""
    scenario = load_scenario()
    sim_s = 0.0
    k = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < budget_s:
        res = run_trial(scenario, controller, make_driver(0.3 + 0.4 * (k % 2), 0.5), np.random.SeedSequence([k]))
        sim_s += res.ticks * scenario.rates.dt_s
        k += 1
    return sim_s / (time.perf_counter() - t0)


def bench_highway_env(budget_s: float) -> float | None:
    """Sim-seconds per wall-second of highway-env merge-v0, or None when it is not installed."""
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401  (registers the environments)
    except ImportError:
        return None
    env = gym.make("merge-v0", render_mode=None)
    # highway-env's AbstractEnv.configure; gymnasium types ``unwrapped`` as a plain Env.
    env.unwrapped.configure(  # type: ignore[attr-defined]
        {"simulation_frequency": 15, "policy_frequency": 1, "offscreen_rendering": True}
    )
    sim_s = 0.0
    seed = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < budget_s:
        env.reset(seed=seed)
        seed += 1
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(1)  # IDLE
            sim_s += 1.0  # policy_frequency = 1 Hz: one simulated second per step
            done = terminated or truncated
    env.close()
    return sim_s / (time.perf_counter() - t0)


def measure(seconds: float, controller: str = "gap_acceptance") -> SimResult:
    """Pin to one core and measure each figure for ``seconds`` of wall time."""
    pinning = pin_one_core()
    return SimResult(
        physics_sps=bench_physics(seconds),
        episode_sps=bench_episode(seconds, controller),
        highway_env_sps=bench_highway_env(seconds),
        controller=controller,
        seconds=seconds,
        pinning=pinning,
    )


def run(args: argparse.Namespace) -> int:
    """Print the figures and the ratios."""
    r = measure(args.seconds, args.controller)
    print(f"tgld bench sim ({r.pinning}; {args.seconds:g} s per figure)")
    print(f"  tgld physics step (60 Hz, 4 vehicles, IDM)      : {r.physics_sps:10.1f} sim-s/wall-s")
    print(f"  tgld episode ({args.controller} SV, synthetic HV) : {r.episode_sps:10.1f} sim-s/wall-s")
    hw = r.highway_env_sps
    if hw is None:
        print("  highway-env merge-v0: not installed (pip install -c constraints.txt -e '.[bench]')")
        return 0
    print(f"  highway-env merge-v0 (15 Hz sim, 1 Hz policy)   : {hw:10.1f} sim-s/wall-s")
    print(f"  ratio physics / highway-env : {r.physics_sps / hw:6.1f}x")
    print(f"  ratio episode / highway-env : {r.episode_sps / hw:6.1f}x   (target >= {TARGET_RATIO:g}x)")
    return 0
