"""Driving-style classification to gamma in {0.3, 0.5, 0.7} (paper Sec. II-B, eq. 4).

Two sources:

(a) the pre-session aggressive-driving scale. ``gamma_from_scale_score``
    maps a score normalised to [0, 1] (0 least aggressive) to gamma by
    fixed thirds of the range: below 1/3 defensive, below 2/3 normal, else
    aggressive. No published aggressive-driving scale has a standard
    cut-off (the paper classifies with a scale, Sec. III-A, and gives none;
    docs/trust.md, "Scale score to γ"), so we use the simplest documented
    rule; a study that wants sample tertiles passes its own ``cuts``.

(b) a driving segment (for example the practice trial): acceleration and
    jerk statistics, time headway and speed deviation: trajectory features
    (paper Sec. II-B classifies style from trajectory data) that include the
    THW, jerk and speed of the eq. (4) payoffs (docs/trust.md, "Style
    classifier"), fed to a multinomial logistic
    regression on standardised features, written here with numpy and
    scipy. It is trained on synthetic drivers of the three styles with
    latent trust drawn uniformly (so it has to see through trust), and
    tested on a disjoint seed range; the weights ship as
    ``data/models/style_classifier.json``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize

from tgld.drivers import GAMMA_AGGRESSIVE, GAMMA_DEFENSIVE, GAMMA_NORMAL
from tgld.errors import ModelWeightsError, ParameterError

if TYPE_CHECKING:
    from tgld.scenario import Scenario
    from tgld.trust.data import TrialTrack

STYLE_CLASSES = (GAMMA_DEFENSIVE, GAMMA_NORMAL, GAMMA_AGGRESSIVE)
"""The paper's three styles, defensive, normal, aggressive [-]."""
SCORE_CUTS = (1.0 / 3.0, 2.0 / 3.0)
"""Normalised scale score below which a driver is defensive, and below which normal [-]."""
DEFAULT_STYLE_MODEL = Path(__file__).resolve().parent.parent / "data" / "models" / "style_classifier.json"
"""The shipped classifier."""
STYLE_TRAIN_TRIALS = range(30_000, 30_600)
"""Synthetic trials the shipped classifier is trained on."""
STYLE_TEST_TRIALS = range(40_000, 40_300)
"""Synthetic trials its confusion matrix is measured on."""
L2_PENALTY = 1e-2
"""Ridge penalty on the (standardised) weights, per training sample [-]."""

STYLE_FEATURE_NAMES = (
    "accel_mean_mps2",
    "accel_std_mps2",
    "accel_max_mps2",
    "decel_max_mps2",
    "jerk_abs_mean_mps3",
    "jerk_std_mps3",
    "jerk_abs_max_mps3",
    "thw_mean_s",
    "thw_min_s",
    "speed_mean_mps",
    "speed_std_mps",
    "speed_dev_leader_mean_mps",
)
"""Segment features, in order."""

THW_MAX_S = 10.0
"""THW cap: longer headways are free driving, not following [s]."""
THW_MIN_SPEED_MPS = 1.0
"""THW is read only above this speed [m/s]."""
FOLLOW_GAP_M = 90.0
"""A leader closer than this counts for THW and the speed deviation [m]."""


def gamma_from_scale_score(score: float, cuts: tuple[float, float] = SCORE_CUTS) -> float:
    """gamma for a normalised aggressive-driving score in [0, 1] (0 least aggressive)."""
    if not (isinstance(score, int | float) and math.isfinite(score) and 0.0 <= score <= 1.0):
        raise ParameterError(f"score: must be a number in [0, 1], got {score!r}")
    lo, hi = cuts
    if not 0.0 < lo < hi < 1.0:
        raise ParameterError(f"cuts: need 0 < low < high < 1, got {cuts!r}")
    if score < lo:
        return GAMMA_DEFENSIVE
    if score < hi:
        return GAMMA_NORMAL
    return GAMMA_AGGRESSIVE


