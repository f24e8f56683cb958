"""Payoffs of eqs. (4)-(8): hand-computed cases and properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tgld.errors import ParameterError
from tgld.payoffs import (
    HvWeights,
    Normalisation,
    SvWeights,
    hv_payoff,
    logit_probs,
    predictability_gap,
    style_weights,
    sv_payoff,
    trust_1,
    trust_2,
    trust_reward,
    u_comfort,
    u_efficiency,
    u_safe,
)

NORM = Normalisation()
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


def test_normalised_parts_by_hand():
    assert u_safe(0.75, NORM) == pytest.approx(0.5)  # 0.75 s / 1.5 s
    assert u_safe(3.0, NORM) == 1.0
    assert u_safe(-4.0, NORM) == -1.0
    assert u_comfort(-1.0, NORM) == pytest.approx(0.75)  # 1 - 1/4
    assert u_comfort(9.0, NORM) == 0.0
    assert u_efficiency(12.0, 15.0) == pytest.approx(0.8)  # 1 - 3/15
    assert u_efficiency(40.0, 15.0) == 0.0


def test_eq4_weights_match_the_literature_table():
    w = HvWeights(1.0, 1.0, 1.0)
    for gamma, expected in ((0.3, (0.7, 0.3, 0.6)), (0.5, (0.5, 0.5, 1.0)), (0.7, (0.3, 0.7, 0.6))):
        assert style_weights(gamma, w) == pytest.approx(expected)


def test_eq4_hand_computed():
    # gamma = 0.3 with the default lambdas (2, 0.5, 0.5): 0.7*2*0.5 + 0.3*0.5*0.8 + 0.6*0.5*0.75.
    u = hv_payoff(0.3, 0.5, 0.8, 0.75, HvWeights())
    assert u == pytest.approx(0.7 + 0.12 + 0.225)


def test_gamma_outside_unit_interval_is_refused():
    with pytest.raises(ParameterError):
        style_weights(1.2, HvWeights())


@given(st.floats(min_value=0.0, max_value=1.0))
def test_comfort_weight_peaks_at_one_half(gamma):
    w = HvWeights(1.0, 1.0, 1.0)
    assert style_weights(gamma, w)[2] <= style_weights(0.5, w)[2] + 1e-12


def test_eq6_logit_by_hand():
    p = logit_probs(np.array([0.0, math.log(3.0)]), beta=1.0)
    assert p == pytest.approx([0.25, 0.75])


@given(st.lists(finite, min_size=1, max_size=12), st.floats(min_value=1e-4, max_value=100.0))
def test_logit_probabilities_sum_to_one(u, beta):
    p = logit_probs(np.array(u), beta)
    assert np.all(np.isfinite(p)) and np.all(p >= 0.0)
    assert p.sum() == pytest.approx(1.0)


def test_logit_is_stable_at_huge_payoffs_and_tiny_beta():
    with np.errstate(over="raise", invalid="raise"):
        p = logit_probs(np.array([1e300, 1e300 - 1e290, -1e300]), beta=0.01)
    assert p.sum() == pytest.approx(1.0)
    assert p[0] > 0.5


def test_logit_infeasible_entries_get_zero_and_all_infeasible_is_uniform():
    p = logit_probs(np.array([-np.inf, 0.0, 0.0]), 0.1)
    assert p == pytest.approx([0.0, 0.5, 0.5])
    assert logit_probs(np.full(4, -np.inf), 0.1) == pytest.approx([0.25] * 4)


def test_logit_rows_along_axis():
    p = logit_probs(np.array([[0.0, 0.0], [0.0, 1e3]]), 1.0, axis=-1)
    assert p.sum(axis=-1) == pytest.approx([1.0, 1.0])
    assert p[0] == pytest.approx([0.5, 0.5])


def test_eq6_favourable_probability():
    probs = np.array([0.1, 0.2, 0.3, 0.4])
    assert trust_1(probs, np.array([False, True, True, True])) == pytest.approx(0.9)


def test_eq7_first_minus_second_by_hand():
    probs = np.array([0.1, 0.6, 0.3])
    assert predictability_gap(probs) == pytest.approx(0.3)
    assert trust_2(probs) == pytest.approx([0.1 - 0.6, 0.6 - 0.3, 0.3 - 0.6])


def test_eq7_ties_give_zero_for_the_tied_leaders():
    assert trust_2(np.array([0.4, 0.4, 0.2])) == pytest.approx([0.0, 0.0, -0.2])


@given(st.lists(st.floats(min_value=-50, max_value=50), min_size=2, max_size=10))
def test_trust2_of_the_most_likely_action_is_eq7(u):
    p = logit_probs(np.array(u), 1.0)
    t2 = trust_2(p)
    assert np.max(t2) == pytest.approx(predictability_gap(p), abs=1e-12)
    assert np.all(t2 >= -1.0 - 1e-12) and np.all(t2 <= 1.0 + 1e-12)


def test_eq5_and_eq8_by_hand():
    w = SvWeights(k_safe=2.0, k_eff=1.0, k_com=0.5, k_trust=1.0, xi_1=0.5, xi_2=0.5)
    ut = trust_reward(0.8, 0.2, w)
    assert ut == pytest.approx(0.5)
    assert sv_payoff(1.0, 0.5, 0.4, ut, w) == pytest.approx(2.0 + 0.5 + 0.2 + 0.5)
    assert sv_payoff(1.0, 0.5, 0.4, ut, SvWeights(k_trust=0.0)) == pytest.approx(2.0 + 0.5 + 0.2)


# -- the fast paths of the controller's decision (issue 10, latency): the same numbers exactly --


def _logit_reference(u: np.ndarray, beta: float) -> np.ndarray:
    """The guarded logit of eq. (6) as first written (every slice through the guards)."""
    z = np.asarray(u, dtype=float) / beta
    m = np.max(z, axis=-1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    e = np.exp(z - m)
    s = np.sum(e, axis=-1, keepdims=True)
    return np.where(s > 0.0, e / np.where(s > 0.0, s, 1.0), 1.0 / z.shape[-1])


def test_logit_fast_path_gives_the_guarded_numbers_exactly() -> None:
    rng = np.random.default_rng(0)
    u = rng.normal(0.0, 2.0, (4, 10, 5))
    assert np.array_equal(logit_probs(u, 0.1), _logit_reference(u, 0.1))
    u[1, 3] = -np.inf  # a slice with no finite entry takes the guarded path: uniform
    u[2, 4, :2] = -np.inf
    got = logit_probs(u, 0.1)
    assert np.array_equal(got, _logit_reference(u, 0.1))
    assert np.allclose(got[1, 3], 0.2) and np.all(got[2, 4, :2] == 0.0)


@given(st.lists(st.floats(min_value=0.0, max_value=1.0), min_size=2, max_size=12))
def test_trust_2_of_one_distribution_equals_the_array_path(vals: list[float]) -> None:
    p = np.array(vals)
    one = trust_2(p)
    rows = trust_2(np.stack([p, p]))  # the n-d path, row by row
    assert np.array_equal(one, rows[0]) and np.array_equal(one, rows[1])


def test_trust_2_of_one_distribution_with_a_tie_at_the_top() -> None:
    got = trust_2(np.array([0.4, 0.4, 0.2]))
    assert got.tolist() == [0.0, 0.0, 0.2 - 0.4]
    assert np.array_equal(got, trust_2(np.array([[0.4, 0.4, 0.2]]))[0])


@pytest.mark.parametrize("gamma", [0.0, 0.3, 0.5, 0.7, 1.0])
def test_follower_payoffs_equal_eq_4_and_the_avs_eq_8_exactly(gamma: float) -> None:
    from tgld.payoffs import PayoffWeights, follower_payoffs

    rng = np.random.default_rng(1)
    us = rng.uniform(-1.0, 1.0, (4, 6, 5))
    ue = rng.uniform(0.0, 1.0, (4, 1, 5))
    uc = rng.uniform(0.0, 1.0, (4, 1, 5))
    w = PayoffWeights()
    u_hv, u_av = follower_payoffs(gamma, us, ue, uc, w)
    assert np.array_equal(u_hv, hv_payoff(gamma, us, ue, uc, w.hv))
    av_w = SvWeights(w.sv.k_safe, w.sv.k_eff, w.sv.k_com, 0.0)
    assert np.array_equal(u_av, sv_payoff(us, ue, uc, 0.0, av_w))
