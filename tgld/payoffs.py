"""Payoffs of the TGLD game: the HV's style-weighted payoff (eq. 4), the SV's payoff (eq. 8) and
its trust reward (eqs. 5-7).

Every function is pure and works elementwise on numpy arrays (or floats), so the controller
evaluates all actions and responses of a decision in a few array operations.

Normalisation (the paper does not give one). Each payoff part is a utility in a fixed range,
1 being best, so the weights lambda_* and k_* alone set the trade-off:

- safety, from the time headway THW: ``U_safe = clip(THW / T_b, -1, 1)``. For THW >= 0 this is
  ``1 - C_safe`` with trasim-python's cost ``C_safe = max(0, 1 - THW/T_b)``, T_b = 1.5 s
  (trasim-python is the public code beside the paper; docs/controller.md, "Payoffs (eqs. 4-8)").
  We extend it below zero: a negative THW means the predicted bodies overlap (a collision),
  which must rank below any merely short headway.
- comfort, from the longitudinal jerk: ``U_com = 1 - min(1, |jerk| / j_ref)``, j_ref = 4 m/s^3
  (trasim-python uses max |jerk| as a cost; Hang et al. 2021 likewise; the cap makes it a
  bounded utility in [0, 1]).
- efficiency, from the speed deviation: ``U_eff = 1 - min(1, |v - v_desired| / v_desired)``
  (trasim-python: ``C_eff = max |v - v_d| / v_d``), in [0, 1].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tgld.errors import ParameterError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Normalisation:
    """Reference values that map THW, jerk and speed deviation onto utilities."""

    thw_ref_s: float = 1.5
    """T_b: time headway at and above which safety is full [s] (trasim-python)."""
    jerk_ref_mps3: float = 4.0
    """|jerk| at and above which comfort is zero [m/s^3]."""

    def __post_init__(self) -> None:
        for name in ("thw_ref_s", "jerk_ref_mps3"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f"{name}: must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class HvWeights:
    """lambda_* of eq. (4); defaults after trasim-python (k_sf = 2, k_com = k_eff = 0.5)."""

    lambda_safe: float = 2.0
    """Weight of the safety payoff [-]."""
    lambda_eff: float = 0.5
    """Weight of the efficiency payoff [-]."""
    lambda_com: float = 0.5
    """Weight of the comfort payoff [-]."""


@dataclass(frozen=True, slots=True)
class SvWeights:
    """k_* of eq. (8) and xi_* of eq. (5)."""

    k_safe: float = 2.0
    """Weight of the SV's safety payoff [-]."""
    k_eff: float = 1.0
    """Weight of the SV's efficiency payoff (speed and merge progress) [-]."""
    k_com: float = 0.5
    """Weight of the SV's comfort payoff [-]."""
    k_trust: float = 1.0
    """Weight of the trust reward U_trust [-]; 0 in the baseline without trust-awareness."""
    xi_1: float = 0.5
    """Weight of U_trust,1, minimising the impact on the FV (eq. 6) [-]."""
    xi_2: float = 0.5
    """Weight of U_trust,2, the SV's own predictability (eq. 7) [-]."""


@dataclass(frozen=True, slots=True)
class PayoffWeights:
    """All payoff weights and normalisation in one record."""

    hv: HvWeights = HvWeights()
    """The HV's lambda_* (eq. 4)."""
    sv: SvWeights = SvWeights()
    """The SV's k_* and xi_* (eqs. 5, 8)."""
    norm: Normalisation = Normalisation()
    """Normalisation of THW, jerk and speed."""


def u_safe(thw_s: npt.ArrayLike, norm: Normalisation) -> FloatArray:
    """Safety utility from a time headway [s]: clip(THW / T_b, -1, 1) [-]."""
    return np.asarray(np.minimum(np.maximum(np.asarray(thw_s, dtype=float) / norm.thw_ref_s, -1.0), 1.0))


