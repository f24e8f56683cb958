"""Physics tests of the step: limits, collisions, determinism."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tgld.road import Road
from tgld.sim import (
    CONTACT_TOLERANCE_M,
    RAMP_END_ID,
    WRECK_DECEL_MPS2,
    SimParams,
    World,
    bumper_gap_m,
    rectangles_overlap,
    step,
)
from tgld.vehicle import ROLE_AV, ROLE_SV, Command, Vehicle, VehicleLimits


def _car(vid, x, y=3.5, v=15.0, heading=0.0, role=ROLE_AV, lane=1, length=4.8, width=1.9):
    return Vehicle(vid, role, x, y, v, 0.0, 0.0, heading, lane, lane, 0, length, width, None)


def test_rectangles_of_real_size():
    a = _car("A", 100.0)
    assert rectangles_overlap(a, _car("B", 104.7))  # 4.8 m cars, centres 4.7 m apart: bumpers touch
    assert not rectangles_overlap(a, _car("B", 104.9))
    assert not rectangles_overlap(a, _car("B", 100.0, y=3.5 + 1.95))  # side by side, 5 cm apart
    assert rectangles_overlap(a, _car("B", 100.0, y=3.5 + 1.85))


def test_a_rotated_rectangle_reaches_further_sideways():
    a = _car("A", 100.0)
    b_straight = _car("B", 102.0, y=3.5 + 2.0)
    b_rotated = _car("B", 102.0, y=3.5 + 2.0, heading=0.5)
    assert not rectangles_overlap(a, b_straight)
    assert rectangles_overlap(a, b_rotated)


def test_rear_end_collision_is_detected_and_recorded_once():
    road = Road()
    lead = _car("L", 200.0, v=0.0)
    foll = _car("F", 190.0, v=20.0)
    w = World(0.0, 0, (foll, lead), SimParams(road=road))
    cmds = {"F": Command(accel_mps2=0.0), "L": Command(accel_mps2=0.0)}
    for _ in range(120):
        w = step(w, cmds, 1 / 60)
    assert [(a, b) for _, a, b in w.collisions] == [("F", "L")]


def test_sv_driving_into_the_ramp_end_collides_with_it():
    road = Road(ramp_end_m=350.0)
    sv = _car("SV", 340.0, y=0.0, v=10.0, role=ROLE_SV, lane=0)
    w = World(0.0, 0, (sv,), SimParams(road=road))
    for _ in range(120):
        w = step(w, {"SV": Command(accel_mps2=0.0)}, 1 / 60)
    assert w.collisions and w.collisions[0][2] == RAMP_END_ID


@settings(max_examples=60, deadline=None)
@given(st.floats(-20.0, 20.0), st.floats(0.0, 30.0), st.floats(-20.0, 20.0))
def test_limits_hold_for_any_command(a0, v0, cmd):
    lim = VehicleLimits(max_accel_mps2=3.0, max_decel_mps2=8.0, max_jerk_mps3=10.0)
    car = _car("A", 100.0, v=v0)._replace(accel_mps2=max(-8.0, min(3.0, a0)))
    w = World(0.0, 0, (car,), SimParams(av_limits=lim))
    dt = 1 / 60
    prev = w.vehicles[0]
    for _ in range(30):
        w = step(w, {"A": Command(accel_mps2=cmd)}, dt)
        v = w.vehicles[0]
        assert v.speed_mps >= 0.0
        stopping = v.speed_mps == 0.0  # a stop within the step may end the braking at once
        if not stopping:
            assert -lim.max_decel_mps2 - 1e-9 <= v.accel_mps2 <= lim.max_accel_mps2 + 1e-9
            assert abs(v.accel_mps2 - prev.accel_mps2) <= lim.max_jerk_mps3 * dt + 1e-9
        assert v.x_m >= prev.x_m
        prev = v


def test_step_is_pure_and_deterministic(scenario):
    from tgld.scenario import initial_world

    w0 = initial_world(scenario, np.random.default_rng(3))
    snapshot = repr(w0)
    a = b = w0
    for _ in range(600):
        a = step(a, {}, 1 / 60)
        b = step(b, {}, 1 / 60)
    assert a == b
    assert repr(w0) == snapshot  # the input is never modified


def test_idm_traffic_of_the_default_start_does_not_collide(scenario):
    from tgld.scenario import initial_world

    for seed in range(20):
        w = initial_world(scenario, np.random.default_rng(seed))
        for _ in range(60 * 20):
            w = step(w, {}, 1 / 60)
        mainline = [v for v in w.vehicles if v.lane >= 1]
        assert not any(b != RAMP_END_ID for _, _, b in w.collisions), seed
        assert all(math.isfinite(v.x_m) for v in mainline)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.5, 20.0), st.floats(-3.4, 0.0), st.floats(-3.4, -0.1))
def test_a_comfort_limited_stop_is_jerk_limited(v0, a0, cmd):
    # An AV braking to rest (no emergency request) never jerks above 5 m/s^3, the last step
    # included, from any state the stop rule can reach (|a| <= sqrt(2 j v), j = 0.8 x 2.5 m/s^3).
    lim = VehicleLimits(max_accel_mps2=3.0, max_decel_mps2=8.0, max_jerk_mps3=10.0, comfort_jerk_mps3=2.5)
    car = _car("A", 100.0, v=v0)._replace(accel_mps2=max(a0, -math.sqrt(2.0 * 2.0 * v0)))
    w = World(0.0, 0, (car,), SimParams(av_limits=lim))
    max_jerk = 0.0
    for _ in range(int(60 * (v0 / 0.1 + 5))):
        w = step(w, {"A": Command(accel_mps2=cmd)}, 1 / 60)
        max_jerk = max(max_jerk, abs(w.vehicles[0].jerk_mps3))
        if w.vehicles[0].speed_mps == 0.0 and w.vehicles[0].accel_mps2 == 0.0:
            break
    assert w.vehicles[0].speed_mps == 0.0
    assert max_jerk <= 5.0


# -- a crash is a crash: contact, wrecks, rest (issue 14) ---------------------------------------------


def _max_overlap_m(a: Vehicle, b: Vehicle) -> float:
    """Overlap depth of two unrotated bodies along the lesser axis [m]; <= 0 when apart."""
    pen_x = 0.5 * (a.length_m + b.length_m) - abs(a.x_m - b.x_m)
    pen_y = 0.5 * (a.width_m + b.width_m) - abs(a.y_m - b.y_m)
    return min(pen_x, pen_y)


def test_a_rear_end_crash_stops_both_cars_in_contact():
    lead = _car("L", 200.0, v=10.0)
    foll = _car("F", 190.0, v=25.0)
    w = World(0.0, 0, (foll, lead), SimParams())
    # The follower keeps its throttle on after the impact (a pull-over would brake softer than the lead):
    # neither may pass through the other, and both come to rest touching.
    cmds = {"F": Command(accel_mps2=2.0), "L": Command(accel_mps2=0.0)}
    hit_tick = None
    for i in range(60 * 10):
        w = step(w, cmds, 1 / 60)
        f, ld = w.vehicle("F"), w.vehicle("L")
        if w.collisions and hit_tick is None:
            hit_tick = i
            # The impact: both take the mean speed and become wrecks.
            assert f.speed_mps == ld.speed_mps
            assert w.wrecked == {"F", "L"}
        if hit_tick is not None:
            assert f.x_m < ld.x_m  # nobody drives through anybody
            assert _max_overlap_m(f, ld) <= CONTACT_TOLERANCE_M
    assert hit_tick is not None
    f, ld = w.vehicle("F"), w.vehicle("L")
    assert f.speed_mps == ld.speed_mps == 0.0
    assert abs(bumper_gap_m(f, ld)) <= CONTACT_TOLERANCE_M  # at rest, in contact
    assert [(a, b) for _, a, b in w.collisions] == [("F", "L")]


def test_a_wreck_ignores_its_commands_and_slides_to_rest():
    lead = _car("L", 200.0, v=20.0)
    foll = _car("F", 195.4, v=20.0)  # already overlapping: a crash at the first step
    w = step(World(0.0, 0, (foll, lead), SimParams()), {}, 1 / 60)
    assert w.wrecked == {"F", "L"}
    v0 = w.vehicle("F").speed_mps
    w = step(w, {"F": Command(accel_mps2=3.0, lane_change_to=2)}, 1 / 60)
    f = w.vehicle("F")
    assert math.isclose(f.speed_mps, v0 - WRECK_DECEL_MPS2 / 60, rel_tol=1e-9)
    assert f.plan is None and f.lane == 1


def test_a_car_at_the_ramp_end_stops_there():
    road = Road(ramp_end_m=350.0)
    sv = _car("SV", 340.0, y=0.0, v=10.0, role=ROLE_SV, lane=0)
    w = World(0.0, 0, (sv,), SimParams(road=road))
    for _ in range(120):
        w = step(w, {"SV": Command(accel_mps2=1.0)}, 1 / 60)
    v = w.vehicle("SV")
    assert v.speed_mps == 0.0
    assert v.x_m + 0.5 * v.length_m <= road.ramp_end_m + 1e-9


def test_a_side_swipe_is_resolved_sideways():
    a = _car("A", 100.0, y=3.5, v=20.0)
    b = _car("B", 101.0, y=3.5 + 1.7, v=22.0, lane=2)  # 20 cm deep, side by side
    w = step(World(0.0, 0, (a, b), SimParams()), {}, 1 / 60)
    na, nb = w.vehicle("A"), w.vehicle("B")
    assert w.wrecked == {"A", "B"}
    assert _max_overlap_m(na, nb) <= CONTACT_TOLERANCE_M
    assert abs(na.x_m - 100.0) < 1.0 and abs(nb.x_m - 101.0) < 1.0  # not thrown a car length along the road


@settings(max_examples=60, deadline=None)
@given(
    st.floats(2.0, 30.0),  # lead speed
    st.floats(0.0, 20.0),  # closing speed
    st.floats(0.5, 15.0),  # initial bumper gap
    st.floats(-8.0, 3.0),  # follower's command after the impact (a pull-over brakes; a foot may stay on)
    st.floats(-8.0, 3.0),  # lead's command
    st.floats(-0.8, 0.8),  # lateral offset of the follower [m]
)
def test_after_any_collision_the_cars_never_overlap_past_the_tolerance(v_lead, closing, gap, a_f, a_l, dy):
    lead = _car("L", 200.0, v=v_lead)
    foll = _car("F", 200.0 - 4.8 - gap, y=3.5 + dy, v=v_lead + closing)
    w = World(0.0, 0, (foll, lead), SimParams())
    cmds = {"F": Command(accel_mps2=a_f), "L": Command(accel_mps2=a_l)}
    for _ in range(60 * 8):
        w = step(w, cmds, 1 / 60)
        if w.collisions:
            assert _max_overlap_m(w.vehicle("F"), w.vehicle("L")) <= CONTACT_TOLERANCE_M
            assert w.vehicle("F").x_m < w.vehicle("L").x_m
