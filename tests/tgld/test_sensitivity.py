"""tgld.sensitivity: the registered sensitivity figures from paired trials (constructed inputs)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tgld.sensitivity import SensitivityTrial, markdown_table, sensitivity_figures

LIMITER = 2.5


def _trial(gap: str = "AV2|HV1", speed: float = 14.0, **kw: float | bool) -> SensitivityTrial:
    base: dict[str, float | bool] = {
        "collision": False,
        "timeout": False,
        "max_jerk_sv_mps3": 2.0,
        "max_stop_jerk_sv_mps3": 0.0,
        "merge_time_s": 12.0,
    }
    base.update(kw)
    return SensitivityTrial(gap, speed, **base)  # type: ignore[arg-type]


def test_gap_changes_speed_and_targets_are_counted_per_pair():
    low = [_trial("AV3|-", 10.0 + 0.01 * i) for i in range(10)] + [_trial("AV2|HV1", 14.0) for _ in range(10)]
    high = [_trial("AV2|HV1", 14.0 + 0.01 * i) for i in range(10)] + [_trial("AV2|HV1", 14.0) for _ in range(10)]
    fig = sensitivity_figures(low, high, LIMITER)
    assert fig.n_pairs == 20 and fig.gap_differs == 10 and fig.gap_differs_share == 0.5
    assert fig.low.gaps == {"AV3|-": 10, "AV2|HV1": 10} and fig.high.gaps == {"AV2|HV1": 20}
    assert fig.n_faster == 10 and fig.n_slower == 0
    assert fig.speed_diff_mean_mps == pytest.approx(2.0)
    assert fig.speed_p_one_sided < 0.01
    assert all(fig.targets_met().values())


def test_slower_at_high_trust_fails_the_one_sided_test_and_jerk_at_the_limiter_counts_against():
    low = [_trial(speed=14.0 + 0.1 * i) for i in range(12)]
    high = [_trial(speed=13.0 + 0.1 * i, max_jerk_sv_mps3=LIMITER) for i in range(12)]
    fig = sensitivity_figures(low, high, LIMITER)
    assert fig.speed_p_one_sided > 0.99
    assert fig.high.jerk_below_limiter_share == 0.0 and fig.low.jerk_below_limiter_share == 1.0
    met = fig.targets_met()
    assert not met["SV faster"] and not met["jerk below the limiter"] and not met["gap differs"]


def test_identical_levels_have_no_defined_test_and_collisions_and_stops_are_reported():
    trials = [_trial(collision=i == 0, max_stop_jerk_sv_mps3=6.0 if i == 1 else 0.0) for i in range(5)]
    fig = sensitivity_figures(trials, trials, LIMITER)
    assert math.isnan(fig.speed_p_one_sided)
    met = fig.targets_met()
    assert not met["SV faster"] and not met["no collision"] and not met["stop jerk"]
    assert fig.low.collisions == 1 and fig.low.stop_jerk_max_mps3 == 6.0


def test_merge_time_pairs_only_trials_merged_at_both_levels():
    low = [_trial(merge_time_s=10.0), _trial(merge_time_s=math.nan), _trial(merge_time_s=12.0)]
    high = [_trial(merge_time_s=9.0), _trial(merge_time_s=8.0), _trial(merge_time_s=14.0)]
    fig = sensitivity_figures(low, high, LIMITER)
    assert fig.merge_pairs == 2 and fig.merge_earlier == 1 and fig.merge_later == 1
    assert fig.merge_diff_mean_s == pytest.approx(0.5)
    assert "2 pairs" in markdown_table(fig, 0.1, 0.9)


def test_unpaired_levels_are_refused():
    with pytest.raises(ValueError, match="pair trial by trial"):
        sensitivity_figures([_trial()], [_trial(), _trial()], LIMITER)
    with pytest.raises(ValueError):
        sensitivity_figures([], [], LIMITER)


@given(st.lists(st.tuples(st.sampled_from(["a", "b", "c"]), st.sampled_from(["a", "b", "c"])), min_size=1, max_size=40))
def test_the_gap_count_is_the_number_of_differing_pairs(pairs: list[tuple[str, str]]):
    fig = sensitivity_figures([_trial(a) for a, _ in pairs], [_trial(b) for _, b in pairs], LIMITER)
    assert fig.gap_differs == sum(a != b for a, b in pairs)
    assert sum(fig.low.gaps.values()) == sum(fig.high.gaps.values()) == len(pairs)
