"""Round 8 (docs/controller.md, "Round 8", development measurements): the HV's critical lag gap read
under every plausible response instead of in expectation (``TgldParams.lag_check_response``), and
no game before the lane-change intention (``TgldParams.game_before_intention``). The defaults keep
rounds 1-7's model; both values of each are checked here on constructed states."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.tgld.hv_gap_state import decision_context, evaluate, hv_closing_in, moved
from tgld.controllers.safety import lane_accel_mps2, ramp_end_accel_mps2
from tgld.controllers.tgld import KIND_HV, TgldParams, TgldState, make_tgld_arm
from tgld.scenario import Scenario, initial_world, load_scenario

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


def _approach_context(scenario: Scenario, sv_x_m: float):
    """The start world with the SV's front at ``sv_x_m``, the intention at the acceleration lane's start."""
    world = moved(initial_world(scenario), "SV", x_m=sv_x_m)
    ctx = decision_context(world, scenario, 0.5)
    return replace(ctx, intention_x_m=scenario.road.merge_start_m), world


@pytest.mark.parametrize("before", [True, False])
def test_without_the_game_before_the_intention_the_sv_follows_the_ramp(scenario, rng, before):
    params = TgldParams(game_before_intention=before)
    ctrl = make_tgld_arm("tgld", params)
    ctx, world = _approach_context(scenario, 40.0)
    sv = world.vehicle("SV")
    assert sv.front_x_m < scenario.road.merge_start_m  # before the intention point
    dec, state = ctrl.decide(ctx, TgldState(), rng)
    rec = dec.record
    assert state.blinker_on_t_s is None and rec.blinker == 0 and not rec.lane_change
    if before:
        assert rec.candidates and rec.chosen_gap  # the game already aims at a gap
    else:
        # Only the ramp lane's IDM, followed within the comfort jerk; no gap, no candidate.
        assert rec.chosen_action == "approach" and not rec.candidates and rec.chosen_gap == ""
        assert set(dec.commands) == {"SV"}
        a_lane = min(lane_accel_mps2(world, sv, params.safety), ramp_end_accel_mps2(world, sv, params.safety))
        cmd = dec.commands["SV"]
        a_next = cmd.accel_mps2 + cmd.accel_rate_mps3 * ctx.decision_dt_s
        step = params.follow_jerk_mps3 * ctx.decision_dt_s
        assert abs(a_next - a_lane) <= 1e-9 or abs(a_next - sv.accel_mps2) == pytest.approx(step)
    # At the intention point the game runs under either setting, and the blinker comes on.
    ctx2, _ = _approach_context(scenario, scenario.road.merge_start_m + 1.0 - 0.5 * sv.length_m)
    dec2, state2 = ctrl.decide(ctx2, TgldState(), rng)
    assert state2.blinker_on_t_s is not None and dec2.record.candidates
