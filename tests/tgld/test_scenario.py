"""Scenario files are validated on load; every bad value gives an error naming the field."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from tgld.errors import ScenarioError
from tgld.scenario import DEFAULT_SCENARIO_PATH, initial_world, load_scenario, parse_scenario
from tgld.vehicle import ROLE_HV, ROLE_SV


def _data():
    return tomllib.loads(DEFAULT_SCENARIO_PATH.read_text())


def test_default_scenario_matches_the_paper():
    s = load_scenario()
    assert s.road.n_mainline_lanes == 2
    assert s.road.accel_lane_length_m == pytest.approx(250.0)
    assert s.perception_range_m == 150.0
    by_vid = {v.vid: v for v in s.vehicles}
    assert by_vid["SV"].lane == 0
    assert abs(by_vid["AV2"].x_m - by_vid["AV3"].x_m) == pytest.approx(50.0)
    for v in s.vehicles:
        if v.role != ROLE_HV:
            assert v.speed_mps == 15.0
    assert {v.role for v in s.vehicles} == {"sv", "lv", "hv", "av"}
    assert s.rates.ticks_per_decision == 6


def _bad(mutate, match):
    d = _data()
    mutate(d)
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(d, "test")


def test_negative_length_is_named():
    _bad(lambda d: d["vehicles"][0].update(length_m=-4.0), r"vehicles\[0\]\.length_m")


def test_negative_road_length_is_named():
    _bad(lambda d: d["road"].update(length_m=-1.0), r"road\.length_m")


def test_nan_speed_is_named():
    _bad(
        lambda d: d["vehicles"][1].update(speed_mps=float("nan")), r"vehicles\[1\]\.speed_mps: must be a finite number"
    )


def test_unknown_key_is_named():
    _bad(lambda d: d["road"].update(lane_wdith_m=3.5), r"road\.lane_wdith_m: unknown key")


def test_unknown_top_level_key_is_named():
    _bad(lambda d: d.update(colour="red"), r"colour: unknown key")


def test_overlapping_vehicles_are_named():
    def m(d):
        d["vehicles"][3]["x_m"] = d["vehicles"][2]["x_m"] + 1.0

    _bad(m, r"vehicles\[3\]\.x_m: AV3 overlaps HV1")


def test_ramp_end_before_merge_start_is_refused():
    _bad(lambda d: d["road"].update(merge_start_m=400.0), r"road: .*merge_start_m < ramp_end_m")


def test_rates_must_divide():
    _bad(lambda d: d["rates"].update(decision_hz=7.0), r"decision_hz must divide sim_hz")


def test_sv_must_start_on_the_ramp():
    _bad(lambda d: d["vehicles"][0].update(lane=1, x_m=300.0), r"vehicles\[0\]\.lane: the SV starts on the ramp")


def test_unknown_controller_is_named():
    _bad(lambda d: d["sv"].update(controller="magic"), r"sv\.controller")


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario"):
        load_scenario(tmp_path / "nope.toml")


def test_bad_toml_is_a_clear_error(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(p)


def test_randomised_start_keeps_vehicles_apart(scenario):
    for seed in range(50):
        w = initial_world(scenario, np.random.default_rng(seed))
        assert not w.collided
        xs = sorted(v.x_m for v in w.vehicles if v.lane == 1)
        assert all(b - a >= 4.8 + 2.0 for a, b in zip(xs, xs[1:], strict=False))
        sv = next(v for v in w.vehicles if v.role == ROLE_SV)
        assert sv.lane == 0


def test_intention_point_off_the_ramp_is_refused():
    _bad(lambda d: d["sv"].update(intention_x_m=500.0), r"sv\.intention_x_m: .*off the ramp")


def test_intention_point_is_read():
    sc = load_scenario()
    assert sc.intention_x_m == sc.road.merge_start_m
