"""The online trust estimator (paper Sec. II-D) as a ``tgld.episode.TrustModel``.

One update (at the trust rate, 10 Hz):

1. observe the HV's feature vector and push it into the history window
   (the window starts filled with copies of the first observation);
2. residual of the previous one-step prediction, e = a_t - a*_t, updates
   the inverse-gamma posterior of W (``tgld.trust.noise``);
3. the LSTM encodes the history once and returns a*_{t+1..t+K} (eq. 10);
4. during the interaction only, Z Monte Carlo rollouts with W = E[W] are
   labelled against the HV's nominal continuation
   (``tgld.trust.intention``) with the thresholds scaled by
   sqrt(W / W0), i.e. in units of the driver's own noise, giving
   p_hat = P(forward) + P(backward) (eq. 15);
5. smoothing: p_j is the running mean of p_hat over the interaction with
   the paper's initial value 0.5 (or an earlier drive's p_j, ``with_prior``)
   as a prior p0 worth ``prior_weight`` updates,
   p_j = (n0 * p0 + sum p_hat) / (n0 + n). A running mean, not an
   exponential filter, because trust is the driver's attitude over the
   interaction, while p_hat flickers with the phase of the manoeuvre
   (approach, response, following). p_j starts at p0 and holds outside
   the interaction.
6. evidence (round 6): e = (m + lambda u) / (1 + lambda), with m = sum p_hat / n
   the mean of eq. (15) over the interaction so far (``TrustState.evidence_mean``)
   and u = W0 / (W0 + W) the steadiness of W's posterior at the last
   interaction update, frozen with m when the interaction ends (``evidence``; lambda = ``TrustConfig.steadiness_weight``, 0 gives m). It is the
   "raw" value the estimator reports;
7. calibration (when one is loaded, ``tgld.trust.calibration``): the
   evidence, not the prior, is mapped onto the trust scale,
   p_j = (n0 * p0 + n * c(e)) / (n0 + n). So p_j is the prior (the paper's 0.5) until
   evidence arrives and moves onto the calibrated value as it accumulates;
   with c the identity and lambda = 0 it is the uncalibrated running mean of step 5.

The interaction is the time the SV's left blinker is on and the SV is
within ``interaction_range_m`` of the HV: what the driver responds to,
for at most ``response_window_s`` (13 s) from the blinker's first update:
the HV's response to the signalled intention (docs/trust.md).

State in, state out: ``update`` never mutates; randomness is the
injected generator. ``step_with_prediction`` is the pure core, which the
offline replay (calibration) shares with the online path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Protocol

import numpy as np
import numpy.typing as npt

from tgld.controllers import TrustEvidence
from tgld.drivers import style_idm as _style_idm
from tgld.errors import ParameterError
from tgld.idm import IdmParams
from tgld.sim import World
from tgld.trust.calibration import TrustCalibration
from tgld.trust.features import N_FEATURES, NO_LEADER_GAP_M, world_features
from tgld.trust.intention import IntentionThresholds, label_probabilities, reference_rollout, sample_rollouts
from tgld.trust.noise import NoisePrior, ig_mean, ig_update

INITIAL_TRUST = 0.5
"""p_j before any evidence (paper Sec. II-D)."""
STEADINESS_WEIGHT_DEFAULT = 4.0
"""lambda of ``TrustConfig.steadiness_weight`` (round 6, docs/trust.md)."""

NOISE_RESIDUAL_CONSTANT_JERK = "constant_jerk"
"""W's residual against the local extrapolation 2 a_{t-1} - a_{t-2} (the default, round 3)."""
NOISE_RESIDUAL_PREDICTOR = "predictor"
"""W's residual against the LSTM's one-step prediction (rounds 1-2)."""
NOISE_RESIDUALS = (NOISE_RESIDUAL_CONSTANT_JERK, NOISE_RESIDUAL_PREDICTOR)

_I_SPEED, _I_ACCEL, _I_GAP, _I_LEAD_REL, _I_SV_DX, _I_SV_DY, _I_SV_REL, _I_BLINK = range(N_FEATURES)


@lru_cache(maxsize=64)
def style_idm(gamma: float) -> IdmParams:
    """IDM parameters of the nominal reference for style ``gamma`` (cached: called at every update)."""
    return _style_idm(gamma)


