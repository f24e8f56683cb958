"""The paired Wilcoxon signed-rank test of the analyses, with floating-point ties counted as ties.

Two arms of a deterministic simulation that reach the same bound (for example the SV's max jerk at
its 1 m/s^3 comfort bound) give values that differ in the last bits (1.0000000000000098 against
1.000000000000003), and ``scipy.stats.wilcoxon`` ranks those differences like real ones: in
registration 8's ablation 16 such differences of about 1e-14 carried a "lower max jerk" result
whose real differences (2 pairs) went the other way (docs/analysis.md, "Registration 8"). A pair
whose values differ by at most ``TIE_TOLERANCE`` in absolute value is therefore a tie, dropped as
``zero_method="wilcox"`` drops zeros. 1e-9 is far below any physical resolution of the metrics
(m, s, m/s, m/s^3) and far above the rounding of double arithmetic on them.

The ties are dropped *before* the call. ``scipy.stats.wilcoxon``'s ``method="auto"`` falls back to
its normal approximation whenever zeros are present, even when only one or two pairs differ;
without zeros it uses the exact null distribution up to 50 pairs (a permutation distribution when
|d| itself has ties) and the normal approximation above. Dropping the zeros first is the same test
(``zero_method="wilcox"`` drops them anyway), with an exact p wherever the sample is small.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import stats

TIE_TOLERANCE = 1e-9
"""Paired values this close (absolute) are a tie [the metric's unit]."""

Alternative = Literal["two-sided", "greater", "less"]


def paired_differences(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """a - b, with differences within ``TIE_TOLERANCE`` set to exactly 0 (ties)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return np.where(np.abs(d) <= TIE_TOLERANCE, 0.0, d)


def signed_rank(a: npt.ArrayLike, b: npt.ArrayLike, alternative: Alternative = "two-sided") -> tuple[float, float]:
    """(statistic, p) of the paired Wilcoxon signed-rank test of a against b, ties dropped.

    Exact for up to 50 differing pairs, the normal approximation above (module docstring).
    (nan, nan) when no pair differs by more than ``TIE_TOLERANCE`` (the test is undefined).
    """
    d = paired_differences(a, b)
    d = d[d != 0.0]
    if d.size == 0:
        return math.nan, math.nan
    w = stats.wilcoxon(d, zero_method="wilcox", alternative=alternative)
    return float(w.statistic), float(w.pvalue)


__all__ = ["TIE_TOLERANCE", "Alternative", "paired_differences", "signed_rank"]
