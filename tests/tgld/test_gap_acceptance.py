"""The rule-based gap-acceptance SV: safe in 200 seeded episodes with randomised starts."""

from __future__ import annotations

import numpy as np
import pytest

from tgld.drivers import make_driver
from tgld.study import run_trial


def _episodes(scenario, n, seed0):
    rng = np.random.default_rng(seed0)
    for k in range(n):
        gamma = (0.3, 0.5, 0.7)[k % 3]
        trust = float(rng.uniform(0.0, 1.0))
        yield (
            k,
            run_trial(
                scenario,
                "gap_acceptance",
                make_driver(gamma, trust),
                np.random.SeedSequence([seed0, k]),
                sample_every=10**9,
            ),
        )


def test_200_seeded_episodes_have_no_collision_and_no_deadlock(scenario):
    outcomes = {}
    for k, res in _episodes(scenario, 200, 11):
        outcomes[k] = res.end_reason
        assert not res.metrics.collision, f"episode {k} collided"
    assert set(outcomes.values()) == {"merged"}, {k: v for k, v in outcomes.items() if v != "merged"}


def test_the_sv_signals_before_it_moves_and_merges_into_lane_1(scenario):
    res = run_trial(scenario, "gap_acceptance", make_driver(0.5, 0.5), np.random.SeedSequence([1]))
    kinds = [e.kind for e in res.events]
    assert kinds.index("blinker_on") < kinds.index("lane_change_start") < kinds.index("merge_done")
    assert kinds[-1] == "end" and res.end_reason == "merged"
    t_bl = next(e.t_s for e in res.events if e.kind == "blinker_on")
    t_lc = next(e.t_s for e in res.events if e.kind == "lane_change_start")
    assert t_lc - t_bl >= 1.0 - 1e-9
    assert res.decisions and {r["controller"] for r in res.decisions} == {"gap_acceptance"}


@pytest.mark.parametrize("gamma", [0.3, 0.7])
def test_the_paper_start_without_jitter_merges_without_collision(scenario, gamma):
    res = run_trial(scenario, "gap_acceptance", make_driver(gamma, 1.0), np.random.SeedSequence([5]), randomise=False)
    assert not res.metrics.collision
    assert res.end_reason == "merged"