class ActionPredictor(Protocol):
    """What the estimator needs of the learned predictor (``tgld.trust.predictor.Predictor``)."""

    history: int
    horizon: int
    step_s: float

    def predict(self, window: np.ndarray) -> np.ndarray:
        """a*_{t+1..t+K} [m/s^2] for one (history, features) window."""


@dataclass(frozen=True, slots=True)
class TrustConfig:
    """The estimator's choices (docs/trust.md explains each)."""

    z_samples: int = 100
    """Z, Monte Carlo rollouts per update [-]."""
    horizon_steps: int = 20
    """H in updates (2.0 s at 10 Hz); at most the predictor's horizon."""
    thresholds: IntentionThresholds = field(default_factory=IntentionThresholds)
    """delta_x, delta_v, eps_x, eps_v of eqs. (11)-(12), nominal: applied times sqrt(W / W0) (``noise_scaled_thresholds``)."""
    noise: NoisePrior = field(default_factory=NoisePrior)
    """Inverse-gamma prior of W and its forgetting factor."""
    prior_weight: float = 20.0
    """n0: weight of the initial 0.5 in the running mean, in updates (2 s of evidence at 10 Hz)."""
    steadiness_weight: float = STEADINESS_WEIGHT_DEFAULT
    """lambda: the weight of the HV's steadiness u = W0 / (W0 + W) beside the mean m of eq. (15) in the evidence
    e = (m + lambda u) / (1 + lambda) that the calibration maps (``evidence``) [-]; 0 gives eq. (15) alone (rounds
    1-5). Our choice (round 6, docs/trust.md): the paper updates W online "to capture behavioral uncertainty", and
    eq. (15) counts uncertain behaviour against trust, but half the calibration trials never cross a threshold
    (m = 0) and m cannot rank them; W does. Chosen on the calibration trials by cross-validation."""
    interaction_range_m: float = 150.0
    """The SV counts as interacting within this longitudinal distance of the HV [m] (the SV's perception range)."""
    response_window_s: float | None = 13.0
    """The interaction lasts at most this long from the blinker's first update [s]: the HV's response to the
    signalled intention, as the paper's Fig. 3 plots it (0-13 s from the intention). None: while the blinker is on.
    Our choice (docs/trust.md): since the intention forms on entering the acceleration lane, the blinker can stay
    on for 20-30 s while the SV waits, and later updates read settled following, not a response."""
    noise_scaled_thresholds: bool = True
    """Scale the thresholds by sqrt(W / W0) (W0 the prior mean of W), so a deviation must stand out of this
    driver's own noise to count as an intention (our choice, docs/trust.md); False gives fixed thresholds."""
    noise_residual: str = NOISE_RESIDUAL_CONSTANT_JERK
    """Which one-step prediction a*_t the residual e_t = a_t - a*_t of W's update (eq. 9) is taken against:
    ``"constant_jerk"`` (2 a_{t-1} - a_{t-2}, the local extrapolation of the observed acceleration) or
    ``"predictor"`` (the LSTM's first step, rounds 1-2). Our choice (round 3, docs/trust.md): the LSTM's
    one-step error is mostly its own approximation error, about equal for steady and noisy drivers
    (rank correlation of its W with tau -0.25 on the calibration trials), while the extrapolation's residual
    is the driver's behavioural noise (-0.79). The LSTM still gives a*_{t+1..t+K} for the rollouts."""

    def __post_init__(self) -> None:
        if self.noise_residual not in NOISE_RESIDUALS:
            raise ParameterError(f"noise_residual: must be one of {NOISE_RESIDUALS}, got {self.noise_residual!r}")
        if self.z_samples < 1:
            raise ParameterError(f"z_samples: must be >= 1, got {self.z_samples!r}")
        if self.horizon_steps < 1:
            raise ParameterError(f"horizon_steps: must be >= 1, got {self.horizon_steps!r}")
        if not self.prior_weight >= 0.0:
            raise ParameterError(f"prior_weight: must be >= 0, got {self.prior_weight!r}")
        if not (math.isfinite(self.steadiness_weight) and self.steadiness_weight >= 0.0):
            raise ParameterError(f"steadiness_weight: must be a finite number >= 0, got {self.steadiness_weight!r}")
        if self.response_window_s is not None and not (
            math.isfinite(self.response_window_s) and self.response_window_s > 0.0
        ):
            raise ParameterError(
                f"response_window_s: must be a positive finite number or None, got {self.response_window_s!r}"
            )


