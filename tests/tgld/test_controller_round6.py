"""Round 6 of the controller: the options of eq. (1) and of the HV's answer to the signalled intention.

docs/controller.md, "Round 6". Each option's old value is checked to give the old behaviour, and the
new value the documented one, in a constructed state (the HV 22 m behind the SV, AV3 behind it).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.tgld.hv_gap_state import evaluate, hv_closing_in
from tests.tgld.make_golden_decisions import GOLDEN_PARAMS
from tgld.controllers.tgld import (
    KIND_AV,
    KIND_HV,
    SubGameEvaluation,
    TgldParams,
    make_tgld_arm,
)
from tgld.scenario import Scenario, load_scenario
from tgld.sim import World


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario()


def _world(scenario: Scenario) -> World:
    """The shared state with AV3 40 m behind the HV."""
    return hv_closing_in(scenario, av3_x_m=98.0)


def _gap(ev: SubGameEvaluation, kind: int) -> int:
    (gi,) = np.flatnonzero(ev.kinds == kind)
    return int(gi)


def test_the_golden_record_pins_the_round_4_model():
    # The record stays valid whatever the shipped defaults are.
    assert GOLDEN_PARAMS.coalition_value == "hv_disagreement"
    assert GOLDEN_PARAMS.hv_coop_on == "lane_change"
    assert GOLDEN_PARAMS.hv_noncoop == "non_participant"


def test_the_shipped_defaults_are_registration_5s_model():
    p = TgldParams()
    assert (p.coalition_value, p.hv_coop_on, p.trust1_response) == ("as_printed_hv", "any_action", "mixture")


def test_with_the_shipped_model_trust_raises_the_hv_gaps_keep_values(scenario):
    # Registration 5's model: p_j reaches the HV gap's keep candidates (the cooperative component
    # answers them, and eq. 1 weighs the HV's payoff by p_j), so a trusted HV makes its gap worth more
    # before any lane change is possible. Round 4's model leaves them unchanged (test below).
    world = _world(scenario)
    ctrl = make_tgld_arm("tgld_no_reward")
    keep = ~ctrl._change
    lo, hi = evaluate(ctrl, world, scenario, 0.1), evaluate(ctrl, world, scenario, 0.9)
    gi = _gap(lo, KIND_HV)
    assert np.all(hi.value[gi, keep] - lo.value[gi, keep] > 0.3)


def test_eq1_as_printed_raises_every_hv_gap_candidate_by_the_weighted_hv_payoff(scenario):
    # v = E[U_SV] + p_j E[U_HV] for every candidate of the HV's gap, keep included. Without the
    # trust reward (whose observer looks across actions), a keep action's response does not depend
    # on p_j (hv_coop_on = "lane_change"), so its value rises by exactly (0.9 - 0.1) E[U_HV].
    world = _world(scenario)
    ctrl = make_tgld_arm("tgld_no_reward", TgldParams(coalition_value="as_printed", hv_coop_on="lane_change"))
    keep = ~ctrl._change
    lo, hi = evaluate(ctrl, world, scenario, 0.1), evaluate(ctrl, world, scenario, 0.9)
    gi = _gap(lo, KIND_HV)
    assert np.allclose(lo.e_u_fv[gi, keep], hi.e_u_fv[gi, keep])
    rise = hi.value[gi, keep] - lo.value[gi, keep]
    assert np.allclose(rise, 0.8 * hi.e_u_fv[gi, keep])
    assert np.all(rise > 0.3)  # an HV payoff of eq. (4) is O(1): the rise is not a rounding
    # Every candidate's value is the printed sum, to float precision.
    ok = np.isfinite(hi.value[gi])
    assert np.allclose(hi.value[gi, ok], hi.e_u_sv[gi, ok] + 0.9 * hi.e_u_fv[gi, ok])


def test_the_old_eq1_keeps_the_hv_gap_keep_values_independent_of_trust(scenario):
    world = _world(scenario)
    for params in (TgldParams(coalition_value="hv_disagreement", hv_coop_on="lane_change"), GOLDEN_PARAMS):
        ctrl = make_tgld_arm("tgld_no_reward", params)
        keep = ~ctrl._change
        lo, hi = evaluate(ctrl, world, scenario, 0.1), evaluate(ctrl, world, scenario, 0.9)
        gi = _gap(lo, KIND_HV)
        assert np.allclose(lo.value[gi, keep], hi.value[gi, keep])


def test_eq1_as_printed_at_no_trust_counts_no_hv_payoff(scenario):
    # The baseline (p_j = 0) still means "no trust": the HV's gap is valued by E[U_SV] alone.
    world = _world(scenario)
    base = make_tgld_arm("baseline", TgldParams(coalition_value="as_printed"))
    ev = evaluate(base, world, scenario, 0.9)
    gi = _gap(ev, KIND_HV)
    ok = np.isfinite(ev.value[gi])
    assert ev.p_j_coalition == 0.0
    assert np.array_equal(ev.value[gi, ok], ev.e_u_sv[gi, ok])


def test_the_av_gap_reference_of_each_eq1_option(scenario):
    world = _world(scenario)
    evs = {
        form: evaluate(make_tgld_arm("tgld", TgldParams(coalition_value=form)), world, scenario, 0.5)
        for form in ("hv_disagreement", "as_printed", "as_printed_hv")
    }
    gi = _gap(evs["as_printed"], KIND_AV)
    ref_av = evs["hv_disagreement"].coop[gi].u_av_ref
    for form, ev in evs.items():
        ok = np.isfinite(ev.value[gi])
        want = ev.e_u_sv[gi, ok] + ev.e_u_fv[gi, ok] - (0.0 if form == "as_printed" else ref_av)
        assert np.allclose(ev.value[gi, ok], want), form
    assert ref_av > 0.5  # the as-printed AV term is larger by the AV's whole status-quo payoff


def test_the_hv_answers_the_signalled_intention_only_once_the_blinker_is_on(scenario):
    world = _world(scenario)
    ctrl = make_tgld_arm("tgld", TgldParams(hv_coop_on="signalled"))
    old = make_tgld_arm("tgld", TgldParams())
    n = ctrl._n_acc
    gi = _gap(evaluate(ctrl, world, scenario, 0.1), KIND_HV)
    # Before the blinker: the keep actions' predicted response does not depend on p_j (round 4).
    lo, hi = (evaluate(ctrl, world, scenario, p, signalled=False) for p in (0.1, 0.9))
    assert np.allclose(lo.probs[gi, :n], hi.probs[gi, :n])
    # With the blinker on: the cooperative component answers keep actions too.
    slo, shi = (evaluate(ctrl, world, scenario, p, signalled=True) for p in (0.1, 0.9))
    assert not np.allclose(slo.probs[gi, :n], shi.probs[gi, :n])
    any_action = evaluate(make_tgld_arm("tgld", TgldParams(hv_coop_on="any_action")), world, scenario, 0.9)
    assert np.allclose(shi.probs[gi], any_action.probs[gi])
    # The default ignores the blinker: its keep responses are the same with and without it.
    olo, ohi = (evaluate(old, world, scenario, 0.9, signalled=s) for s in (False, True))
    assert np.array_equal(olo.probs, ohi.probs)


def test_u_trust1_as_the_paper_models_it_does_not_fall_with_trust(scenario):
    # "assuming rational behavior guided by their payoff function U_FV" (eq. 6): the HV's logit
    # response to its own payoff, whatever p_j; the default scores the trust-weighted mixture, in
    # which a trusting HV brakes hard for the SV's lane change (an impact), so U_trust,1 falls.
    world = _world(scenario)
    paper = make_tgld_arm("tgld", TgldParams(trust1_response="payoff_fv"))
    mixture = make_tgld_arm("tgld", TgldParams())
    change = paper._change
    lo, hi = (evaluate(paper, world, scenario, p) for p in (0.1, 0.9))
    gi = _gap(lo, KIND_HV)
    assert np.array_equal(lo.u_trust1, hi.u_trust1)
    mlo, mhi = (evaluate(mixture, world, scenario, p) for p in (0.1, 0.9))
    assert np.all(mhi.u_trust1[gi, change] <= mlo.u_trust1[gi, change] + 1e-12)
    assert np.any(mhi.u_trust1[gi, change] < mlo.u_trust1[gi, change] - 1e-3)
    # The other gaps keep the HV's status-quo response under both options.
    other = np.arange(lo.kinds.size) != gi
    assert np.array_equal(lo.u_trust1[other], mlo.u_trust1[other])
