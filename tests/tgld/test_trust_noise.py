"""The W posterior (inverse-gamma with forgetting) of the trust estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tgld.errors import ParameterError
from tgld.trust.noise import NoisePrior, ig_mean, ig_update


def _run(residuals: np.ndarray, prior: NoisePrior) -> np.ndarray:
    a, b = prior.alpha, prior.beta
    out = np.empty(len(residuals))
    for i, e in enumerate(residuals):
        a, b = ig_update(a, b, float(e), prior.forgetting)
        out[i] = ig_mean(a, b)
    return out


@settings(max_examples=15, deadline=None)
@given(sigma=st.floats(0.02, 2.0), seed=st.integers(0, 2**31 - 1))
def test_posterior_without_forgetting_converges_to_true_variance(sigma: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    est = _run(sigma * rng.standard_normal(20_000), NoisePrior(forgetting=1.0))
    assert est[-1] == pytest.approx(sigma**2, rel=0.05)


# derandomize: a statistical tolerance over random seeds fails now and then by chance; the
# examples are then fixed, and the tolerance is about 4 standard errors.
@settings(max_examples=10, deadline=None, derandomize=True)
@given(sigma=st.floats(0.02, 2.0), seed=st.integers(0, 2**31 - 1))
def test_posterior_with_forgetting_tracks_true_variance(sigma: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    lam = 0.99
    est = _run(sigma * rng.standard_normal(6_000), NoisePrior(forgetting=lam))
    # With forgetting, alpha settles at 0.5 / (1 - lam) = 50 and the posterior mean beta / (alpha - 1)
    # overestimates by alpha / (alpha - 1); the estimate fluctuates over a window of ~1 / (1 - lam)
    # residuals, so the average of 5000 has a relative standard error of about 0.02.
    alpha_inf = 0.5 / (1.0 - lam)
    assert est[1000:].mean() == pytest.approx(sigma**2 * alpha_inf / (alpha_inf - 1.0), rel=0.08)


def test_forgetting_follows_a_change_of_variance() -> None:
    rng = np.random.default_rng(3)
    prior = NoisePrior(forgetting=0.98)
    res = np.concatenate([0.1 * rng.standard_normal(500), 0.6 * rng.standard_normal(500)])
    est = _run(res, prior)
    assert est[499] == pytest.approx(0.01, rel=0.5)
    assert est[-100:].mean() == pytest.approx(0.36, rel=0.2)
    # Without forgetting it would still sit near the pooled variance.
    pooled = _run(res, NoisePrior(forgetting=1.0))[-1]
    assert pooled < 0.25


def test_prior_mean_is_the_stated_variance_and_nan_residual_is_ignored() -> None:
    p = NoisePrior(alpha=4.0, prior_var_mps2_sq=0.04)
    assert ig_mean(p.alpha, p.beta) == pytest.approx(0.04)
    assert ig_update(p.alpha, p.beta, math.nan, p.forgetting) == (p.alpha, p.beta)


@pytest.mark.parametrize(
    "kwargs", [{"alpha": 1.0}, {"prior_var_mps2_sq": 0.0}, {"forgetting": 0.5}, {"forgetting": 1.01}]
)
def test_invalid_prior_is_refused(kwargs: dict) -> None:
    with pytest.raises(ParameterError):
        NoisePrior(**kwargs)
