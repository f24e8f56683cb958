"""Monte Carlo intention labels and counting (paper eqs. 9, 11-15)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tgld.drivers import style_idm
from tgld.errors import ParameterError
from tgld.trust.intention import IntentionThresholds, label_probabilities, reference_rollout, sample_rollouts

DT = 0.1
K = 20
TH = IntentionThresholds(2.0, 2.0, 2.0, 2.0)


@settings(max_examples=60, deadline=None)
@given(
    a=st.lists(st.floats(-8.0, 4.0), min_size=K, max_size=K),
    w=st.floats(0.0, 4.0),
    speed=st.floats(0.0, 35.0),
    gap=st.one_of(st.none(), st.floats(0.5, 99.0)),
    seed=st.integers(0, 2**31 - 1),
)
def test_probabilities_are_probabilities(a, w, speed, gap, seed) -> None:
    x, v = sample_rollouts(np.asarray(a, np.float32), w, speed, DT, 100, np.random.default_rng(seed))
    assert (v >= 0).all()
    xr, vr = reference_rollout(style_idm(0.5), speed, gap, 15.0, K, DT)
    p_f, p_b = label_probabilities(x, v, xr, vr, TH)
    assert 0.0 <= p_f <= 1.0 and 0.0 <= p_b <= 1.0
    assert p_f + p_b <= 1.0 + 1e-12  # eq. (15) is itself a probability


def test_committed_braking_is_backward_and_committed_acceleration_forward() -> None:
    rng = np.random.default_rng(0)
    xr, vr = reference_rollout(style_idm(0.5), 15.0, None, 15.0, K, DT)
    x, v = sample_rollouts(np.full(K, -2.5, np.float32), 0.01, 15.0, DT, 100, rng)
    assert label_probabilities(x, v, xr, vr, TH) == (0.0, 1.0)
    x, v = sample_rollouts(np.full(K, 2.5, np.float32), 0.01, 15.0, DT, 100, rng)
    assert label_probabilities(x, v, xr, vr, TH) == (1.0, 0.0)


def test_following_the_reference_is_uncertain() -> None:
    xr, vr = reference_rollout(style_idm(0.5), 15.0, None, 15.0, K, DT)
    a_ref = np.diff(np.concatenate([[15.0], vr])) / DT
    x, v = sample_rollouts(a_ref.astype(np.float32), 1e-4, 15.0, DT, 100, np.random.default_rng(1))
    assert label_probabilities(x, v, xr, vr, TH) == (0.0, 0.0)


def test_a_rollout_in_both_sets_is_uncertain() -> None:
    # Surges past +delta_v, then drops below -eps_v: no committed intention.
    v = np.array([[15.0, 18.0, 12.0]], np.float32)
    x = np.zeros_like(v)
    assert label_probabilities(x, v, np.zeros(3, np.float32), np.full(3, 15.0, np.float32), TH) == (0.0, 0.0)


def test_noise_spreads_the_rollouts_by_sqrt_w() -> None:
    x, v = sample_rollouts(np.zeros(K, np.float32), 0.25, 15.0, DT, 20_000, np.random.default_rng(2))
    # v_K - v_0 = dt * sum of K iid N(0, W) accelerations.
    assert np.std(v[:, -1]) == pytest.approx(DT * np.sqrt(K * 0.25), rel=0.03)


def test_reference_in_free_flow_at_desired_speed_stays_put() -> None:
    idm = style_idm(0.5)
    _, vr = reference_rollout(idm, idm.desired_speed_mps, None, 0.0, K, DT)
    assert np.allclose(vr, idm.desired_speed_mps, atol=1e-3)


def test_thresholds_must_be_positive() -> None:
    with pytest.raises(ParameterError):
        IntentionThresholds(0.0, 1.0, 1.0, 1.0)


def test_scale_multiplies_every_threshold() -> None:
    # +3 m/s crosses delta_v = 2 m/s, but not 2 x 2 m/s; the mirror for the backward set.
    x = np.zeros((1, 3), np.float32)
    ref_x, ref_v = np.zeros(3, np.float32), np.full(3, 15.0, np.float32)
    fast = np.array([[16.0, 17.0, 18.0]], np.float32)
    slow = np.array([[14.0, 13.0, 12.0]], np.float32)
    assert label_probabilities(x, fast, ref_x, ref_v, TH, 1.0) == (1.0, 0.0)
    assert label_probabilities(x, fast, ref_x, ref_v, TH, 2.0) == (0.0, 0.0)
    assert label_probabilities(x, slow, ref_x, ref_v, TH, 1.0) == (0.0, 1.0)
    assert label_probabilities(x, slow, ref_x, ref_v, TH, 2.0) == (0.0, 0.0)
    far = np.array([[1.0, 2.0, 3.0]], np.float32)  # positions: 3 m > 2 m x 1, < 2 m x 2
    assert label_probabilities(far, ref_v[None, :], ref_x, ref_v, TH, 1.0) == (1.0, 0.0)
    assert label_probabilities(far, ref_v[None, :], ref_x, ref_v, TH, 2.0) == (0.0, 0.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ParameterError):
            label_probabilities(x, fast, ref_x, ref_v, TH, bad)
