"""Planned minimum-jerk longitudinal profiles: boundary conditions, jerk bound, stops."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tgld.controllers.longitudinal import plan_accel_mps2, plan_jerk_mps3, plan_profiles

speeds = st.floats(min_value=0.0, max_value=25.0)
accels = st.floats(min_value=-3.0, max_value=3.0)
grid = st.sampled_from([-2.0, -1.0, 0.0, 1.0, 2.0])


def _fine(plan_t: float) -> np.ndarray:
    return np.linspace(0.0, plan_t, 401)


@settings(max_examples=200, deadline=None)
@given(speeds, accels, grid)
def test_boundary_conditions(v0, a0, a):
    t = np.array([0.0, 1.0, 2.0])
    plan = plan_profiles(10.0, v0, a0, a, t, 3.0)
    big_t = float(plan.duration_s)
    fine = plan_profiles(10.0, v0, a0, a, np.array([0.0, big_t, big_t + 1.0]), 3.0)
    # Start at the current state.
    assert fine.x_m[0] == pytest.approx(10.0)
    assert float(plan_accel_mps2(plan, a0, 0.0)) == pytest.approx(a0)
    # End at the target speed (or at rest for a stop) with zero acceleration, and keep it.
    target = max(v0 + (2.0 / 3.0) * a * 3.0, 0.0)
    stop = v0 + (2.0 / 3.0) * a * 3.0 < 0.0
    v_end = fine.speed_mps[1]
    if stop:
        assert v_end == pytest.approx(0.0, abs=1e-9)
    else:
        assert v_end == pytest.approx(target, abs=1e-9)
    a_end = a0 + 2.0 * float(plan.c3) * big_t + 3.0 * float(plan.c4) * big_t**2
    assert a_end == pytest.approx(0.0, abs=1e-9)
    assert fine.speed_mps[2] == pytest.approx(v_end, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(speeds, accels, grid, st.floats(min_value=0.5, max_value=4.0))
def test_jerk_bound_holds_over_the_whole_plan(v0, a0, a, j_max):
    plan = plan_profiles(0.0, v0, a0, a, np.array([1.0]), 3.0, max_jerk_mps3=j_max)
    t = _fine(float(plan.duration_s))
    assert np.max(np.abs(plan_jerk_mps3(plan, t))) <= j_max + 1e-9
    assert float(plan.max_abs_jerk_mps3) <= j_max + 1e-9
    if a >= 0.0:  # a stop may end sooner (at rest), a speed change never does
        assert float(plan.duration_s) >= 3.0 - 1e-12


def test_a_repeated_choice_settles_at_its_acceleration():
    # Receding horizon: re-planning every 0.1 s with the same action converges to a = +1.
    v, a = 10.0, 0.0
    for _ in range(200):
        plan = plan_profiles(0.0, v, a, 1.0, np.array([0.1]), 3.0, max_jerk_mps3=2.0)
        a_next = float(plan_accel_mps2(plan, a, 0.1))
        v += 0.05 * (a + a_next)
        a = a_next
    assert a == pytest.approx(1.0, abs=0.02)


def test_speed_is_never_negative_and_a_stop_stays_at_rest():
    t = np.linspace(0.1, 6.0, 60)
    plan = plan_profiles(0.0, 2.0, -1.0, -2.0, t, 3.0, max_jerk_mps3=2.0)
    assert np.all(plan.speed_mps >= 0.0)
    assert plan.speed_mps[-1] == pytest.approx(0.0, abs=1e-9)
    assert np.all(np.diff(plan.x_m) >= -1e-9)


def test_one_batch_of_plans_gives_each_plans_numbers_exactly() -> None:
    """The controller plans the SV and every follower in one batch (issue 10): the same numbers as one by one.

    To the last bits, not exactly: numpy's vector loops differ by CPU (this test failed exactly on an
    AVX-512 machine, 2026-12-25, by one ulp of a speed), so the tolerance is a few ulps, far below any
    decision's margin."""
    from tgld.controllers.longitudinal import plan_accel_at_mps2, plan_profiles_batch

    rng = np.random.default_rng(3)
    n = 40
    x0 = rng.uniform(0.0, 300.0, n)
    v0 = np.concatenate([rng.uniform(0.0, 20.0, n - 8), [0.0, 0.3, 1.0, 2.0, 0.0, 5.0, 12.0, 0.5]])  # some stop
    a0 = rng.uniform(-3.0, 2.0, n)
    acc = rng.choice([-2.0, -1.0, 0.0, 1.0, 2.0], n)
    t = np.linspace(0.5, 3.0, 6)
    for jerk in (None, 2.0):
        batch = plan_profiles_batch(x0, v0, a0, acc, t, 3.0, max_jerk_mps3=jerk)
        assert np.any(batch.duration_s < 3.0)  # stops shorter than the horizon: the general branch
        for i in range(n):
            one = plan_profiles(x0[i], v0[i], a0[i], acc[i], t, 3.0, max_jerk_mps3=jerk)
            for name in PlannedProfilesFields:
                np.testing.assert_allclose(
                    getattr(batch, name)[i], getattr(one, name), rtol=1e-13, atol=1e-12, err_msg=f"{name} {i}"
                )
            want = float(plan_accel_mps2(batch, a0, 0.1)[i])
            assert plan_accel_at_mps2(batch, i, float(a0[i]), 0.1) == pytest.approx(want, rel=1e-13, abs=1e-12)
        moving = plan_profiles_batch(x0[:4], np.full(4, 12.0), a0[:4], acc[:4], t, 3.0, max_jerk_mps3=jerk)
        for i in range(4):  # no stop: every sample within the transition (the short branch)
            one = plan_profiles(x0[i], 12.0, a0[i], acc[i], t, 3.0, max_jerk_mps3=jerk)
            np.testing.assert_allclose(moving.x_m[i], one.x_m, rtol=1e-13, atol=1e-12)
            np.testing.assert_allclose(moving.speed_mps[i], one.speed_mps, rtol=1e-13, atol=1e-12)


PlannedProfilesFields = ("x_m", "speed_mps", "max_abs_jerk_mps3", "duration_s", "c3", "c4")
