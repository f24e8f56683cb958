"""Trust in the gap in front of the HV: the non-participating HV and the predicted critical lag gap.

docs/controller.md, "The HV who does not take part" and "The critical gap against the HV".
"""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest

from tests.tgld.hv_gap_state import decision_context, evaluate, hv_closing_in
from tgld.controllers.safety import SafetyParams, lag_margin_m
from tgld.controllers.tgld import (
    KIND_HV,
    SubGameEvaluation,
    TgldController,
    TgldParams,
    TgldState,
    make_tgld_arm,
    make_tgld_controller,
)
from tgld.scenario import Scenario, load_scenario
from tgld.sim import World


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario()


def _evaluate(ctrl: TgldController, world: World, scenario: Scenario, trust: float) -> tuple[int, SubGameEvaluation]:
    ev = evaluate(ctrl, world, scenario, trust)
    (gi,) = np.flatnonzero(ev.kinds == KIND_HV)
    return int(gi), ev


@pytest.mark.parametrize("v_sv, v_lag", [(12.0, 14.0), (14.0, 12.0), (13.0, 13.0), (0.0, 15.0)])
def test_lag_margin_of_a_lag_at_constant_speed_is_the_fixed_rule(v_sv, v_lag):
    p = SafetyParams()
    gap0 = 17.5
    t = np.linspace(0.0, p.closing_horizon_s, 6)
    margin = float(lag_margin_m(gap0, v_sv, t, v_lag * t, np.full(t.size, v_lag), p))
    need = p.min_gap_m + p.lag_headway_s * v_lag + max(0.0, v_lag - v_sv) * p.closing_horizon_s
    assert margin == pytest.approx(gap0 - need)


def test_a_yielding_lag_leaves_more_margin_than_one_that_keeps_its_speed():
    p = SafetyParams()
    t = np.linspace(0.0, p.closing_horizon_s, 6)
    keep = lag_margin_m(15.0, 12.0, t, 14.0 * t, np.full(t.size, 14.0), p)
    v_brake = np.maximum(14.0 - 2.0 * t, 0.0)
    brake = lag_margin_m(15.0, 12.0, t, 14.0 * t - t**2, v_brake, p)
    assert float(brake) > float(keep)


def test_the_noncooperating_hv_takes_no_part_in_the_merge(scenario):
    # Without trust (the baseline, p_j = 0) the HV is predicted as a non-participant: it answers
    # its own leader as if the SV stayed out, whatever the SV does.
    world = hv_closing_in(scenario)
    gi, ev = _evaluate(make_tgld_controller(False), world, scenario, 0.9)
    assert ev.p_j_response == 0.0
    assert np.allclose(ev.probs[gi], ev.probs[gi, :1])
    # The registered model of 2026-12-16 (a selfish Stackelberg follower) anticipates the SV instead.
    old = TgldController(dataclasses.replace(TgldParams(), trust_source="none", hv_noncoop="selfish_follower"))
    gi_old, ev_old = _evaluate(old, world, scenario, 0.9)
    assert not np.allclose(ev_old.probs[gi_old], ev_old.probs[gi_old, :1])


def test_trust_raises_the_predicted_lag_margin(scenario):
    world = hv_closing_in(scenario)
    ctrl = make_tgld_arm("tgld")
    margins = []
    for trust in (0.0, 0.25, 0.5, 0.75, 1.0):
        gi, ev = _evaluate(ctrl, world, scenario, trust)
        margins.append(ev.lag_margin_m[gi, ctrl._change])
    for lo, hi in zip(margins, margins[1:], strict=False):
        assert np.all(hi >= lo - 1e-9)
    assert np.all(margins[-1] > margins[0] + 1.0)


def test_high_trust_accepts_a_gap_in_front_of_the_hv_that_low_trust_refuses(scenario, rng):
    world = hv_closing_in(scenario)
    state = TgldState(blinker_on_t_s=-5.0)

    def decide(params: TgldParams, trust: float):
        ctrl = make_tgld_arm("tgld", params)
        return ctrl.decide(decision_context(world, scenario, trust), state, rng)[0].record

    lo, hi = decide(TgldParams(), 0.1), decide(TgldParams(), 0.9)
    assert hi.lane_change and hi.chosen_gap == "AV2|HV1"
    assert not lo.lane_change and "predicted margin" in lo.override
    # The fixed rule (a lag that keeps its speed) refuses the same gap at both trust levels.
    fixed = TgldParams(predicted_lag_check=False)
    for trust in (0.1, 0.9):
        rec = decide(fixed, trust)
        # The fixed rule asks for a lag gap of 4 + 0.8 * 14 + 2 * 2.5 = 20.2 m; the bumper gap is 17.2 m.
        assert not rec.lane_change and "lag gap 17.2 m < 20.2 m" in rec.override


# -- Round 4 (registration 3): the HV's cooperation answers the SV's lane change only -------------
# Round 4's model, pinned: since round 6 (registration 5) the shipped defaults are eq. (1)'s HV term
# as printed and the mixture for every action (tests/tgld/test_controller_round6.py).
ROUND4 = TgldParams(hv_coop_on="lane_change", coalition_value="hv_disagreement")


def test_the_hv_yields_to_a_lane_change_not_to_a_keep_action(scenario):
    # docs/controller.md, "Round 4": to a keep action the SV stays out of the HV's lane, so the
    # predicted response is the non-participant's at every p_j; to "left" it is the mixture.
    world = hv_closing_in(scenario)
    ctrl = make_tgld_arm("tgld", ROUND4)
    n = ctrl._n_acc
    gi, lo = _evaluate(ctrl, world, scenario, 0.1)
    _, hi = _evaluate(ctrl, world, scenario, 0.9)
    _, none = _evaluate(make_tgld_controller(False, ROUND4), world, scenario, 0.9)
    assert np.allclose(lo.probs[gi, :n], hi.probs[gi, :n])
    assert np.allclose(hi.probs[gi, :n], none.probs[gi, :n])
    assert not np.allclose(lo.probs[gi, n:], hi.probs[gi, n:])
    # Registration 2's model credits a keep action with the cooperating HV's yield.
    old = make_tgld_arm("tgld", replace(ROUND4, hv_coop_on="any_action"))
    _, old_lo = _evaluate(old, world, scenario, 0.1)
    _, old_hi = _evaluate(old, world, scenario, 0.9)
    assert not np.allclose(old_lo.probs[gi, :n], old_hi.probs[gi, :n])


def test_trust_favours_the_lane_change_over_waiting_in_the_hv_gap(scenario):
    # Cause 3 of registration 2: keeping gained value with p_j, so high trust made the SV wait.
    # Now the keep actions' value does not depend on p_j (no trust reward: the reward's observer
    # looks across actions), and the lead of the best "left" over the best keep grows with p_j.
    world = hv_closing_in(scenario)

    def lead_of_left(params: TgldParams, trust: float) -> tuple[float, np.ndarray]:
        ctrl = make_tgld_arm("tgld_no_reward", params)
        gi, ev = _evaluate(ctrl, world, scenario, trust)
        v = ev.value[gi]
        return float(np.max(v[ctrl._change]) - np.max(v[~ctrl._change])), v[~ctrl._change]

    new = [lead_of_left(ROUND4, p) for p in (0.1, 0.5, 0.9)]
    for (_, keep_a), (_, keep_b) in zip(new, new[1:], strict=False):
        assert np.allclose(keep_a, keep_b)
    assert new[0][0] < new[1][0] < new[2][0]
    old = [lead_of_left(replace(ROUND4, hv_coop_on="any_action"), p)[0] for p in (0.1, 0.9)]
    assert old[1] < old[0]
