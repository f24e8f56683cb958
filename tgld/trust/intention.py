"""Monte Carlo intention estimation (paper eqs. 9, 11-15), as pure numpy functions.

Given the predictor's expected accelerations a*_{t+1..t+K} and the noise
variance W, ``Z`` rollouts draw a_k = a*_k + Delta a_k with
Delta a_k ~ N(0, W) independently per step (eq. 9) and integrate them
from the HV's current speed (eq. 10, semi-implicit Euler at the update
step, speed floored at 0).

Reference (the paper leaves it open; our choice): the HV's *nominal
car-following continuation*, i.e. what the HV would do over the horizon if
it ignored the SV: IDM with the parameters of the HV's driving style
(``tgld.drivers.style_idm(gamma)``, Ji et al. headway mapping) against its
current leader extrapolated at constant speed. Delta x_k and Delta v_k
are a rollout's position and speed minus the reference's at step k. A
forward deviation means the HV presses on beyond its nominal following
(it does not let the SV in), a backward one that it drops back (it yields).

Labels (eqs. 11-12 define sets of trajectory points): a rollout is
*forward* when some point lies in F = {Delta x > delta_x or Delta v > delta_v}
and none in B = {Delta x < -eps_x or Delta v < -eps_v}; *backward* in the
mirror case; *uncertain* when it reaches neither set, or both (a rollout
that surges and then drops back shows no committed intention).

Thresholds in units of the driver's noise (our choice; the paper gives
fixed thresholds and leaves their scale open): the estimator passes
``scale`` = sqrt(W / W0), the posterior mean of W over its prior mean, so
the thresholds used are (delta_x, delta_v, eps_x, eps_v) * scale. A
deviation counts as an intention only when it stands out of *this*
driver's own behavioural noise, as a z-score does; at the prior (no
evidence yet) the thresholds are the nominal ones. This is how W, which
the paper updates online "to capture behavioural uncertainty", reaches
p_j: the Monte Carlo spread it sets over the 2 s horizon is far below the
thresholds (W is estimated from one-step residuals), so the rollouts
alone hardly depend on it (docs/trust.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tgld.errors import ParameterError
from tgld.idm import IdmParams, idm_accel_mps2


@dataclass(frozen=True, slots=True)
class IntentionThresholds:
    """Thresholds of eqs. (11)-(12) against the nominal reference."""

    # Defaults (round 6, docs/trust.md, section 7): (8 m, 8 m/s), the best of the same grid scored with the evidence
    # that weighs the HV's steadiness frozen at the last interaction update (lambda 4, TrustConfig.steadiness_weight):
    # cross-validated rho 0.876, (10, 8) 0.876 (tied at three decimals; the first maximum in grid order is kept), (8, 10) 0.874. Round 6's first fit, with
    # the steadiness read after the interaction too, chose (10, 8). Round 5 (eq. 15 alone), for the record: the best of the symmetric grid (tgld bench trust --calibrate) on
    # replays of the TGLD calibration trials 10000-10199 (registration 5's controller, the predictor retrained
    # on the shipped scenario), scored by the 2-fold cross-validated rho of the calibrated p_j: (8 m, 8 m/s),
    # 0.718; (8, 6) 0.713, (6, 6) 0.712, (6, 8) 0.698; round 4's (8, 4) 0.596. Round 4 had (8 m, 4 m/s),
    # round 3 (8 m, 6 m/s), round 2 (6 m, 6 m/s). Nominal values: the estimator multiplies them by
    # sqrt(W / W0), about 0.2-0.5 with the extrapolation's W.
    # Asymmetric thresholds (delta != eps) gained nothing on the earlier drivers, so delta = eps.
    delta_x_m: float = 8.0
    """delta_x: forward position deviation at W = W0 [m]."""
    delta_v_mps: float = 8.0
    """delta_v: forward speed deviation at W = W0 [m/s]."""
    eps_x_m: float = 8.0
    """epsilon_x: backward position deviation at W = W0 [m]."""
    eps_v_mps: float = 8.0
    """epsilon_v: backward speed deviation at W = W0 [m/s]."""

    def __post_init__(self) -> None:
        for name in ("delta_x_m", "delta_v_mps", "eps_x_m", "eps_v_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ParameterError(f"{name}: must be a positive finite number, got {v!r}")


def reference_rollout(
    idm: IdmParams, speed_mps: float, gap_m: float | None, leader_speed_mps: float, steps: int, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Nominal continuation: (x_k - x_0 [m], v_k [m/s]) for k = 1..steps, IDM behind a constant-speed leader."""
    xs = np.empty(steps, np.float32)
    vs = np.empty(steps, np.float32)
    x, v = 0.0, float(speed_mps)
    lead_x = gap_m
    for k in range(steps):
        a = idm_accel_mps2(idm, v, None if lead_x is None else lead_x - x, leader_speed_mps)
        v_new = max(v + a * dt_s, 0.0)
        x += 0.5 * (v + v_new) * dt_s
        v = v_new
        if lead_x is not None:
            lead_x += leader_speed_mps * dt_s
        xs[k], vs[k] = x, v
    return xs, vs


def sample_rollouts(
    a_star: np.ndarray, w_var: float, speed_mps: float, dt_s: float, z: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Z rollouts of eq. (9)-(10): (x_k - x_0, v_k), each of shape (z, K), float32."""
    k = a_star.shape[0]
    noise = rng.standard_normal((z, k), dtype=np.float32)
    acc = a_star[None, :].astype(np.float32) + np.float32(math.sqrt(max(w_var, 0.0))) * noise
    v = np.maximum(np.float32(speed_mps) + np.cumsum(acc, axis=1) * np.float32(dt_s), np.float32(0.0))
    v_prev = np.concatenate([np.full((z, 1), speed_mps, np.float32), v[:, :-1]], axis=1)
    x = np.cumsum(0.5 * (v_prev + v) * np.float32(dt_s), axis=1)
    return x, v


def label_probabilities(
    x: np.ndarray,
    v: np.ndarray,
    x_ref: np.ndarray,
    v_ref: np.ndarray,
    th: IntentionThresholds,
    scale: float = 1.0,
) -> tuple[float, float]:
    """(P(forward), P(backward)) by counting labelled rollouts, eqs. (13)-(14); thresholds times ``scale``."""
    if not (math.isfinite(scale) and scale > 0.0):
        raise ParameterError(f"scale: must be a positive finite number, got {scale!r}")
    dx = x - x_ref[None, :]
    dv = v - v_ref[None, :]
    in_f = ((dx > scale * th.delta_x_m) | (dv > scale * th.delta_v_mps)).any(axis=1)  # eq. (11)
    in_b = ((dx < -scale * th.eps_x_m) | (dv < -scale * th.eps_v_mps)).any(axis=1)  # eq. (12)
    z = x.shape[0]
    p_f = float(np.count_nonzero(in_f & ~in_b)) / z  # eq. (13)
    p_b = float(np.count_nonzero(in_b & ~in_f)) / z  # eq. (14)
    return p_f, p_b
