"""Synthetic drivers: style sets car following, trust sets the reaction to the blinker."""

from __future__ import annotations

import numpy as np
import pytest

from tgld.drivers import make_driver, style_idm
from tgld.errors import ParameterError
from tgld.study import run_trial


def test_style_maps_to_car_following():
    d, n, a = style_idm(0.3), style_idm(0.5), style_idm(0.7)
    assert d.time_headway_s == pytest.approx(2.05) and a.time_headway_s == pytest.approx(1.45)
    assert d.desired_speed_mps < n.desired_speed_mps < a.desired_speed_mps
    assert d.accel_mps2 < a.accel_mps2


def test_trust_sets_delay_decisiveness_and_noise():
    lo, hi = make_driver(0.5, 0.1), make_driver(0.5, 0.9)
    assert hi.decisiveness > lo.decisiveness
    assert hi.noise_sigma_mps2 < lo.noise_sigma_mps2
    assert hi.hesitation_rate_per_s < lo.hesitation_rate_per_s


@pytest.mark.parametrize("bad", [-0.1, 1.1])
def test_out_of_range_parameters_are_refused(bad):
    with pytest.raises(ParameterError):
        make_driver(bad, 0.5)
    with pytest.raises(ParameterError):
        make_driver(0.5, bad)


def _hv_speed_std(scenario, trust, seeds):
    stds = []
    for s in seeds:
        res = run_trial(scenario, "gap_acceptance", make_driver(0.5, trust), np.random.SeedSequence([s]))
        acc = np.array([r["accel_mps2"] for r in res.samples if r["role"] == "hv"])
        stds.append(np.std(np.diff(acc)))
    return float(np.mean(stds))


def test_low_trust_drivers_are_noisier_than_high_trust_ones(scenario):
    assert _hv_speed_std(scenario, 0.05, range(6)) > _hv_speed_std(scenario, 0.95, range(6))


def test_same_seed_same_drive(scenario):
    a = run_trial(scenario, "gap_acceptance", make_driver(0.7, 0.3), np.random.SeedSequence([9]))
    b = run_trial(scenario, "gap_acceptance", make_driver(0.7, 0.3), np.random.SeedSequence([9]))
    assert a.samples == b.samples and a.metrics == b.metrics
