"""Physics tests of IDM."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tgld.errors import ParameterError
from tgld.idm import IdmParams, idm_accel_mps2
from tgld.road import Road
from tgld.sim import SimParams, World, bumper_gap_m, step
from tgld.vehicle import ROLE_AV, ROLE_LV, Command, Vehicle


def _car(vid, role, x, v, lane=1, length=5.0):
    return Vehicle(vid, role, x, 3.5 * lane, v, 0.0, 0.0, 0.0, lane, lane, 0, length, 2.0, None)


def test_free_road_at_desired_speed_gives_zero_acceleration():
    p = IdmParams(desired_speed_mps=20.0)
    assert idm_accel_mps2(p, 20.0, None, 0.0) == pytest.approx(0.0)
    assert idm_accel_mps2(p, 0.0, None, 0.0) == pytest.approx(p.accel_mps2)


def test_idm_stops_behind_a_stopped_leader_with_the_gap_it_wants():
    """HighwayEnv's physics test: a follower stops s0 behind a stopped obstacle."""
    idm = IdmParams(desired_speed_mps=15.0, min_gap_m=5.0)
    params = SimParams(road=Road(length_m=2000.0, ramp_end_m=350.0), av_idm=idm)
    lead = _car("LEAD", ROLE_LV, 300.0, 0.0)
    foll = _car("F", ROLE_AV, 100.0, 15.0)
    w = World(0.0, 0, (foll, lead), params)
    hold_lead = {"LEAD": Command(accel_mps2=0.0)}
    for _ in range(60 * 120):
        w = step(w, hold_lead, 1 / 60)
    f, ldr = w.vehicle("F"), w.vehicle("LEAD")
    assert f.speed_mps < 0.05
    assert bumper_gap_m(f, ldr) == pytest.approx(idm.min_gap_m, abs=0.3)
    assert not w.collided


@given(st.floats(0.0, 40.0), st.floats(0.5, 200.0), st.floats(0.0, 40.0))
def test_idm_is_finite_and_bounded_above_by_a(v, gap, vl):
    p = IdmParams()
    a = idm_accel_mps2(p, v, gap, vl)
    assert math.isfinite(a)
    assert a <= p.accel_mps2 + 1e-12


def test_closer_leader_never_asks_for_more_acceleration():
    p = IdmParams()
    accs = [idm_accel_mps2(p, 15.0, g, 15.0) for g in (5, 10, 20, 40, 80)]
    assert accs == sorted(accs)


@pytest.mark.parametrize("field", ["desired_speed_mps", "time_headway_s", "accel_mps2", "comfort_decel_mps2"])
def test_bad_idm_parameter_is_named(field):
    with pytest.raises(ParameterError, match=field):
        IdmParams(**{field: -1.0})
