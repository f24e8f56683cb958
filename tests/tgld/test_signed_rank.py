"""The signed-rank test of the analyses counts floating-point ties as ties (tgld.signed_rank)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from tgld.signed_rank import TIE_TOLERANCE, paired_differences, signed_rank


def test_last_bit_differences_at_a_shared_bound_are_ties():
    # Registration 8's case: both arms at the 1 m/s^3 bound, differing in the last bits, and two
    # real differences in which the first arm is higher.
    # (Its decisive population: 16 of 36 pairs a few 1e-15 lower, 2 as much higher, 2 higher by 2.5-2.9.)
    hi, lo = 1.0 + 9.8e-15, 1.0 + 3.0e-15
    a = np.array([lo] * 16 + [hi] * 2 + [3.87, 3.45] + [1.0] * 16)
    b = np.array([hi] * 16 + [lo] * 2 + [1.0, 1.0] + [1.0] * 16)
    # Ranked as real differences, the 16 tiny negative ones make "a lower" look significant ...
    assert stats.wilcoxon(a, b, alternative="less", zero_method="wilcox").pvalue < 0.05
    # ... with ties as ties only the two real pairs remain, both with a higher.
    d = paired_differences(a, b)
    assert np.count_nonzero(d) == 2 and np.all(d[d != 0] > 0)
    _, p_less = signed_rank(a, b, "less")
    _, p_greater = signed_rank(a, b, "greater")
    assert p_less > 0.5 and p_greater < p_less


def test_no_pair_differs_beyond_the_tolerance_gives_nan():
    a = np.ones(10)
    stat, p = signed_rank(a, a + 0.5 * TIE_TOLERANCE)
    assert math.isnan(stat) and math.isnan(p)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(min_value=-50.0, max_value=50.0), min_size=6, max_size=40),
    st.sampled_from(["two-sided", "greater", "less"]),
)
def test_without_near_ties_it_is_scipys_test(values, alternative):
    rng = np.random.default_rng(len(values))
    a = np.asarray(values)
    # Differences of at least 1e-3 in size: nothing within the tolerance.
    b = a - np.where(rng.random(a.size) < 0.5, -1.0, 1.0) * (1e-3 + rng.random(a.size))
    _, p = signed_rank(a, b, alternative)
    assert p == stats.wilcoxon(a, b, alternative=alternative, zero_method="wilcox").pvalue


def test_differences_just_beyond_the_tolerance_are_ranked():
    a = np.ones(12)
    b = a - 2 * TIE_TOLERANCE  # a is higher in every pair, by twice the tolerance
    d = paired_differences(a, b)
    assert np.count_nonzero(d) == 12
    assert signed_rank(a, b, "greater")[1] < 0.01


def test_with_ties_present_a_small_sample_gets_the_exact_p():
    # 30 ties and 3 real differences: scipy's "auto" on the whole sample uses the normal
    # approximation (0.59); the exact two-sided p of 3 differences with ranks 3, 2, 1 is 6/8.
    a = np.r_[np.ones(30), [1.5, 0.7, 1.2]]
    b = np.ones(33)
    assert stats.wilcoxon(a - b, zero_method="wilcox").pvalue < 0.6
    assert signed_rank(a, b)[1] == 0.75
    # One real difference: the exact two-sided p is 1, one-sided 1/2.
    c = np.r_[np.ones(20), 2.0]
    assert signed_rank(c, np.ones(21))[1] == 1.0
    assert signed_rank(c, np.ones(21), "greater")[1] == 0.5


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(min_value=-5.0, max_value=5.0).map(lambda x: round(x, 1)), min_size=3, max_size=60),
    st.integers(min_value=0, max_value=30),
    st.sampled_from(["two-sided", "greater", "less"]),
)
def test_it_is_scipys_test_of_the_differing_pairs(diffs, n_ties, alternative):
    # Rounded differences: ties in |d| too; zeros (ties) added; up to 90 pairs (both of scipy's methods).
    d = np.r_[np.asarray(diffs), np.zeros(n_ties)]
    a = 10.0 + d
    b = np.full(d.size, 10.0)
    nz = paired_differences(a, b)
    nz = nz[nz != 0.0]
    stat, p = signed_rank(a, b, alternative)
    if nz.size == 0:
        assert math.isnan(p)
        return
    want = stats.wilcoxon(nz, zero_method="wilcox", alternative=alternative)
    assert (stat, p) == (float(want.statistic), float(want.pvalue))
    assert 0.0 <= p <= 1.0
