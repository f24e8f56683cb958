"""Physics tests of the lateral lane-change path."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tgld.road import Road
from tgld.sim import SimParams, World, step
from tgld.vehicle import (
    ROLE_AV,
    Command,
    Vehicle,
    lateral_peak_accel_mps2,
    lateral_peak_jerk_mps3,
    plan_eval,
    quintic_plan,
)


@given(st.floats(1.0, 7.0), st.floats(3.0, 6.0))
def test_rest_to_rest_quintic_stays_within_its_lateral_bounds(offset_m, duration_s):
    plan = quintic_plan(0.0, duration_s, 0.0, 0.0, 0.0, offset_m, 0, 1)
    ts = np.linspace(0.0, duration_s, 2001)
    ys, vys, ays, jys = np.array([plan_eval(plan, t) for t in ts]).T
    assert ys[0] == pytest.approx(0.0) and ys[-1] == pytest.approx(offset_m)
    assert np.all(ys >= -1e-9) and np.all(ys <= offset_m + 1e-9)  # no overshoot
    assert np.max(np.abs(ays)) <= lateral_peak_accel_mps2(offset_m, duration_s) * (1 + 1e-6)
    assert np.max(np.abs(jys)) <= lateral_peak_jerk_mps3(offset_m, duration_s) * (1 + 1e-6)
    assert np.max(np.abs(ays)) == pytest.approx(lateral_peak_accel_mps2(offset_m, duration_s), rel=1e-3)


def test_literature_example_d35_t4():
    assert lateral_peak_accel_mps2(3.5, 4.0) == pytest.approx(1.26, abs=0.01)


def test_abort_path_starts_from_the_moving_state_without_jumps():
    plan = quintic_plan(0.0, 4.0, 0.0, 0.0, 0.0, 3.5, 0, 1)
    y, vy, ay, _ = plan_eval(plan, 1.2)
    back = quintic_plan(1.2, 2.0, y, vy, ay, 0.0, 1, 0, True)
    y2, vy2, ay2, _ = plan_eval(back, 1.2)
    assert (y2, vy2, ay2) == pytest.approx((y, vy, ay))
    assert plan_eval(back, 3.2)[:3] == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_lane_change_in_the_step_respects_lateral_limits_and_ends_centred():
    road = Road()
    car = Vehicle("A", ROLE_AV, 200.0, 3.5, 15.0, 0.0, 0.0, 0.0, 1, 1, 0, 4.8, 1.9, None)
    w = World(0.0, 0, (car,), SimParams(road=road))
    dt = 1 / 60
    w = step(w, {"A": Command(accel_mps2=0.0, lane_change_to=2, lane_change_duration_s=4.0)}, dt)
    ys = [w.vehicles[0].y_m]
    for _ in range(int(4.5 / dt)):
        w = step(w, {"A": Command(accel_mps2=0.0)}, dt)
        ys.append(w.vehicles[0].y_m)
    ys = np.array(ys)
    ay = np.diff(ys, 2) / dt**2
    assert np.max(np.abs(ay)) <= lateral_peak_accel_mps2(3.5, 4.0) * 1.05
    v = w.vehicles[0]
    assert v.lane == 2 and v.plan is None and v.y_m == pytest.approx(7.0)


def test_no_lane_change_from_the_ramp_before_the_acceleration_lane():
    road = Road(merge_start_m=100.0)
    car = Vehicle("S", "sv", 50.0, 0.0, 15.0, 0.0, 0.0, 0.0, 0, 0, 0, 4.8, 1.9, None)
    w = step(World(0.0, 0, (car,), SimParams(road=road)), {"S": Command(accel_mps2=0.0, lane_change_to=1)}, 1 / 60)
    assert w.vehicles[0].plan is None
