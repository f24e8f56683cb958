"""Online trust estimation (paper Sec. II-D, eqs. 9-15).

``load_default_estimator(gamma)`` gives the estimator with the shipped
LSTM weights as a ``tgld.episode.TrustModel``, with the shipped trust
calibration (``data/models/trust_calibration.json``, ``tgld.trust.calibration``)
applied to its raw evidence e (eq. 15's mean and the HV's steadiness, ``tgld.trust.estimator.evidence``)
when that file exists; ``make_trust_model(name,
gamma)`` picks it or a constant (0.5 by default) by name. torch is imported only
when the predictor is loaded (``tgld.trust.predictor``).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tgld.episode import TrustModel
    from tgld.trust.predictor import Predictor

from tgld.trust.calibration import TrustCalibration, load_calibration
from tgld.trust.estimator import INITIAL_TRUST, OnlineTrustEstimator, TrustConfig, TrustState
from tgld.trust.intention import IntentionThresholds
from tgld.trust.noise import NoisePrior

TRUST_MODELS = ("mc_lstm", "constant")
"""Names ``make_trust_model`` accepts."""

_PREDICTORS: dict[str, Predictor] = {}

DEFAULT_CALIBRATION = Path(__file__).resolve().parents[2] / "data" / "models" / "trust_calibration.json"
"""The shipped calibration of raw p_j onto the trust scale (fitted by ``tgld bench trust --fit-calibration``)."""

_CALIBRATIONS: dict[str, TrustCalibration] = {}


def default_calibration(path: Path | None = None) -> TrustCalibration | None:
    """The calibration at ``path`` (the shipped one by default), loaded once; None when the file is absent."""
    p = Path(path) if path is not None else DEFAULT_CALIBRATION
    if not p.is_file():
        return None
    key = str(p.resolve())
    if key not in _CALIBRATIONS:
        _CALIBRATIONS[key] = load_calibration(p)
    return _CALIBRATIONS[key]


def load_predictor(weights: Path | None = None) -> Predictor:
    """The LSTM predictor from ``weights`` (the shipped ones by default), loaded once per path."""
    from tgld.trust import predictor as pr

    path = Path(weights) if weights is not None else pr.DEFAULT_WEIGHTS
    key = str(path.resolve())
    if key not in _PREDICTORS:
        _PREDICTORS[key] = pr.load(path)
    return _PREDICTORS[key]


def load_default_estimator(
    gamma: float = 0.5,
    weights: Path | None = None,
    config: TrustConfig | None = None,
    calibration: TrustCalibration | None | bool = True,
) -> OnlineTrustEstimator:
    """The online estimator with the shipped weights for an HV of style ``gamma``; ModelWeightsError if they are bad.

    ``calibration``: True for the shipped calibration (if present), False for none (p_j is the
    raw eq. 15 value), or a ``TrustCalibration``. Without ``config`` the estimator's config is the shipped one
    with the calibration's steadiness weight lambda (``CalibrationMeta.steadiness_weight``), so a calibration
    that ``tgld calibrate-trust --steadiness-weight`` refitted with another lambda runs with it; an explicit
    ``config`` of another lambda is refused (``OnlineTrustEstimator``).
    """
    cal = default_calibration() if calibration is True else None if calibration is False else calibration
    if config is None and cal is not None and cal.meta.steadiness_weight is not None:
        config = replace(TrustConfig(), steadiness_weight=cal.meta.steadiness_weight)
    return OnlineTrustEstimator(load_predictor(weights), config, gamma, cal)


def make_trust_model(
    name: str = "mc_lstm",
    gamma: float = 0.5,
    weights: Path | None = None,
    *,
    value: float = INITIAL_TRUST,
    calibration: TrustCalibration | None | bool = True,
) -> TrustModel:
    """A ``TrustModel`` by name: ``"mc_lstm"`` (this estimator) or ``"constant"`` (p_j = ``value``)."""
    from tgld.errors import ParameterError

    if name == "mc_lstm":
        return load_default_estimator(gamma, weights, calibration=calibration)
    if name == "constant":
        from tgld.episode import ConstantTrust

        if not 0.0 <= value <= 1.0:
            raise ParameterError(f"trust value: must be in [0, 1], got {value!r}")
        return ConstantTrust(float(value))
    raise ParameterError(f"trust model: unknown name {name!r}; choose one of {', '.join(TRUST_MODELS)}")


__all__ = [
    "INITIAL_TRUST",
    "DEFAULT_CALIBRATION",
    "TRUST_MODELS",
    "TrustCalibration",
    "default_calibration",
    "IntentionThresholds",
    "NoisePrior",
    "OnlineTrustEstimator",
    "TrustConfig",
    "TrustState",
    "load_default_estimator",
    "load_predictor",
    "make_trust_model",
]
