"""Online trust estimation (paper Sec. II-D, eqs. 9-15).

``load_default_estimator(gamma)`` gives the estimator with the shipped
LSTM weights as a ``tgld.episode.TrustModel``; ``make_trust_model(name,
gamma)`` picks it or the constant 0.5 by name. torch is imported only when
the predictor is loaded (``tgld.trust.predictor``).
"""

from __future__ import annotations

from pathlib import Path

from tgld.trust.estimator import INITIAL_TRUST, OnlineTrustEstimator, TrustConfig, TrustState
from tgld.trust.intention import IntentionThresholds
from tgld.trust.noise import NoisePrior

TRUST_MODELS = ("mc_lstm", "constant")
"""Names ``make_trust_model`` accepts."""

_PREDICTORS: dict[str, object] = {}


def load_predictor(weights: Path | None = None):
    """The LSTM predictor from ``weights`` (the shipped ones by default), loaded once per path."""
    from tgld.trust import predictor as pr

    path = Path(weights) if weights is not None else pr.DEFAULT_WEIGHTS
    key = str(path.resolve())
    if key not in _PREDICTORS:
        _PREDICTORS[key] = pr.load(path)
    return _PREDICTORS[key]


def load_default_estimator(
    gamma: float = 0.5, weights: Path | None = None, config: TrustConfig | None = None
) -> OnlineTrustEstimator:
    """The online estimator with the shipped weights for an HV of style ``gamma``; ModelWeightsError if they are bad."""
    return OnlineTrustEstimator(load_predictor(weights), config, gamma)


def make_trust_model(name: str = "mc_lstm", gamma: float = 0.5, weights: Path | None = None):
    """A ``TrustModel`` by name: ``"mc_lstm"`` (this estimator) or ``"constant"`` (p_j = 0.5)."""
    from tgld.errors import ParameterError

    if name == "mc_lstm":
        return load_default_estimator(gamma, weights)
    if name == "constant":
        from tgld.episode import ConstantTrust

        return ConstantTrust()
    raise ParameterError(f"trust model: unknown name {name!r}; choose one of {', '.join(TRUST_MODELS)}")


__all__ = [
    "INITIAL_TRUST",
    "TRUST_MODELS",
    "IntentionThresholds",
    "NoisePrior",
    "OnlineTrustEstimator",
    "TrustConfig",
    "TrustState",
    "load_default_estimator",
    "load_predictor",
    "make_trust_model",
]