@dataclass(frozen=True, slots=True)
class TrustState:
    """The estimator's memory between updates."""

    history: np.ndarray | None = None
    """Last ``history`` feature vectors, oldest first, shape (history, features); None before the first update."""
    alpha: float = 3.0
    """Inverse-gamma shape of W's posterior [-]."""
    beta: float = 0.02
    """Inverse-gamma scale of W's posterior [(m/s^2)^2]."""
    next_accel_pred_mps2: float = float("nan")
    """a*_{t+1} predicted at the last update, compared with the next observation [m/s^2]."""
    p_sum: float = 0.0
    """Sum of p_hat over the interaction updates so far [-]."""
    steadiness_u: float = INITIAL_TRUST
    """u = W0 / (W0 + W) at the last interaction update [-] (0.5 before any): the evidence's steadiness part,
    frozen with m when the interaction ends, so p_j holds outside the interaction as it always did."""
    n_interaction: int = 0
    """Interaction updates so far."""
    prior_trust: float = INITIAL_TRUST
    """p_j before any evidence, the prior of the running mean, on the trust scale [-]: the paper's 0.5, or what an
    earlier drive of the same driver left (``OnlineTrustEstimator.with_prior``)."""
    p_j: float = INITIAL_TRUST
    """The running mean of eq. (15) with the prior, (n0 * 0.5 + sum p_hat) / (n0 + n) [-]: the estimator's p_j
    when it has no calibration and lambda = 0 (``OnlineTrustEstimator.trust`` gives p_j in every case)."""
    p_forward: float = float("nan")
    """P(forward) of the last interaction update [-], eq. (13)."""
    p_backward: float = float("nan")
    """P(backward) of the last interaction update [-], eq. (14)."""
    residual_mps2: float = float("nan")
    """Last one-step residual a_t - a*_t [m/s^2]."""
    updates_since_signal: int = -1
    """Updates since the first update with the SV's left blinker on (0 at that update; -1 before it)."""

    @property
    def w_var(self) -> float:
        """Posterior mean of W [(m/s^2)^2]."""
        return ig_mean(self.alpha, self.beta)

    @property
    def evidence_mean(self) -> float:
        """m, the mean of eq. (15)'s p_hat over the interaction updates so far; 0.5 before any [-].

        One part of the evidence (``evidence``), which the calibration maps; the whole of it when lambda = 0."""
        return self.p_sum / self.n_interaction if self.n_interaction > 0 else INITIAL_TRUST


def steadiness(w_var_mps2_sq: float | npt.ArrayLike, prior_var_mps2_sq: float) -> npt.NDArray[np.float64]:
    """u = W0 / (W0 + W): 1/2 at the prior, towards 1 for a steady driver and 0 for a noisy one [-]."""
    w = np.asarray(w_var_mps2_sq, dtype=np.float64)
    return prior_var_mps2_sq / (prior_var_mps2_sq + w)


def combine_evidence(
    evidence_mean: npt.ArrayLike, steadiness_u: npt.ArrayLike, steadiness_weight: float
) -> npt.NDArray[np.float64]:
    """e = (m + lambda u) / (1 + lambda) in [0, 1]: eq. (15)'s mean m and the steadiness u weighed together."""
    m = np.asarray(evidence_mean, dtype=np.float64)
    u = np.asarray(steadiness_u, dtype=np.float64)
    return (m + steadiness_weight * u) / (1.0 + steadiness_weight)


def evidence_of_trials(
    evidence_mean: npt.ArrayLike, steadiness_u: npt.ArrayLike, n_interaction: npt.ArrayLike, steadiness_weight: float
) -> npt.NDArray[np.float64]:
    """``evidence`` of many trials at once (the bench's cross-validation): e where n > 0, the prior 0.5 where n = 0."""
    n = np.asarray(n_interaction)
    return np.where(n > 0, combine_evidence(evidence_mean, steadiness_u, steadiness_weight), INITIAL_TRUST)