def segment_features(
    speed_mps: npt.NDArray[np.floating[Any]],
    accel_mps2: npt.NDArray[np.floating[Any]],
    gap_m: npt.NDArray[np.floating[Any]],
    lead_speed_mps: npt.NDArray[np.floating[Any]],
    dt_s: float,
) -> npt.NDArray[np.float64]:
    """The ``STYLE_FEATURE_NAMES`` of one segment sampled every ``dt_s``; gap NaN (or >= FOLLOW_GAP_M) = no leader."""
    v = np.asarray(speed_mps, np.float64)
    a = np.asarray(accel_mps2, np.float64)
    gap = np.asarray(gap_m, np.float64)
    vl = np.asarray(lead_speed_mps, np.float64)
    if v.shape[0] < 3 or not dt_s > 0.0:
        raise ParameterError("segment: need at least 3 samples and dt_s > 0")
    jerk = np.diff(a) / dt_s
    follow = np.isfinite(gap) & (gap < FOLLOW_GAP_M) & (v > THW_MIN_SPEED_MPS)
    thw = np.minimum(np.maximum(gap[follow], 0.0) / v[follow], THW_MAX_S) if follow.any() else np.array([THW_MAX_S])
    dev = (v[follow] - vl[follow]) if follow.any() else np.array([0.0])
    return np.array(
        [
            a.mean(),
            a.std(),
            a.max(),
            -a.min(),
            np.abs(jerk).mean(),
            jerk.std(),
            np.abs(jerk).max(),
            thw.mean(),
            thw.min(),
            v.mean(),
            v.std(),
            dev.mean(),
        ]
    )


def track_style_features(features: npt.NDArray[np.floating[Any]], dt_s: float = 0.1) -> npt.NDArray[np.float64]:
    """Segment features of a trust-feature track (``tgld.trust.features.FEATURE_NAMES`` columns)."""
    from tgld.trust.features import NO_LEADER_GAP_M

    f = np.asarray(features, np.float64)
    gap = np.where(f[:, 2] >= NO_LEADER_GAP_M, np.nan, f[:, 2])
    return segment_features(f[:, 0], f[:, 1], gap, f[:, 0] + f[:, 3], dt_s)


@dataclass(frozen=True, slots=True)
class StyleClassifier:
    """Multinomial logistic regression on standardised segment features."""

    classes: tuple[float, ...]
    """gamma of each class [-]."""
    mean: npt.NDArray[np.float64]
    """Feature means of the training set."""
    std: npt.NDArray[np.float64]
    """Feature stds of the training set (floored)."""
    coef: npt.NDArray[np.float64]
    """Weights, shape (n_classes, n_features)."""
    intercept: npt.NDArray[np.float64]
    """Biases, shape (n_classes,)."""

    def predict_proba(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Class probabilities, shape (n, n_classes), for features of shape (n, n_features) or (n_features,)."""
        z = (np.atleast_2d(x) - self.mean) / self.std
        logits = z @ self.coef.T + self.intercept
        logits -= logits.max(axis=1, keepdims=True)  # softmax without overflow
        p = np.exp(logits)
        proba: npt.NDArray[np.float64] = p / p.sum(axis=1, keepdims=True)
        return proba

    def predict_gamma(self, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Most probable gamma of each row."""
        gamma: npt.NDArray[np.float64] = np.asarray(self.classes)[np.argmax(self.predict_proba(x), axis=1)]
        return gamma

    def to_json(self) -> dict[str, object]:
        """JSON-ready dict (weights and normalisation)."""
        return {
            "features": list(STYLE_FEATURE_NAMES),
            "classes": list(self.classes),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "coef": self.coef.tolist(),
            "intercept": self.intercept.tolist(),
        }


def fit_style_classifier(
    x: npt.NDArray[np.floating[Any]], gammas: npt.NDArray[np.float64], l2: float = L2_PENALTY
) -> StyleClassifier:
    """Fit the multinomial logistic regression by L-BFGS on the mean cross-entropy plus ``l2`` |W|^2."""
    x = np.asarray(x, np.float64)
    classes = STYLE_CLASSES
    y = np.array([classes.index(min(classes, key=lambda c: abs(c - g))) for g in gammas])
    mean = x.mean(axis=0)
    std = np.maximum(x.std(axis=0), 1e-6)
    z = (x - mean) / std
    n, d = z.shape
    k = len(classes)
    onehot = np.eye(k)[y]

    def loss(theta: npt.NDArray[np.float64]) -> tuple[float, npt.NDArray[np.float64]]:
        w = theta[: k * d].reshape(k, d)
        b = theta[k * d :]
        logits = z @ w.T + b
        logits -= logits.max(axis=1, keepdims=True)
        lse = np.log(np.exp(logits).sum(axis=1, keepdims=True))
        logp = logits - lse
        val = -(onehot * logp).sum() / n + l2 * (w * w).sum()
        g = (np.exp(logp) - onehot) / n
        gw = g.T @ z + 2.0 * l2 * w
        return val, np.concatenate([gw.ravel(), g.sum(axis=0)])

    res = minimize(loss, np.zeros(k * d + k), jac=True, method="L-BFGS-B", options={"maxiter": 2000})
    return StyleClassifier(classes, mean, std, res.x[: k * d].reshape(k, d), res.x[k * d :])


def confusion_matrix(true_gamma: npt.NDArray[np.float64], pred_gamma: npt.NDArray[np.float64]) -> npt.NDArray[np.int_]:
    """Counts, rows true class, columns predicted class, in ``STYLE_CLASSES`` order."""
    idx = {c: i for i, c in enumerate(STYLE_CLASSES)}
    cm = np.zeros((len(STYLE_CLASSES), len(STYLE_CLASSES)), int)
    for t, p in zip(true_gamma, pred_gamma, strict=True):
        cm[idx[min(STYLE_CLASSES, key=lambda c: abs(c - t))], idx[float(p)]] += 1
    return cm


def format_confusion(cm: npt.NDArray[np.int_]) -> str:
    """The confusion matrix as a text table."""
    names = ("defensive 0.3", "normal 0.5", "aggressive 0.7")
    lines = ["true \\ predicted " + " ".join(f"{n:>15}" for n in names)]
    for name, row in zip(names, cm, strict=True):
        lines.append(f"{name:<17} " + " ".join(f"{v:>15d}" for v in row))
    acc = np.trace(cm) / max(1, cm.sum())
    lines.append(f"accuracy {acc:.3f} ({np.trace(cm)}/{cm.sum()})")
    return "\n".join(lines)


class ProgressWrap(Protocol):
    """Wraps the trial iterator to show progress (e.g. ``lambda it, total: tqdm(it, total=total)``)."""

    def __call__(self, it: Iterator[TrialTrack], total: int) -> Iterable[TrialTrack]:
        """The same trials, in order."""
        ...


def synthetic_style_data(
    scenario: Scenario,
    indices: range,
    controller: str = "gap_acceptance",
    progress: ProgressWrap | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(features (n, F), true gamma (n,)) of synthetic trials with gamma in ``STYLE_CLASSES`` and tau ~ U[0, 1]."""
    from tgld.trust.data import synthetic_tracks

    it = synthetic_tracks(scenario, indices, controller=controller, gammas=STYLE_CLASSES)
    xs, gs = [], []
    for tr in progress(it, total=len(indices)) if progress else it:
        xs.append(track_style_features(tr.features))
        gs.append(tr.gamma)
    return np.array(xs), np.array(gs)


def save_style_classifier(clf: StyleClassifier, extra: Mapping[str, object], path: Path = DEFAULT_STYLE_MODEL) -> Path:
    """Write the classifier and its metadata as one JSON file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**clf.to_json(), **extra}, indent=2, sort_keys=True) + "\n")
    return path


