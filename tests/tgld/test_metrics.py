"""Trial metrics against hand-computed trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tgld.metrics import Track, thw_series_s, trial_metrics


def _tracks():
    # Five samples at 1 s. SV merges ahead of the HV; both 4 m long.
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    sv = Track(
        x_m=np.array([10.0, 25.0, 40.0, 54.0, 68.0]),
        y_m=np.array([0.0, 0.0, 1.75, 3.5, 3.5]),
        speed_mps=np.array([15.0, 15.0, 15.0, 14.0, 14.0]),
        jerk_mps3=np.array([0.0, 0.5, -1.5, 0.2, 0.0]),
        length_m=4.0,
    )
    hv = Track(
        x_m=np.array([0.0, 12.0, 24.0, 36.0, 48.0]),
        y_m=np.array([3.5, 3.5, 3.5, 3.5, 3.5]),
        speed_mps=np.array([12.0, 12.0, 12.0, 12.0, 10.0]),
        jerk_mps3=np.array([0.0, -2.0, 0.3, 0.0, 0.0]),
        length_m=4.0,
    )
    return t, sv, hv


def test_thw_is_gap_over_follower_speed():
    t, sv, hv = _tracks()
    # HV behind at every sample: gaps 10-4=6, 13-4=9, 16-4=12, 18-4=14, 20-4=16 over v_HV.
    assert thw_series_s(sv, hv) == pytest.approx([6 / 12, 9 / 12, 12 / 12, 14 / 12, 16 / 10])


def test_metrics_by_hand():
    t, sv, hv = _tracks()
    shared = np.array([False, False, True, True, True])  # the SV enters lane 1 at t = 2 s
    m = trial_metrics(
        t,
        sv,
        hv,
        shared_lane=shared,
        blinker_on_t_s=1.0,
        lane_change_t_s=2.0,
        merge_t_s=3.0,
        merge_x_m=54.0,
        merge_start_m=20.0,
        gap_taken="AV2|HV1",
        collision=False,
    )
    # Interaction window t in [1, 4]: samples 1..4.
    assert m.min_thw_from_blinker_s == pytest.approx(1.0)  # shared samples 2..4: 12/12, 14/12, 16/10
    assert m.min_distance_from_blinker_m == pytest.approx(math.hypot(13, 3.5))
    # Lane-change window t in [2, 3] (lane change start to merge): samples 2 and 3.
    assert m.min_thw_s == pytest.approx(1.0)  # 12/12, 14/12
    assert m.min_distance_m == pytest.approx(math.hypot(16, 1.75))  # not the 13.5 m at the blinker
    assert (m.lane_change_start_s, m.lane_change_end_s) == (2.0, 3.0)
    assert m.avg_speed_sv_mps == pytest.approx((15 + 15 + 14 + 14) / 4)
    assert m.avg_speed_hv_mps == pytest.approx((12 + 12 + 12 + 10) / 4)
    assert m.max_jerk_sv_mps3 == pytest.approx(1.5)
    assert m.max_jerk_hv_mps3 == pytest.approx(2.0)
    assert m.merge_completed and m.merge_time_s == 3.0
    assert m.intention_to_merge_s == pytest.approx(2.0)
    assert m.merge_position_m == pytest.approx(34.0)
    assert m.gap_taken == "AV2|HV1"
    assert (m.window_start_s, m.window_end_s) == (1.0, 4.0)


def test_no_merge_and_no_shared_lane():
    t, sv, hv = _tracks()
    m = trial_metrics(
        t,
        sv,
        hv,
        shared_lane=np.zeros(5, dtype=bool),
        blinker_on_t_s=None,
        lane_change_t_s=None,
        merge_t_s=None,
        merge_x_m=None,
        merge_start_m=20.0,
        gap_taken="x",
        collision=True,
    )
    # No lane change: the lane-change window is empty, both minima are inf (min over nothing).
    assert math.isinf(m.min_thw_s) and math.isinf(m.min_distance_m)
    assert math.isnan(m.lane_change_start_s) and math.isnan(m.lane_change_end_s)
    assert math.isinf(m.min_thw_from_blinker_s)  # never in a shared lane
    assert m.min_distance_from_blinker_m == pytest.approx(min(np.hypot(sv.x_m - hv.x_m, sv.y_m - hv.y_m)))
    assert not m.merge_completed and math.isnan(m.merge_time_s) and m.gap_taken == ""
    assert m.collision
    assert m.avg_speed_hv_mps == pytest.approx(np.mean(hv.speed_mps))  # whole trial without a blinker


def test_lane_change_window_is_the_lane_change_not_the_blinker():
    """Sec. III-C: safety "during lane changes". A late lane change gives the HV time to open the gap."""
    t, sv, hv = _tracks()
    kw = dict(
        shared_lane=np.array([False, False, True, True, True]),
        blinker_on_t_s=0.0,
        merge_x_m=68.0,
        merge_start_m=20.0,
        gap_taken="AV2|HV1",
        collision=False,
    )
    m = trial_metrics(t, sv, hv, lane_change_t_s=3.0, merge_t_s=4.0, **kw)
    assert m.min_thw_s == pytest.approx(14 / 12)  # samples 3, 4: 14/12, 16/10
    assert m.min_distance_m == pytest.approx(18.0)
    assert m.min_thw_from_blinker_s == pytest.approx(1.0)
    assert m.min_distance_from_blinker_m == pytest.approx(math.hypot(10, 3.5))  # sample 0, at the blinker
    # A lane change that never completes runs to the end of the trial.
    n = trial_metrics(t, sv, hv, lane_change_t_s=3.0, merge_t_s=None, **kw)
    assert (n.min_thw_s, n.min_distance_m) == (m.min_thw_s, m.min_distance_m)
    assert (n.lane_change_start_s, n.lane_change_end_s) == (3.0, 4.0)


def test_first_lane_change_start_is_the_svs_first():
    from tgld.episode import Event
    from tgld.metrics import first_lane_change_t_s

    ev = [
        Event(0.0, "start"),
        Event(1.0, "lane_change_start", "HV1", "1->2"),
        Event(2.0, "lane_change_start", "SV", "0->1"),
        Event(3.0, "lane_change_abort", "SV", "back to 0"),
        Event(5.0, "lane_change_start", "SV", "0->1"),
    ]
    assert first_lane_change_t_s(ev, "SV") == 2.0
    assert first_lane_change_t_s(ev[:2], "SV") is None


def test_stopped_follower_has_infinite_thw():
    t, sv, hv = _tracks()
    hv0 = Track(hv.x_m, hv.y_m, np.zeros(5), hv.jerk_mps3, 4.0)
    assert np.all(np.isinf(thw_series_s(sv, hv0)))


def test_jerk_metrics_by_hand():
    t, sv, hv = _tracks()
    kw = dict(
        shared_lane=np.ones(5, dtype=bool),
        blinker_on_t_s=1.0,
        lane_change_t_s=2.0,
        merge_t_s=3.0,
        merge_x_m=54.0,
        merge_start_m=20.0,
        gap_taken="AV2|HV1",
        collision=False,
    )
    # Window samples 1..4: SV jerks 0.5, -1.5, 0.2, 0.0.
    m = trial_metrics(t, sv, hv, jerk_limit_mps3=1.5, **kw)
    assert m.rms_jerk_sv_mps3 == pytest.approx(math.sqrt((0.25 + 2.25 + 0.04 + 0.0) / 4))
    assert m.limiter_share_sv == pytest.approx(0.25)  # one of four samples at the 1.5 m/s^3 limiter
    assert m.max_stop_jerk_sv_mps3 == 0.0  # never below 0.5 m/s
    slow = Track(sv.x_m, sv.y_m, np.array([15.0, 15.0, 0.4, 0.2, 14.0]), sv.jerk_mps3, sv.length_m)
    assert trial_metrics(t, slow, hv, **kw).max_stop_jerk_sv_mps3 == pytest.approx(1.5)
    assert trial_metrics(t, sv, hv, **kw).limiter_share_sv == 0.0  # the default 2.5 m/s^3 limiter
