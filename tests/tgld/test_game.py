"""The coalition game, eqs. (1)-(3), and its two-vehicle sub-games."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tgld.game import (
    check_agreement,
    coalition_value,
    cooperative,
    group_rational,
    individually_rational,
    stackelberg,
    trust_weighted_response,
)
from tgld.payoffs import logit_probs

unit = st.floats(min_value=0.0, max_value=1.0)
pay = st.floats(min_value=-10.0, max_value=10.0)


def test_eq1_by_hand():
    # Two AVs with 1.0 and 2.0, an HV with payoff 4.0 at trust 0.25.
    assert coalition_value([1.0, 2.0], [4.0], [0.25]) == pytest.approx(4.0)
    assert coalition_value([1.0]) == pytest.approx(1.0)


def test_eq1_refuses_trust_outside_unit_interval():
    with pytest.raises(ValueError):
        coalition_value([1.0], [1.0], [1.5])


@given(pay, pay, unit, unit)
def test_raising_trust_never_lowers_the_hv_weight(u_av, u_hv, p1, p2):
    lo, hi = sorted((p1, p2))
    # The HV's weight in v(Omega) is dv/du_hv: never lower at the higher trust.
    eps = 1.0
    w_lo = coalition_value([u_av], [u_hv + eps], [lo]) - coalition_value([u_av], [u_hv], [lo])
    w_hi = coalition_value([u_av], [u_hv + eps], [hi]) - coalition_value([u_av], [u_hv], [hi])
    assert w_hi >= w_lo - 1e-9


def test_eq2_and_eq3_by_hand():
    assert individually_rational([2.0, 1.0], [1.5, 1.0])
    assert not individually_rational([2.0, 0.9], [1.5, 1.0])
    assert group_rational([2.0, 1.0], 3.0)
    assert not group_rational([2.0, 1.0], 3.5)


@given(pay, pay, st.floats(min_value=0.01, max_value=5.0))
def test_an_agreement_breaking_individual_rationality_is_refused(u1, u2, short):
    standalone = (u1 + short, u2 - 20.0)  # member 0 would do better outside
    chk = check_agreement((u1, u2), standalone, u1 + u2)
    assert not chk.accepted
    assert "individual rationality" in chk.reason


def test_an_agreement_that_does_not_share_out_v_is_refused():
    chk = check_agreement((1.0, 1.0), (0.0, 0.0), 3.0)
    assert not chk.accepted and "group rationality" in chk.reason
    assert check_agreement((1.0, 2.0), (0.5, 2.0), 3.0).accepted


def test_stackelberg_by_hand():
    # One SV action, two HV responses with payoffs 0 and ln 3 at beta = 1: P = (1/4, 3/4).
    u_fv = np.array([[0.0, np.log(3.0)]])
    u_sv = np.array([[4.0, 8.0]])
    sol = stackelberg(u_sv, u_fv, beta=1.0, p_j=0.5, u_fv_ref=0.0)
    assert sol.probs[0] == pytest.approx([0.25, 0.75])
    assert sol.e_u_sv[0] == pytest.approx(7.0)
    assert sol.value[0] == pytest.approx(7.0 + 0.5 * 0.75 * np.log(3.0))


@given(
    st.lists(st.lists(pay, min_size=3, max_size=3), min_size=2, max_size=4),
    st.floats(min_value=0.01, max_value=10.0),
    unit,
)
def test_stackelberg_response_distributions_sum_to_one(rows, beta, p_j):
    u = np.array(rows)
    sol = stackelberg(u, -u, beta, p_j)
    assert sol.probs.sum(axis=-1) == pytest.approx(np.ones(len(rows)))


def test_cooperative_refuses_the_best_joint_action_when_it_breaks_individual_rationality():
    # SV actions x partner actions. Without agreement the SV leads: the partner best-responds
    # (column of max u_av per row); disagreement = row 0 / col 0: (3, 3).
    u_sv = np.array([[3.0, 0.0], [0.0, 10.0]])
    u_av = np.array([[3.0, 1.0], [2.0, 0.5]])
    sol = cooperative(u_sv, u_av)
    assert sol.disagreement == (3.0, 3.0)
    # (1, 1) has the largest sum (10.5) but leaves the partner at 0.5 < 3: refused.
    assert sol.unconstrained_refused
    assert sol.response[1] != 1 or not sol.agreed[1]
    assert sol.agreed[0] and sol.response[0] == 0
    assert sol.value[0] == pytest.approx(6.0)


def test_cooperative_accepts_a_mutually_better_joint_action():
    # The partner's best response to SV action 1 is col 0, worth (1, 4); the agreement col 1 is (5, 3.5).
    u_sv = np.array([[2.0, 2.0], [1.0, 5.0]])
    u_av = np.array([[3.0, 1.0], [4.0, 3.5]])
    sol = cooperative(u_sv, u_av)
    assert sol.disagreement == (2.0, 3.0)
    assert sol.agreed[1] and sol.response[1] == 1
    assert not sol.unconstrained_refused
    chk = check_agreement((u_sv[1, 1], u_av[1, 1]), sol.disagreement, u_sv[1, 1] + u_av[1, 1])
    assert chk.accepted


def test_cooperative_respects_infeasible_joint_actions():
    u_sv = np.array([[1.0, 9.0], [0.0, 0.0]])
    u_av = np.array([[1.0, 9.0], [0.0, 0.0]])
    feas = np.array([[True, False], [True, True]])
    sol = cooperative(u_sv, u_av, feas)
    assert sol.response[0] == 0


@given(st.lists(st.lists(pay, min_size=3, max_size=3), min_size=2, max_size=5))
def test_every_cooperative_agreement_is_individually_rational(rows):
    u_sv = np.array(rows)
    u_av = np.roll(u_sv, 1, axis=1) * 0.7 - 0.3
    sol = cooperative(u_sv, u_av)
    d_sv, d_av = sol.disagreement
    for a in np.flatnonzero(sol.agreed):
        assert sol.u_sv[a] >= d_sv - 1e-9 and sol.u_av[a] >= d_av - 1e-9


# -- the trust-weighted mixture of the HV's response ------------------------------------------

payoff_tables = st.lists(st.lists(pay, min_size=2, max_size=5), min_size=1, max_size=4).filter(
    lambda rows: len({len(r) for r in rows}) == 1
)


@given(payoff_tables, payoff_tables, unit, st.floats(min_value=0.01, max_value=2.0))
def test_mixture_is_a_distribution_between_its_components(u_fv, u_sv, p_j, beta):
    u_fv = np.array(u_fv)
    u_sv = np.resize(np.array(u_sv), u_fv.shape)
    probs = trust_weighted_response(u_fv, u_sv, beta, p_j)
    assert probs.shape == u_fv.shape
    assert np.all(probs >= 0.0)
    assert np.sum(probs, axis=-1) == pytest.approx(np.ones(u_fv.shape[0]))
    selfish = trust_weighted_response(u_fv, u_sv, beta, 0.0)
    coop = trust_weighted_response(u_fv, u_sv, beta, 1.0)
    assert selfish == pytest.approx(logit_probs(u_fv, beta))  # p_j = 0: the non-cooperative eq. (6)
    assert coop == pytest.approx(logit_probs(u_fv + u_sv, beta))  # p_j = 1: the coalition's best
    assert probs == pytest.approx(p_j * coop + (1.0 - p_j) * selfish)


def test_mixture_refuses_trust_outside_unit_interval():
    with pytest.raises(ValueError):
        trust_weighted_response(np.zeros(3), np.zeros(3), 0.1, 1.5)


def test_trust_makes_a_yielding_response_likelier_and_raises_the_sv_expectation():
    # One SV action, two HV responses: "keep" (better for the HV) and "yield" (better for the SV).
    u_fv = np.array([[1.0, 0.8]])
    u_sv = np.array([[0.0, 1.0]])
    lo = stackelberg(u_sv, u_fv, 0.1, 0.1, p_response=0.1)
    hi = stackelberg(u_sv, u_fv, 0.1, 0.9, p_response=0.9)
    assert hi.probs[0, 1] > lo.probs[0, 1]
    assert hi.e_u_sv[0] > lo.e_u_sv[0]
    # Without trust in the response, p_j only weighs the HV's payoff (the old eq. 1 term).
    base = stackelberg(u_sv, u_fv, 0.1, 0.0)
    assert base.probs == pytest.approx(logit_probs(u_fv, 0.1))