def evidence_parts(state: TrustState) -> TrustEvidence:
    """The parts (m, u, n) of the trial's evidence: m the mean of eq. (15) over the n interaction updates so far,
    u = W0 / (W0 + W) the steadiness of W's posterior at the last of them (``TrustState.steadiness_u``).

    Before any interaction update both parts are the prior 0.5, so ``combine_evidence(m, u, lambda)`` is
    ``evidence``'s 0.5 whatever lambda (W is not evidence until the interaction starts). After the interaction
    both hold: W's posterior keeps learning the driver's noise, but the evidence, like m, is of the interaction."""
    n = state.n_interaction
    if n == 0:
        return TrustEvidence(INITIAL_TRUST, INITIAL_TRUST, 0)
    return TrustEvidence(state.evidence_mean, state.steadiness_u, n)


def evidence(cfg: TrustConfig, state: TrustState) -> float:
    """The trial's evidence e, what the calibration maps and the estimator reports as "raw"; 0.5 before any.

    e = (m + lambda u) / (1 + lambda) with m the mean of eq. (15) over the interaction updates so far and
    u = W0 / (W0 + W) the steadiness of W's posterior at the last of them (``TrustConfig.steadiness_weight``);
    lambda = 0 gives m, eq. (15) alone."""
    if state.n_interaction == 0:
        return INITIAL_TRUST
    parts = evidence_parts(state)
    return float(combine_evidence(parts.evidence_mean, parts.steadiness, cfg.steadiness_weight))


def weigh_with_prior(
    calibrated_evidence: npt.ArrayLike,
    n_interaction: npt.ArrayLike,
    prior_weight: float,
    prior_trust: float = INITIAL_TRUST,
) -> npt.NDArray[np.float64]:
    """(n0 * p0 + n * c(e)) / (n0 + n): the calibrated evidence ``c(e)`` of ``n`` updates weighed with the
    prior p0 (0.5 unless given) of weight ``n0`` (``calibrated_trust``; elementwise, as the bench's
    cross-validation scores it)."""
    c = np.asarray(calibrated_evidence, dtype=np.float64)
    n = np.asarray(n_interaction, dtype=np.float64)
    w = prior_weight + n
    # n0 = 0 with no update yet: no evidence and a weightless prior; p_j is the prior, as ``calibrated_trust`` gives.
    return np.where(w > 0.0, (prior_weight * prior_trust + n * c) / np.where(w > 0.0, w, 1.0), prior_trust)


def calibrated_trust(calibration: TrustCalibration | None, cfg: TrustConfig, state: TrustState) -> float:
    """p_j on the trust scale: (n0 * p0 + n * c(e)) / (n0 + n), the running mean with its evidence calibrated.

    ``e`` is ``evidence`` (m itself when lambda = 0); ``calibration`` None is the identity map; p0 is the state's
    ``prior_trust`` (0.5 unless ``OnlineTrustEstimator.with_prior``).

    Our choice (the paper is silent; docs/trust.md, "Round 4"): the prior is the paper's initial trust 0.5,
    already on the trust scale, and the calibration ``c`` maps only the evidence, the mean ``m`` of eq. (15)
    over the interaction. A map of the whole running mean (rounds 2-3) sent the prior, raw 0.5, beyond the
    fitted raw range (end-of-interaction values 0.07-0.43), where it was clamped to the top knot: every trial
    started at p_j = 0.96. Here p_j is 0.5 until evidence arrives and is weighed with the evidence exactly
    as in the uncalibrated running mean (``c`` the identity gives it back).
    """
    n = state.n_interaction
    if n == 0:
        return state.prior_trust
    e = evidence(cfg, state)
    c = e if calibration is None else float(calibration.apply(e))
    return float(weigh_with_prior(c, n, cfg.prior_weight, state.prior_trust))


def push_history(history: np.ndarray | None, feats: np.ndarray, length: int) -> np.ndarray:
    """The window with ``feats`` appended and the oldest row dropped (a new array)."""
    if history is None:
        return np.repeat(feats[None, :].astype(np.float32), length, axis=0)
    out = np.empty_like(history)
    out[:-1] = history[1:]
    out[-1] = feats
    return out


def interacting(feats: np.ndarray, range_m: float) -> bool:
    """Whether the SV's left blinker is on and the SV is within ``range_m`` of the HV."""
    return bool(feats[_I_BLINK] > 0.5 and abs(float(feats[_I_SV_DX])) <= range_m)


