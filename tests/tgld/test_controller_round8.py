"""Round 8 (docs/controller.md, "Round 8", development measurements): the HV's critical lag gap read
under every plausible response instead of in expectation (``TgldParams.lag_check_response``), and
no game before the lane-change intention (``TgldParams.game_before_intention``). The defaults keep
rounds 1-7's model; both values of each are checked here on constructed states."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.tgld.hv_gap_state import decision_context, evaluate, hv_closing_in, moved
from tgld.controllers.gap_acceptance import mainline_gaps
from tgld.controllers.safety import lane_accel_mps2, ramp_end_accel_mps2
from tgld.controllers.tgld import KIND_HV, Gap, TgldParams, TgldState, make_tgld_arm
from tgld.scenario import Scenario, initial_world, load_scenario
from tgld.sim import World

PLAUSIBLE = TgldParams(lag_check_response="plausible")


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario()


def test_the_defaults_keep_rounds_1_to_7s_model():
    p = TgldParams()
    assert p.lag_check_response == "expected" and p.game_before_intention is True


def _margins_per_response(ctrl, world: World, scenario: Scenario) -> tuple[int, np.ndarray]:
    """(HV gap index, the lag margin under each planned HV response alone): the expected reading
    of a one-hot distribution, one response at a time."""
    sv = world.vehicle("SV")
    gaps = [Gap(*g) for g in mainline_gaps(world, sv, scenario.perception_range_m)]
    sc = ctrl._scene(gaps)
    pr = ctrl._predict(sv, sc)
    (gi,) = np.flatnonzero(sc.kinds == KIND_HV)
    n_g, n_a, n_f = len(gaps), ctrl._change.size, ctrl._resp.size
    out = np.empty(n_f)
    for f in range(n_f):
        onehot = np.zeros((n_g, n_a, n_f))
        onehot[..., f] = 1.0
        out[f] = ctrl._lag_margin(sv, sc, pr, onehot)[gi, 0]
    return int(gi), out


@pytest.mark.parametrize("trust", [0.0, 0.1, 0.5, 0.9, 1.0])
def test_the_plausible_margin_is_the_smallest_over_the_responses_not_ruled_out(scenario, trust):
    world = hv_closing_in(scenario)
    expected_ctrl = make_tgld_arm("tgld")
    ev_exp = evaluate(expected_ctrl, world, scenario, trust)
    ev = evaluate(make_tgld_arm("tgld", PLAUSIBLE), world, scenario, trust)
    gi, per_response = _margins_per_response(expected_ctrl, world, scenario)
    # The option changes only how the margin is read: the prediction itself is the same.
    assert np.array_equal(ev.probs, ev_exp.probs)
    probs = ev.probs[gi]  # (actions, responses)
    # The SV's action does not move the lag's margin (the SV is taken at constant speed).
    assert np.allclose(ev_exp.lag_margin_m[gi], probs @ per_response)
    counted = (probs >= PLAUSIBLE.plausible_prob) | (probs == probs.max(axis=1, keepdims=True))
    want = np.array([per_response[row].min() for row in counted])
    assert np.allclose(ev.lag_margin_m[gi], want)
    # Gaps whose follower is not the HV have no lag margin under either reading.
    others = np.flatnonzero(ev.kinds != KIND_HV)
    assert np.isnan(ev.lag_margin_m[others]).all() and np.isnan(ev_exp.lag_margin_m[others]).all()


def test_with_no_response_above_the_threshold_the_most_likely_one_counts(scenario):
    world = hv_closing_in(scenario)
    ev = evaluate(make_tgld_arm("tgld", replace(PLAUSIBLE, plausible_prob=1.1)), world, scenario, 0.5)
    gi, per_response = _margins_per_response(make_tgld_arm("tgld"), world, scenario)
    most_likely = ev.probs[gi].argmax(axis=1)
    assert np.allclose(ev.lag_margin_m[gi], per_response[most_likely])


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
        assert cmd.blinker == 0 and not cmd.abort_lane_change
        a_next = cmd.accel_mps2 + cmd.accel_rate_mps3 * ctx.decision_dt_s
        step = params.follow_jerk_mps3 * ctx.decision_dt_s
        # It ramps from the SV's acceleration towards the IDM bound within the comfort jerk.
        assert cmd.accel_mps2 == pytest.approx(sv.accel_mps2)
        assert a_next == pytest.approx(sv.accel_mps2 + float(np.clip(a_lane - sv.accel_mps2, -step, step)))
        assert state.accel_cmd_mps2 == pytest.approx(a_next) and rec.accel_mps2 == pytest.approx(a_next)
    # At the intention point the game runs under either setting, and the blinker comes on.
    ctx2, _ = _approach_context(scenario, scenario.road.merge_start_m + 1.0 - 0.5 * sv.length_m)
    dec2, state2 = ctrl.decide(ctx2, TgldState(), rng)
    assert state2.blinker_on_t_s is not None and dec2.record.candidates
