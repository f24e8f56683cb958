"""Round 8 (docs/controller.md, "Round 8", a development measurement): the HV's critical lag gap read
under every plausible response instead of in expectation (``TgldParams.lag_check_response``).
The default keeps the expectation; both values are checked here on the constructed state of
``hv_gap_state``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.tgld.hv_gap_state import decision_context, evaluate, hv_closing_in
from tgld.controllers.tgld import KIND_HV, TgldParams, TgldState, make_tgld_arm
from tgld.scenario import Scenario, load_scenario

PLAUSIBLE = TgldParams(lag_check_response="plausible")


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario()


def test_the_default_reads_the_lag_margin_in_expectation():
    assert TgldParams().lag_check_response == "expected"


@pytest.mark.parametrize("trust", [0.0, 0.1, 0.5, 0.9, 1.0])
@pytest.mark.parametrize("av3_x_m", [60.0, 100.0])
def test_the_plausible_margin_is_the_smallest_over_the_responses_not_ruled_out(scenario, trust, av3_x_m):
    world = hv_closing_in(scenario, av3_x_m)
    ev_exp = evaluate(make_tgld_arm("tgld"), world, scenario, trust)
    ctrl = make_tgld_arm("tgld", PLAUSIBLE)
    ev = evaluate(ctrl, world, scenario, trust)
    (gi,) = np.flatnonzero(ev.kinds == KIND_HV)
    # The option changes only how the margin is read: the prediction itself is the same.
    assert np.array_equal(ev.probs, ev_exp.probs)
    assert (ev.probs[gi] >= PLAUSIBLE.plausible_prob).any(axis=1).all()
    # With every response counted, the minimum lies at or below the mean of the same distribution;
    # a higher plausibility threshold rules responses out, so the minimum can only rise.
    every = evaluate(make_tgld_arm("tgld", replace(PLAUSIBLE, plausible_prob=1e-300)), world, scenario, trust)
    assert np.all(every.lag_margin_m[gi] <= ev_exp.lag_margin_m[gi] + 1e-9)
    assert np.all(every.lag_margin_m[gi] <= ev.lag_margin_m[gi] + 1e-12)
    # Gaps whose follower is not the HV have no lag margin under either reading.
    others = np.flatnonzero(ev.kinds != KIND_HV)
    assert np.isnan(ev.lag_margin_m[others]).all() and np.isnan(ev_exp.lag_margin_m[others]).all()


def test_read_under_every_plausible_response_even_a_trusted_hv_must_leave_room(scenario, rng):
    # The state in which the expected margin admits the HV's gap at p_j = 0.9 and refuses it at 0.1
    # (tests/tgld/test_trust_gap.py). Under the plausible reading the non-participant's answer
    # (weight 0.1, the HV closing in at 14 m/s) still counts at 0.9, so the lane change is refused.
    world = hv_closing_in(scenario)
    state = TgldState(blinker_on_t_s=-5.0)

    def decide(params: TgldParams, trust: float):
        return make_tgld_arm("tgld", params).decide(decision_context(world, scenario, trust), state, rng)[0].record

    assert decide(TgldParams(), 0.9).lane_change
    for trust in (0.1, 0.9):
        rec = decide(PLAUSIBLE, trust)
        assert not rec.lane_change and "predicted margin" in rec.override
