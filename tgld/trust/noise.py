"""Online Bayesian estimate of the behavioural noise variance W (paper eq. 9 and Sec. II-D, last sentence).

Residuals e_t = a_t - a*_t (observed HV acceleration minus the predictor's
expectation) are modelled as N(0, W) with a known zero mean, so the
inverse-gamma prior IG(alpha, beta) on W is conjugate (Murphy 2007,
"Conjugate Bayesian analysis of the Gaussian distribution"; Bishop PRML
Sec. 2.3.6). A forgetting factor lambda discounts old evidence so W can
track a driver whose steadiness changes (a forgetting factor of 0.95-0.99 is the usual range; docs/trust.md):

    alpha <- lambda alpha + 1/2,   beta <- lambda beta + e^2 / 2,
    E[W] = beta / (alpha - 1).

The pure function is what the tests exercise; the estimator keeps
(alpha, beta) in its state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tgld.errors import ParameterError


@dataclass(frozen=True, slots=True)
class NoisePrior:
    """Inverse-gamma prior of W and the forgetting factor."""

    alpha: float = 3.0
    """Shape [-]: worth 2 (alpha - 1) = 4 residuals of evidence, so a few updates move it."""
    prior_var_mps2_sq: float = 0.01
    """Prior mean of W [(m/s^2)^2]: a 0.1 m/s^2 one-step error (the constant-acceleration baseline's RMSE scale)."""
    forgetting: float = 0.98
    """lambda [-] per update: memory of about 1 / (1 - lambda) = 50 updates = 5 s at 10 Hz."""

    def __post_init__(self) -> None:
        if not self.alpha > 1.0:
            raise ParameterError(f"alpha: must be > 1 for a finite prior mean, got {self.alpha!r}")
        if not self.prior_var_mps2_sq > 0.0:
            raise ParameterError(f"prior_var_mps2_sq: must be > 0, got {self.prior_var_mps2_sq!r}")
        # The stationary shape is 1 / (2 (1 - lambda)); it must stay above 1 for E[W] to exist.
        if not 0.5 < self.forgetting <= 1.0:
            raise ParameterError(f"forgetting: must be in (0.5, 1], got {self.forgetting!r}")

    @property
    def beta(self) -> float:
        """Scale [(m/s^2)^2] giving the prior mean: beta = (alpha - 1) E[W]."""
        return (self.alpha - 1.0) * self.prior_var_mps2_sq


def ig_update(alpha: float, beta: float, residual: float, forgetting: float) -> tuple[float, float]:
    """One conjugate update of IG(alpha, beta) with a zero-mean Gaussian residual, with forgetting."""
    if not math.isfinite(residual):
        return alpha, beta
    return forgetting * alpha + 0.5, forgetting * beta + 0.5 * residual * residual


def ig_mean(alpha: float, beta: float) -> float:
    """Posterior mean of W, beta / (alpha - 1) [(m/s^2)^2] (alpha > 1)."""
    return beta / (alpha - 1.0)