def step_with_prediction(
    cfg: TrustConfig,
    idm_gamma: float,
    state: TrustState,
    feats: np.ndarray,
    history: np.ndarray,
    a_star: np.ndarray,
    step_s: float,
    rng: np.random.Generator,
) -> TrustState:
    """Steps 2, 4 and 5 of an update, given the new window and its prediction a_star; returns the new state."""
    residual = float(feats[_I_ACCEL]) - state.next_accel_pred_mps2
    alpha, beta = ig_update(state.alpha, state.beta, residual, cfg.noise.forgetting)
    since = state.updates_since_signal
    if since >= 0:
        since += 1
    elif feats[_I_BLINK] > 0.5:
        since = 0
    # The one-step prediction the next residual is taken against (TrustConfig.noise_residual). The window is
    # padded with copies of the first observation, so the first extrapolation is a constant acceleration.
    if cfg.noise_residual == NOISE_RESIDUAL_CONSTANT_JERK:
        prev = float(history[-2, _I_ACCEL]) if len(history) >= 2 else float(feats[_I_ACCEL])
        next_pred = 2.0 * float(feats[_I_ACCEL]) - prev
    else:
        next_pred = float(a_star[0])
    new = replace(
        state,
        history=history,
        alpha=alpha,
        beta=beta,
        next_accel_pred_mps2=next_pred,
        residual_mps2=residual,
        updates_since_signal=since,
    )
    if not interacting(feats, cfg.interaction_range_m):
        return new
    # The response window (our choice, docs/trust.md): eq. (15) reads the HV's response to the SV's signalled
    # intention, so only the first response_window_s from the signal count; p_j holds after it.
    if cfg.response_window_s is not None and since * step_s >= cfg.response_window_s - 1e-9:
        return new
    k = cfg.horizon_steps
    speed = float(feats[_I_SPEED])
    gap = float(feats[_I_GAP])
    lead_speed = speed + float(feats[_I_LEAD_REL])
    x_ref, v_ref = reference_rollout(
        style_idm(idm_gamma), speed, None if gap >= NO_LEADER_GAP_M else gap, lead_speed, k, step_s
    )
    w = ig_mean(alpha, beta)
    x, v = sample_rollouts(a_star[:k], w, speed, step_s, cfg.z_samples, rng)
    # The paper fixes thresholds but not their scale. Ours: in units of the driver's noise std relative to
    # the prior's, sqrt(W / W0) (1 at the prior). A steady driver's small, sustained departure from its
    # nominal following counts; a noisy driver's equally large wobble does not. This is how W reaches
    # p_j: its Monte Carlo spread over 2 s (about 0.03 m/s for sqrt(W) = 0.06 m/s^2) is far below the
    # thresholds, so the rollouts alone hardly depend on it. Calibrated on trials 10000-10199 (docs/trust.md).
    scale = math.sqrt(w / cfg.noise.prior_var_mps2_sq) if cfg.noise_scaled_thresholds else 1.0
    p_f, p_b = label_probabilities(x, v, x_ref, v_ref, cfg.thresholds, scale)
    p_hat = p_f + p_b  # eq. (15)
    p_sum = state.p_sum + p_hat
    n = state.n_interaction + 1
    p_j = (cfg.prior_weight * state.prior_trust + p_sum) / (cfg.prior_weight + n)
    u = float(steadiness(w, cfg.noise.prior_var_mps2_sq))
    return replace(new, p_sum=p_sum, n_interaction=n, steadiness_u=u, p_j=p_j, p_forward=p_f, p_backward=p_b)


