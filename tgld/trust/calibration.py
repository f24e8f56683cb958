"""Calibration of the raw trust estimate (eq. 15) onto the trust scale.

Eq. (15) gives ``p_j = P(forward) + P(backward)``: a frequency of decisive
Monte Carlo rollouts. Its rank follows trust, but its scale is the
estimator's, not the driver's (the raw value sat near 0.35 for trusting and
0.14 for distrusting drivers). Once ``p_j`` weighs the HV's cooperative
response as a probability, its scale matters, so we map the raw value onto
trust with a monotone calibration.

Our choice (the paper is silent): isotonic regression (pool-adjacent-violators)
of the target trust on the raw value, then linear interpolation between the
fitted blocks' centres, flat beyond the ends. Isotonic because the only thing
we are sure of is monotonicity: a higher raw value never means less trust.
Linear between knots so a small change in the raw value never jumps.

What is mapped (format 2, round 4): the *evidence* of the running mean, m, the mean of eq. (15)
over the interaction, not the running mean with its prior. Since round 6 the evidence may add the
HV's steadiness, e = (m + lambda u) / (1 + lambda) (``tgld.trust.estimator.evidence``); the file
records its lambda (``CalibrationMeta.steadiness_weight``; None when absent: a file of rounds 4-5, which
mapped m at its own thresholds, and which an estimator of round 6 refuses). The estimator weighs the calibrated
evidence with the paper's prior 0.5 (``tgld.trust.estimator.calibrated_trust``), so p_j starts
at 0.5. Format 1 mapped the whole running mean and sent the prior, raw 0.5, beyond the fitted
range, to the top knot (every trial started at p_j = 0.96); a format-1 file is refused with the
command that refits it.

The target is the trial's trust: the latent trust of synthetic drivers, or a
participant's normalised questionnaire score in a live study
(``tgld calibrate-trust``). Pure: numbers in, a frozen record out; reading and
writing the JSON file are explicit functions.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from tgld.errors import ParameterError

CALIBRATION_FORMAT = "tgld-trust-calibration/2"
"""Format tag written into, and required from, a calibration file (2: the map of the evidence, m in rounds 4-5, e since round 6)."""
_FORMAT_1 = "tgld-trust-calibration/1"


@dataclass(frozen=True, slots=True)
class CalibrationMeta:
    """Where a calibration came from."""

    source: str
    """What it was fitted on, e.g. ``"simulate seeds 10000-10199, controller tgld"`` or a study name."""
    n: int
    """Number of (raw, target) pairs fitted."""
    fitted_at: str
    """When it was fitted (ISO 8601 UTC, supplied by the caller: the core reads no clock)."""
    rmse: float
    """Root mean square error of the calibrated value against the target on the fitted pairs [-]."""
    mae: float
    """Mean absolute error of the calibrated value against the target on the fitted pairs [-]."""
    rmse_identity: float
    """The same RMSE without calibration (raw value against the target) [-]."""
    target: str
    """Name of the target, e.g. ``"trust_latent"`` or ``"trust_score"``."""
    scenario_sha256: str = ""
    """SHA-256 of the scenario file the fitted trials ran (empty when unknown, e.g. a live study's export)."""
    estimator: str = ""
    """The estimator settings the raw values came from (thresholds, n0, window), when known."""
    steadiness_weight: float | None = None
    """lambda of the evidence e = (m + lambda u) / (1 + lambda) the raw values are (``TrustConfig.steadiness_weight``);
    an estimator refuses a calibration of another lambda. None: the file predates round 6 (it mapped m, at the
    thresholds of its round, which the shipped ones are not), and an estimator refuses it too."""


@dataclass(frozen=True, slots=True)
class TrustCalibration:
    """A monotone non-decreasing map from raw p_j to trust, linear between knots."""

    knots_raw: tuple[float, ...]
    """Raw p_j at the knots, strictly increasing, in [0, 1]."""
    knots_trust: tuple[float, ...]
    """Calibrated trust at the knots, non-decreasing, in [0, 1]."""
    meta: CalibrationMeta
    """Provenance of the fit."""

    def __post_init__(self) -> None:
        x = np.asarray(self.knots_raw, dtype=float)
        y = np.asarray(self.knots_trust, dtype=float)
        if x.size == 0 or x.size != y.size:
            raise ParameterError("trust calibration: knots_raw and knots_trust must be non-empty and of equal length")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ParameterError("trust calibration: knots must be finite")
        if np.any(np.diff(x) <= 0.0):
            raise ParameterError("trust calibration: knots_raw must be strictly increasing")
        if np.any(np.diff(y) < 0.0):
            raise ParameterError("trust calibration: knots_trust must be non-decreasing (the map is monotone)")
        if x.min() < 0.0 or x.max() > 1.0 or y.min() < 0.0 or y.max() > 1.0:
            raise ParameterError("trust calibration: knots must lie in [0, 1]")

    def apply(self, raw: float) -> float:
        """Calibrated trust of one raw p_j (clipped to [0, 1] first)."""
        return float(np.interp(min(1.0, max(0.0, raw)), self.knots_raw, self.knots_trust))

    def apply_array(self, raw: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Calibrated trust of an array of raw values."""
        r = np.clip(np.asarray(raw, dtype=float), 0.0, 1.0)
        out: npt.NDArray[np.float64] = np.interp(r, self.knots_raw, self.knots_trust).astype(np.float64)
        return out


def isotonic_fit(
    x: npt.ArrayLike, y: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Pool-adjacent-violators: blocks of the least-squares non-decreasing fit of ``y`` on ``x``.

    Returns (block mean x, block mean y, block size), ordered by x. Ties in x are pooled first, so
    equal raw values always get one calibrated value.
    """
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    order = np.argsort(xa, kind="stable")
    xs, ys = xa[order], ya[order]
    ux, start = np.unique(xs, return_index=True)
    counts = np.diff(np.append(start, xs.size))
    sums_y = np.add.reduceat(ys, start)
    # Stack of blocks: (sum x, sum y, count).
    bx: list[float] = []
    by: list[float] = []
    bn: list[int] = []
    for xv, sy, c in zip(ux, sums_y, counts, strict=True):
        bx.append(float(xv) * int(c))
        by.append(float(sy))
        bn.append(int(c))
        while len(bn) >= 2 and by[-2] / bn[-2] > by[-1] / bn[-1]:
            y_last, x_last, n_last = by.pop(), bx.pop(), bn.pop()
            by[-1] += y_last
            bx[-1] += x_last
            bn[-1] += n_last
    n = np.asarray(bn, dtype=np.int64)
    return np.asarray(bx) / n, np.asarray(by) / n, n


def fit_trust_calibration(
    raw: npt.ArrayLike,
    target: npt.ArrayLike,
    *,
    source: str,
    fitted_at: str,
    target_name: str = "trust",
    n_min: int = 20,
    scenario_sha256: str = "",
    estimator: str = "",
    steadiness_weight: float = 0.0,
) -> TrustCalibration:
    """Fit the isotonic calibration of ``target`` (trust in [0, 1]) on ``raw`` (the estimator's evidence in [0, 1],
    computed with ``steadiness_weight``)."""
    r = np.asarray(raw, dtype=float).ravel()
    t = np.asarray(target, dtype=float).ravel()
    if r.size != t.size:
        raise ParameterError(f"trust calibration: {r.size} raw values but {t.size} targets")
    ok = np.isfinite(r) & np.isfinite(t)
    r, t = r[ok], t[ok]
    if r.size < n_min:
        raise ParameterError(f"trust calibration: {r.size} usable pairs, at least {n_min} needed")
    if r.min() < 0.0 or r.max() > 1.0 or t.min() < 0.0 or t.max() > 1.0:
        raise ParameterError("trust calibration: raw values and targets must lie in [0, 1]")
    kx, ky, _ = isotonic_fit(r, t)
    if kx.size == 1:
        # One block (no monotone signal): a flat map at the target's mean, over the raw range.
        kx = np.array([0.0, 1.0])
        ky = np.array([ky[0], ky[0]])
    fitted = np.interp(r, kx, ky)
    meta = CalibrationMeta(
        source=source,
        n=int(r.size),
        fitted_at=fitted_at,
        rmse=float(math.sqrt(np.mean((fitted - t) ** 2))),
        mae=float(np.mean(np.abs(fitted - t))),
        rmse_identity=float(math.sqrt(np.mean((r - t) ** 2))),
        target=target_name,
        scenario_sha256=scenario_sha256,
        estimator=estimator,
        steadiness_weight=float(steadiness_weight),
    )
    return TrustCalibration(tuple(float(v) for v in kx), tuple(float(v) for v in ky), meta)


def calibration_to_json(cal: TrustCalibration) -> str:
    """The calibration as a JSON document."""
    doc = {
        "format": CALIBRATION_FORMAT,
        "knots_raw": list(cal.knots_raw),
        "knots_trust": list(cal.knots_trust),
        "meta": asdict(cal.meta),
    }
    return json.dumps(doc, indent=2) + "\n"


def calibration_from_json(text: str) -> TrustCalibration:
    """Parse a calibration JSON document; a malformed one is a ``ParameterError`` naming the problem."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParameterError(f"trust calibration: not JSON ({exc})") from None
    if isinstance(doc, dict) and doc.get("format") == _FORMAT_1:
        raise ParameterError(
            f"trust calibration: format {_FORMAT_1!r} maps the running mean with its prior, which the estimator "
            "no longer calibrates (it maps the evidence mean, docs/trust.md 'Round 4'); refit it with "
            "`tgld calibrate-trust` or `tgld bench trust --fit-calibration`"
        )
    if not isinstance(doc, dict) or doc.get("format") != CALIBRATION_FORMAT:
        raise ParameterError(f"trust calibration: expected format {CALIBRATION_FORMAT!r}")
    try:
        lam = doc["meta"].get("steadiness_weight")
        if lam is not None and not (
            isinstance(lam, int | float) and not isinstance(lam, bool) and math.isfinite(lam) and lam >= 0.0
        ):
            raise ParameterError(f"trust calibration: meta.steadiness_weight must be a number >= 0, got {lam!r}")
        meta = CalibrationMeta(**doc["meta"])
        return TrustCalibration(
            tuple(float(v) for v in doc["knots_raw"]), tuple(float(v) for v in doc["knots_trust"]), meta
        )
    except (KeyError, TypeError) as exc:
        raise ParameterError(f"trust calibration: missing or bad field ({exc})") from None


def save_calibration(cal: TrustCalibration, path: Path) -> None:
    """Write the calibration to ``path`` (JSON)."""
    path.write_text(calibration_to_json(cal), encoding="utf-8")


def load_calibration(path: Path) -> TrustCalibration:
    """Read a calibration written by ``save_calibration``."""
    return calibration_from_json(path.read_text(encoding="utf-8"))


__all__ = [
    "CALIBRATION_FORMAT",
    "CalibrationMeta",
    "TrustCalibration",
    "calibration_from_json",
    "calibration_to_json",
    "fit_trust_calibration",
    "isotonic_fit",
    "load_calibration",
    "save_calibration",
]