def u_comfort(jerk_mps3: npt.ArrayLike, norm: Normalisation) -> FloatArray:
    """Comfort utility from a jerk [m/s^3]: 1 - min(1, |jerk| / j_ref) [-]."""
    return np.asarray(1.0 - np.minimum(1.0, np.abs(np.asarray(jerk_mps3, dtype=float)) / norm.jerk_ref_mps3))


def u_efficiency(speed_mps: npt.ArrayLike, desired_speed_mps: float | FloatArray) -> FloatArray:
    """Efficiency utility from a speed [m/s]: 1 - min(1, |v - v_d| / v_d) [-] (v_d may be an array)."""
    return np.asarray(
        1.0 - np.minimum(1.0, np.abs(np.asarray(speed_mps, dtype=float) - desired_speed_mps) / desired_speed_mps)
    )


def style_weights(gamma: float, w: HvWeights) -> tuple[float, float, float]:
    """Eq. (4) weights (safety, efficiency, comfort) for driving style ``gamma`` in [0, 1].

    (1 - gamma) lambda_safe, gamma lambda_eff, (1 - |1 - 2 gamma|) lambda_com: a defensive driver
    (gamma = 0.3) weighs safety most, an aggressive one (0.7) efficiency; comfort peaks at 0.5.
    """
    if not 0.0 <= gamma <= 1.0:
        raise ParameterError(f"gamma: must be in [0, 1], got {gamma!r}")
    return (1.0 - gamma) * w.lambda_safe, gamma * w.lambda_eff, (1.0 - abs(1.0 - 2.0 * gamma)) * w.lambda_com


def hv_payoff(gamma: float, us: npt.ArrayLike, ue: npt.ArrayLike, uc: npt.ArrayLike, w: HvWeights) -> FloatArray:
    """Eq. (4): U_FV = (1-g) l_safe U_safe + g l_eff U_eff + (1-|1-2g|) l_com U_com [-]."""
    ws, we, wc = style_weights(gamma, w)
    return np.asarray(
        ws * np.asarray(us, dtype=float) + we * np.asarray(ue, dtype=float) + wc * np.asarray(uc, dtype=float)
    )


def follower_payoffs(
    gamma: float, us: npt.ArrayLike, ue: npt.ArrayLike, uc: npt.ArrayLike, w: PayoffWeights
) -> tuple[FloatArray, FloatArray]:
    """A follower's payoff as an HV, eq. (4), and as an AV, eq. (8) without trust reward, at once.

    The same numbers as ``hv_payoff(gamma, us, ue, uc, w.hv)`` and ``sv_payoff(us, ue, uc, 0.0,
    w.sv)`` (whose trust term is then 0): both are weighted sums of the same three utilities, so
    they are evaluated as one stacked array operation per term [-].
    """
    ws, we, wc = style_weights(gamma, w.hv)
    k = w.sv
    u_s, u_e, u_c = (np.asarray(x, dtype=float) for x in (us, ue, uc))
    nd = max(u_s.ndim, u_e.ndim, u_c.ndim)
    coef = np.array([[ws, k.k_safe], [we, k.k_eff], [wc, k.k_com]]).reshape((3, 2) + (1,) * nd)
    u = coef[0] * u_s + coef[1] * u_e + coef[2] * u_c  # eq. (4) in row 0, eq. (8) in row 1
    return u[0], u[1]


def logit_probs(u: npt.ArrayLike, beta: float, axis: int = -1) -> FloatArray:
    """Eq. (6): logit (quantal) response, P = exp(U/beta) / sum exp(U/beta) along ``axis``.

    ``beta`` > 0 is the temperature (beta -> 0: best response; large beta: uniform). The maximum
    is subtracted before exp, so huge payoffs or tiny beta never overflow (public code around
    the paper, with beta = 0.01, overflows without it). Entries of -inf (infeasible options) get 0; a
    slice with no finite entry gets a uniform distribution.
    """
    if not (beta > 0.0 and math.isfinite(beta)):
        raise ParameterError(f"beta: must be a finite number > 0, got {beta!r}")
    z = np.asarray(u, dtype=float) / beta
    m = z.max(axis=axis, keepdims=True)
    if np.isfinite(m).all():
        # Every slice has a finite maximum, so its sum is at least exp(0) = 1: no guard needed.
        e = np.exp(z - m)
        return np.asarray(e / e.sum(axis=axis, keepdims=True))
    m = np.where(np.isfinite(m), m, 0.0)
    e = np.exp(z - m)
    s = e.sum(axis=axis, keepdims=True)
    n = z.shape[axis]
    return np.where(s > 0.0, e / np.where(s > 0.0, s, 1.0), 1.0 / n)