def load_style_classifier(path: Path = DEFAULT_STYLE_MODEL) -> StyleClassifier:
    """The shipped classifier; ModelWeightsError if missing or not matching this code."""
    path = Path(path)
    if not path.is_file():
        raise ModelWeightsError(
            f"style classifier {path}: file not found; train it with `tgld train-predictor --model style`"
        )
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ModelWeightsError(f"style classifier {path}: unreadable ({err})") from None
    if tuple(d.get("features", ())) != STYLE_FEATURE_NAMES:
        raise ModelWeightsError(
            f"style classifier {path}: trained on features {d.get('features')!r}, this code computes {list(STYLE_FEATURE_NAMES)!r}"
        )
    if tuple(d.get("classes", ())) != STYLE_CLASSES:
        raise ModelWeightsError(
            f"style classifier {path}: classes {d.get('classes')!r}, expected {list(STYLE_CLASSES)!r}"
        )
    k, f = len(STYLE_CLASSES), len(STYLE_FEATURE_NAMES)
    try:
        mean = np.asarray(d["mean"], float).reshape(f)
        std = np.asarray(d["std"], float).reshape(f)
        coef = np.asarray(d["coef"], float).reshape(k, f)
        intercept = np.asarray(d["intercept"], float).reshape(k)
    except (KeyError, ValueError, TypeError) as err:
        raise ModelWeightsError(f"style classifier {path}: weights of the wrong shape or missing ({err})") from None
    if not (np.isfinite(coef).all() and np.isfinite(mean).all() and (std > 0).all()):
        raise ModelWeightsError(f"style classifier {path}: non-finite weights or non-positive std")
    return StyleClassifier(STYLE_CLASSES, mean, std, coef, intercept)