class OnlineTrustEstimator:
    """Trust p_j of the HV towards the AV from its longitudinal behaviour (``TrustModel``).

    ``gamma`` is the HV's driving style as classified before the session
    (``tgld.style``); it selects the nominal car-following reference.
    """

    name = "mc_lstm"

    def __init__(
        self,
        predictor: ActionPredictor,
        config: TrustConfig | None = None,
        gamma: float = 0.5,
        calibration: TrustCalibration | None = None,
        prior_trust: float = INITIAL_TRUST,
    ) -> None:
        self.predictor = predictor
        self.calibration = calibration
        """Monotone map of the evidence e onto the trust scale (None: p_j is e weighed with the prior)."""
        self.config = config or TrustConfig()
        if self.config.horizon_steps > predictor.horizon:
            raise ParameterError(
                f"horizon_steps: {self.config.horizon_steps} exceeds the predictor's horizon {predictor.horizon}"
            )
        if not 0.0 <= gamma <= 1.0:
            raise ParameterError(f"gamma: must be in [0, 1], got {gamma!r}")
        if calibration is not None:
            recorded = calibration.meta.steadiness_weight
            if recorded is None and self.config.steadiness_weight != 0.0:
                raise ParameterError(
                    "trust calibration: it predates trust round 6 (no steadiness weight recorded: it maps the mean "
                    "of eq. (15), lambda 0, at its round's thresholds); refit it (`tgld calibrate-trust` or `tgld "
                    "bench trust --fit-calibration`), or give a TrustConfig with steadiness_weight 0 and its thresholds"
                )
            if recorded is not None and recorded != self.config.steadiness_weight:
                raise ParameterError(
                    f"trust calibration: it maps the evidence with steadiness weight lambda = {recorded:g}, but the "
                    f"estimator computes it with lambda = {self.config.steadiness_weight:g}; refit it (`tgld bench "
                    "trust --fit-calibration` or `tgld calibrate-trust`) or set TrustConfig.steadiness_weight to match"
                )
        self.gamma = float(gamma)
        if not (math.isfinite(prior_trust) and 0.0 <= prior_trust <= 1.0):
            raise ParameterError(f"prior_trust: must be in [0, 1], got {prior_trust!r}")
        self.prior_trust = float(prior_trust)
        """p_j before any evidence of a trial (the paper's 0.5 unless ``with_prior`` set another) [-]."""

    def with_gamma(self, gamma: float) -> OnlineTrustEstimator:
        """The same estimator for an HV of style ``gamma`` (the predictor is shared, not copied)."""
        return OnlineTrustEstimator(self.predictor, self.config, gamma, self.calibration, self.prior_trust)

    def with_prior(self, prior_trust: float) -> OnlineTrustEstimator:
        """The same estimator starting each trial from ``prior_trust`` instead of 0.5, e.g. the p_j an earlier
        drive of the same driver ended with (the prior keeps its weight n0 against the new evidence)."""
        return OnlineTrustEstimator(self.predictor, self.config, self.gamma, self.calibration, prior_trust)

    def init_state(self) -> TrustState:
        """State at the start of a trial: the prior of W, no history, p_j at the prior (0.5 unless ``with_prior``)."""
        prior = self.config.noise
        return TrustState(alpha=prior.alpha, beta=prior.beta, prior_trust=self.prior_trust, p_j=self.prior_trust)

    def initial_trust(self) -> float:
        """The prior: 0.5, the paper's initial value, unless ``with_prior`` set another (on the trust scale)."""
        return self.prior_trust

    def raw_trust(self, state: TrustState) -> float:
        """The raw value of ``state``: the evidence e (``evidence``; m, the mean of eq. (15) over the interaction,
        when lambda = 0; 0.5 before any) [-].

        This is what the calibration maps and what ``tgld calibrate-trust`` refits it on (the exported
        ``p_j_raw`` / ``final_p_j_raw``); without a calibration p_j is the running mean with the prior."""
        return evidence(self.config, state)

    def evidence_parts(self, state: TrustState) -> TrustEvidence:
        """The parts m, u and n of ``raw_trust`` (``evidence_parts``; exported as ``final_trust_evidence_mean``,
        ``final_trust_steadiness`` and ``final_trust_updates``, so a study can choose lambda afterwards)."""
        return evidence_parts(state)

    def trust(self, state: TrustState) -> float:
        """p_j of ``state``: ``calibrated_trust`` (the evidence weighed with the prior; uncalibrated when no
        calibration is loaded, which is the running mean of eq. (15), ``state.p_j``, when lambda = 0) [-]."""
        return calibrated_trust(self.calibration, self.config, state)

    def update(self, state: TrustState, world: World, rng: np.random.Generator) -> tuple[float, TrustState]:
        """Observe ``world``; return the new (p_j, state)."""
        feats = world_features(world)
        return self.update_features(state, feats, rng)

    def update_features(
        self, state: TrustState, feats: np.ndarray, rng: np.random.Generator
    ) -> tuple[float, TrustState]:
        """``update`` from an already computed feature vector (replays of recorded data)."""
        history = push_history(state.history, feats, self.predictor.history)
        a_star = self.predictor.predict(history)
        new = step_with_prediction(self.config, self.gamma, state, feats, history, a_star, self.predictor.step_s, rng)
        # The state keeps the uncalibrated running mean and its evidence; the controller gets p_j on the trust scale.
        return self.trust(new), new