def trust_1(probs: npt.ArrayLike, favourable: npt.ArrayLike, axis: int = -1) -> FloatArray:
    """Eq. (6) summed over the favourable responses: P(FV responds favourably | S, SV action) [-].

    ``favourable`` is a boolean mask over the response axis.
    """
    return np.asarray(np.where(favourable, probs, 0.0).sum(axis=axis), dtype=float)


def predictability_gap(probs: npt.ArrayLike, axis: int = -1) -> FloatArray:
    """Eq. (7): P(most likely SV action) - P(second most likely SV action) [-]."""
    p = np.sort(np.asarray(probs, dtype=float), axis=axis)
    return np.asarray(np.take(p, -1, axis=axis) - np.take(p, -2, axis=axis))


def trust_2(probs: npt.ArrayLike, axis: int = -1) -> FloatArray:
    """Eq. (7) per action: P(a) - max over a' != a of P(a') [-], in [-1, 1].

    For the most likely action this is exactly eq. (7) (first minus second); any other action
    scores below zero. Taking action a is thus rewarded when an observer who knows the SV's
    payoffs finds a clearly the most likely thing for the SV to do.
    """
    p = np.asarray(probs, dtype=float)
    if p.ndim == 1 and p.size >= 2:
        # One distribution (the controller's case): the same comparisons and subtractions on floats.
        vals = p.tolist()
        second_v, first_v = sorted(vals)[-2:]
        n_top = sum(v >= first_v for v in vals)
        return np.array([v - (second_v if v >= first_v and n_top == 1 else first_v) for v in vals])
    s = np.sort(p, axis=axis)
    if axis in (-1, p.ndim - 1):
        first, second = s[..., -1:], s[..., -2:-1]
    else:
        first, second = np.take(s, [-1], axis=axis), np.take(s, [-2], axis=axis)
    # The best other action is the first, unless a itself is the first (ties count as other).
    is_first = p >= first
    n_first = is_first.sum(axis=axis, keepdims=True)
    best_other = np.where(is_first & (n_first == 1), second, first)
    return p - best_other


def trust_reward(u1: npt.ArrayLike, u2: npt.ArrayLike, w: SvWeights) -> FloatArray:
    """Eq. (5): U_trust = xi_1 U_trust,1 + xi_2 U_trust,2 [-]."""
    return np.asarray(w.xi_1 * np.asarray(u1, dtype=float) + w.xi_2 * np.asarray(u2, dtype=float))


def sv_payoff(us: npt.ArrayLike, ue: npt.ArrayLike, uc: npt.ArrayLike, ut: npt.ArrayLike, w: SvWeights) -> FloatArray:
    """Eq. (8): U_SV = k_safe U_safe + k_eff U_eff + k_com U_com + k_trust U_trust [-]."""
    f = np.asarray
    return f(
        w.k_safe * f(us, dtype=float)
        + w.k_eff * f(ue, dtype=float)
        + w.k_com * f(uc, dtype=float)
        + w.k_trust * f(ut, dtype=float)
    )


__all__ = [
    "HvWeights",
    "Normalisation",
    "PayoffWeights",
    "SvWeights",
    "follower_payoffs",
    "hv_payoff",
    "logit_probs",
    "predictability_gap",
    "style_weights",
    "sv_payoff",
    "trust_1",
    "trust_2",
    "trust_reward",
    "u_comfort",
    "u_efficiency",
    "u_safe",
]
