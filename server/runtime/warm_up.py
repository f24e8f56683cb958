"""Warm-up: every controller and the trust model run once before any session does."""

from __future__ import annotations

import numpy as np

from server.runtime.params import TrustFactory
from tgld.episode import EpisodeConfig, advance, sample_rows, start_episode
from tgld.hv_input import PedalParams, PedalState, hv_command
from tgld.scenario import Scenario


def warm_up(scenario: Scenario, conditions: tuple[str, ...], trust_factory: TrustFactory | None, ticks: int) -> None:
    """Import and exercise every controller (and the trust model) once, before any session runs.

    Lazy imports and first-call set-up (torch, the controller modules) would
    otherwise land inside the first live ticks and hold the GIL for hundreds
    of milliseconds.
    """
    for condition in dict.fromkeys(conditions):
        trust = trust_factory(0.5) if trust_factory is not None else None
        cfg = EpisodeConfig.from_scenario(scenario, controller=condition, hv_gamma=0.5, trust_model=trust)
        rng = np.random.default_rng(0)
        ep = start_episode(cfg, rng)
        for _ in range(ticks):
            ep, _out = advance(ep, cfg, hv_command(PedalState(), 0, ep.world, PedalParams()), rng)
            sample_rows(ep.world)
