"""The online trust estimator as a TrustModel: starts at 0.5, stays in [0, 1], is reproducible."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tgld.drivers import DriverState, driver_step, make_driver
from tgld.episode import EpisodeConfig, advance, start_episode
from tgld.errors import ParameterError
from tgld.scenario import DEFAULT_SCENARIO_PATH, load_scenario
from tgld.study import run_trial
from tgld.trust import OnlineTrustEstimator, TrustConfig, load_default_estimator, make_trust_model
from tgld.trust.evaluate import online_windows, replay
from tgld.trust.features import FEATURE_NAMES, world_features


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO_PATH)


@pytest.fixture(scope="module")
def estimator() -> OnlineTrustEstimator:
    # The raw eq. (15) estimator: these tests are about its own behaviour, not the calibration.
    return load_default_estimator(0.5, calibration=False)


def _trace(scenario, est, gamma: float, tau: float, seed: int) -> tuple[list[float], bool]:
    cfg = EpisodeConfig.from_scenario(scenario, "gap_acceptance", hv_gamma=gamma, trust_model=est)
    rng = np.random.default_rng(seed)
    ep = start_episode(cfg, rng)
    drv, ds = make_driver(gamma, tau), DriverState()
    trace = [ep.p_j]
    saw_blinker_change = False
    while not ep.ended:
        cmd, ds = driver_step(drv, ds, ep.world, cfg.dt_s, rng)
        ep, _ = advance(ep, cfg, cmd, rng)
        trace.append(ep.p_j)
        saw_blinker_change |= ep.blinker_on_t_s is not None
    return trace, saw_blinker_change


def test_starts_at_one_half(estimator) -> None:
    assert estimator.initial_trust() == 0.5
    assert estimator.init_state().p_j == 0.5


def test_the_shipped_calibration_maps_the_raw_value(scenario) -> None:
    from tgld.trust import default_calibration

    cal = default_calibration()
    assert cal is not None  # data/models/trust_calibration.json is shipped
    est = load_default_estimator(0.5)
    assert est.calibration is cal
    cfg = EpisodeConfig.from_scenario(scenario, "gap_acceptance", hv_gamma=0.5, trust_model=est)
    rng = np.random.default_rng(3)
    ep = start_episode(cfg, rng)
    drv, ds = make_driver(0.5, 0.7), DriverState()
    n0 = est.config.prior_weight
    seen_evidence = False
    for _ in range(600):
        cmd, ds = driver_step(drv, ds, ep.world, cfg.dt_s, rng)
        ep, _ = advance(ep, cfg, cmd, rng)
        n = ep.trust_state.n_interaction
        # The evidence mean m is mapped; the paper's prior 0.5 is weighed with it as in the running mean.
        assert ep.p_j == pytest.approx((n0 * 0.5 + n * cal.apply(ep.p_j_raw)) / (n0 + n))
        assert ep.p_j_raw == est.raw_trust(ep.trust_state)
        seen_evidence |= n > 0
    assert seen_evidence


def test_a_fresh_estimator_with_the_shipped_calibration_starts_at_the_prior(scenario) -> None:
    """Registration 3's finding: the prior, raw 0.5, lay beyond the fitted knots and started every trial at 0.96."""
    est = load_default_estimator(0.5)
    assert est.calibration is not None
    assert abs(est.initial_trust() - 0.5) <= 0.05
    cfg = EpisodeConfig.from_scenario(scenario, "gap_acceptance", hv_gamma=0.5, trust_model=est)
    rng = np.random.default_rng(4)
    ep = start_episode(cfg, rng)
    assert abs(ep.p_j - 0.5) <= 0.05
    drv, ds = make_driver(0.5, 0.5), DriverState()
    first_evidence = None
    while not ep.ended and first_evidence is None:
        if ep.trust_state.n_interaction == 0:
            assert abs(ep.p_j - 0.5) <= 0.05  # no evidence yet: the prior
        else:
            first_evidence = ep.p_j
        cmd, ds = driver_step(drv, ds, ep.world, cfg.dt_s, rng)
        ep, _ = advance(ep, cfg, cmd, rng)
    # One update of evidence moves p_j by at most 1 / (n0 + 1) of the way to the calibrated value.
    assert first_evidence is not None and abs(first_evidence - 0.5) <= 0.5 / (est.config.prior_weight + 1) + 1e-12


@given(
    n=st.integers(0, 300),
    m=st.floats(0.0, 1.0),
)
@settings(max_examples=50, deadline=None)
def test_the_identity_calibration_gives_the_uncalibrated_running_mean(n, m) -> None:
    from tgld.trust import TrustState
    from tgld.trust.calibration import TrustCalibration
    from tgld.trust.estimator import calibrated_trust

    cal = load_default_estimator(0.5).calibration
    assert cal is not None
    identity = TrustCalibration((0.0, 1.0), (0.0, 1.0), cal.meta)
    cfg = TrustConfig(steadiness_weight=0.0)
    n0 = cfg.prior_weight
    st_ = TrustState(p_sum=n * m, n_interaction=n, p_j=(n0 * 0.5 + n * m) / (n0 + n))
    assert calibrated_trust(identity, cfg, st_) == pytest.approx(st_.p_j)
    assert calibrated_trust(None, cfg, st_) == pytest.approx(st_.p_j)
    assert 0.0 <= calibrated_trust(cal, TrustConfig(), st_) <= 1.0
    assert st_.evidence_mean == pytest.approx(m if n else 0.5)


@settings(max_examples=6, deadline=None)
@given(gamma=st.sampled_from([0.3, 0.5, 0.7]), tau=st.floats(0.0, 1.0), seed=st.integers(0, 10_000))
def test_p_j_stays_in_unit_interval_over_a_trial(scenario, estimator, gamma, tau, seed) -> None:
    trace, blinked = _trace(scenario, estimator.with_gamma(gamma), gamma, tau, seed)
    assert trace[0] == 0.5
    assert all(0.0 <= p <= 1.0 for p in trace)
    assert blinked
    assert len(set(trace)) > 1  # it did update during the interaction


def test_a_seed_gives_the_same_estimate(scenario, estimator) -> None:
    # A trusting normal driver: its response crosses the thresholds, so p_j is off the floor that a driver
    # who never reads as decisive sits on (20 * 0.5 / (20 + 130) whatever the seed).
    def final(seed: int) -> float:
        seq = np.random.SeedSequence([7, seed])
        return run_trial(
            scenario, "gap_acceptance", make_driver(0.5, 0.9), seq, trust_model=estimator.with_gamma(0.5)
        ).final_p_j

    assert final(1) == final(1)
    assert final(1) != final(2)


def test_holds_before_the_blinker_and_learns_w(scenario, estimator) -> None:
    from tgld.scenario import initial_world

    w = initial_world(scenario)
    f = world_features(w)
    assert f.shape == (len(FEATURE_NAMES),) and f[FEATURE_NAMES.index("sv_blinker_left")] == 0.0
    rng = np.random.default_rng(0)
    p, s = estimator.update(estimator.init_state(), w, rng)
    p, s2 = estimator.update(s, w, rng)
    assert p == 0.5 and s2.n_interaction == 0
    assert np.isfinite(s2.residual_mps2) and s2.alpha != s.alpha  # W is updated from the second observation on


def test_replay_matches_the_online_path(scenario, estimator) -> None:
    """The offline replay used for calibration is the online estimator, update for update."""
    from tgld.trust.data import synthetic_tracks

    tr = next(iter(synthetic_tracks(scenario, range(5, 6))))
    est = estimator.with_gamma(tr.gamma)
    s = est.init_state()
    rng = np.random.default_rng(4)
    for f in tr.features:
        _, s = est.update_features(s, f, rng)
    w = online_windows(tr.features, est.predictor.history)
    a = est.predictor.predict_batch(w)
    r = replay(est.config, tr.gamma, tr.features, a, w, est.predictor.step_s, np.random.default_rng(4))
    assert r.n_interaction == s.n_interaction > 0
    assert r.p_j == pytest.approx(s.p_j, abs=0.02)  # batched vs single LSTM calls differ in float rounding only


def test_bad_arguments_are_refused(estimator) -> None:
    with pytest.raises(ParameterError):
        estimator.with_gamma(1.5)
    with pytest.raises(ParameterError):
        OnlineTrustEstimator(estimator.predictor, TrustConfig(horizon_steps=estimator.predictor.horizon + 1))
    with pytest.raises(ParameterError):
        make_trust_model("oracle")
    assert make_trust_model("constant").initial_trust() == 0.5


def test_thresholds_are_in_units_of_the_drivers_noise() -> None:
    """The same predicted departure is an intention for a steady driver and not for a noisy one."""
    from tgld.trust.estimator import TrustState, step_with_prediction

    feats = np.zeros(len(FEATURE_NAMES), np.float32)
    named = dict(zip(FEATURE_NAMES, range(len(FEATURE_NAMES)), strict=True))
    feats[named["hv_speed_mps"]] = 15.0  # the gamma = 0.5 desired speed: the reference stays at 15 m/s
    feats[named["lead_gap_m"]] = 100.0  # no leader
    feats[named["sv_dx_m"]] = -10.0
    feats[named["sv_blinker_left"]] = 1.0
    a_star = np.full(20, 0.5, np.float32)  # +1 m/s and +1 m over 2 s: half the nominal (4 m, 2 m/s) below
    hist = np.repeat(feats[None, :], 20, axis=0)

    def p_hat(w: float, scaled: bool) -> float:
        from tgld.trust.intention import IntentionThresholds

        cfg = TrustConfig(thresholds=IntentionThresholds(4.0, 2.0, 4.0, 2.0), noise_scaled_thresholds=scaled)
        st = TrustState(alpha=3.0, beta=2.0 * w)  # E[W] = w; no previous prediction, so W is not updated
        out = step_with_prediction(cfg, 0.5, st, feats, hist, a_star, 0.1, np.random.default_rng(0))
        return out.p_forward + out.p_backward

    w0 = TrustConfig().noise.prior_var_mps2_sq
    assert p_hat(0.04 * w0, True) == 1.0  # thresholds x 0.2: a committed forward departure
    assert p_hat(4.0 * w0, True) == 0.0  # thresholds x 2: within this driver's noise
    assert p_hat(0.04 * w0, False) == p_hat(4.0 * w0, False) == 0.0  # fixed thresholds ignore W


def test_the_response_window_ends_the_interaction(estimator) -> None:
    # Feature rows with the SV 20 m ahead and its blinker on: p_j moves for response_window_s, then holds.
    from tgld.trust.features import N_FEATURES

    cfg = estimator.config
    assert cfg.response_window_s is not None
    window_updates = round(cfg.response_window_s / estimator.predictor.step_s)
    rng = np.random.default_rng(0)
    state = estimator.init_state()
    feats = np.zeros(N_FEATURES, np.float32)
    feats[0], feats[2], feats[4], feats[7] = 14.0, 100.0, 20.0, 1.0
    for _ in range(window_updates + 15):
        _, state = estimator.update_features(state, feats, rng)
    assert state.n_interaction == window_updates
    assert state.updates_since_signal == window_updates + 14


def test_a_bad_response_window_is_a_clear_error() -> None:
    from tgld.errors import ParameterError

    with pytest.raises(ParameterError, match="response_window_s"):
        TrustConfig(response_window_s=0.0)
    assert TrustConfig(response_window_s=None).response_window_s is None


def test_w_is_the_residual_of_the_local_extrapolation() -> None:
    """Round 3: W's residual is against 2 a_{t-1} - a_{t-2}, so a steady ramp of acceleration has no residual."""
    from tgld.trust.estimator import TrustState, step_with_prediction

    named = dict(zip(FEATURE_NAMES, range(len(FEATURE_NAMES)), strict=True))
    cfg = TrustConfig()
    assert cfg.noise_residual == "constant_jerk"
    state, hist = TrustState(alpha=3.0, beta=0.02), None
    a_star = np.full(20, 5.0, np.float32)  # an LSTM prediction far from the ramp: it must not enter W
    residuals = []
    for k in range(5):
        feats = np.zeros(len(FEATURE_NAMES), np.float32)
        feats[named["hv_speed_mps"]] = 15.0
        feats[named["hv_accel_mps2"]] = 0.1 * k  # a ramp: constant jerk 1 m/s^3
        feats[named["lead_gap_m"]] = 100.0
        from tgld.trust.estimator import push_history

        hist = push_history(hist, feats, 20)
        state = step_with_prediction(cfg, 0.5, state, feats, hist, a_star, 0.1, np.random.default_rng(0))
        residuals.append(state.residual_mps2)
    assert np.isnan(residuals[0])  # no prediction before the first observation
    assert residuals[1] == pytest.approx(0.1, abs=1e-6)  # the padded window extrapolates a constant acceleration
    assert residuals[2:] == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    old = TrustConfig(noise_residual="predictor")
    out = step_with_prediction(old, 0.5, state, feats, hist, a_star, 0.1, np.random.default_rng(0))
    assert out.next_accel_pred_mps2 == 5.0  # rounds 1-2: the LSTM's first step
    with pytest.raises(ParameterError):
        TrustConfig(noise_residual="lstm")


def test_w_ranks_the_drivers_by_their_noise(scenario, estimator) -> None:
    """W at the end of the response window ranks drivers by latent trust (distrust is noisier, tgld/drivers.py).

    On these gap-acceptance trials the LSTM's residual ranks them too (the LSTM was trained on such trials);
    behind TGLD it did not (rho -0.25 over the 200 TGLD calibration trials, -0.79 with the extrapolation;
    docs/trust.md "Round 3"), which the residual test above pins down.
    """
    from scipy.stats import spearmanr

    from tgld.trust.data import synthetic_tracks

    tracks = list(synthetic_tracks(scenario, range(10_000, 10_016), gammas=(0.5,)))
    cfg = TrustConfig()
    ws = []
    for tr in tracks:
        w = online_windows(tr.features, estimator.predictor.history)
        a = estimator.predictor.predict_batch(w)
        ws.append(replay(cfg, tr.gamma, tr.features, a, w, estimator.predictor.step_s, np.random.default_rng(0)).w_var)
    assert float(spearmanr(ws, [tr.trust for tr in tracks])[0]) <= -0.6


@given(
    n=st.integers(1, 300),
    m=st.floats(0.0, 1.0),
    w_lo=st.floats(1e-5, 0.05),
    w_factor=st.floats(1.01, 100.0),
    lam=st.one_of(st.just(0.0), st.floats(0.01, 10.0)),
)
@settings(max_examples=60, deadline=None)
def test_the_evidence_lies_in_the_unit_interval_and_falls_with_the_drivers_noise(n, m, w_lo, w_factor, lam) -> None:
    """e = (m + lambda u) / (1 + lambda) with u = W0 / (W0 + W): in [0, 1], m itself at lambda 0, and a noisier
    posterior of W (same m) never gives more evidence of trust."""
    from tgld.trust import TrustState
    from tgld.trust.estimator import evidence, steadiness

    cfg = TrustConfig(steadiness_weight=lam)
    w0 = cfg.noise.prior_var_mps2_sq

    def state_with_w(w: float) -> TrustState:
        return TrustState(p_sum=n * m, n_interaction=n, steadiness_u=float(steadiness(w, w0)))

    steady, noisy = state_with_w(w_lo), state_with_w(w_lo * w_factor)
    e_steady, e_noisy = evidence(cfg, steady), evidence(cfg, noisy)
    assert 0.0 <= e_noisy <= e_steady <= 1.0
    if lam > 0.0:
        assert e_noisy < e_steady
    assert evidence(TrustConfig(steadiness_weight=0.0), noisy) == pytest.approx(m)
    assert evidence(cfg, TrustState(steadiness_u=0.9)) == 0.5  # no interaction update yet: the prior


def test_a_bad_steadiness_weight_is_a_clear_error() -> None:
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ParameterError, match="steadiness_weight"):
            TrustConfig(steadiness_weight=bad)


@given(
    n=st.integers(0, 300),
    m=st.floats(0.0, 1.0),
    w=st.floats(1e-6, 10.0),
    lam=st.one_of(st.just(0.0), st.floats(0.01, 10.0)),
)
@settings(max_examples=60, deadline=None)
def test_the_evidence_parts_lie_in_the_unit_interval_and_give_the_evidence_at_every_lambda(n, m, w, lam) -> None:
    """``evidence_parts``: m and u in [0, 1], n the interaction updates, and (m + lambda u) / (1 + lambda) is
    ``evidence`` whatever lambda, the prior 0.5 included (both parts 0.5 before any interaction update)."""
    from tgld.trust import TrustState
    from tgld.trust.estimator import combine_evidence, evidence, evidence_parts, steadiness

    cfg = TrustConfig(steadiness_weight=lam)
    u = float(steadiness(w, cfg.noise.prior_var_mps2_sq))
    state = TrustState(alpha=5.0, beta=w * 4.0, p_sum=n * m, n_interaction=n, steadiness_u=u)
    parts = evidence_parts(state)
    assert 0.0 <= parts.evidence_mean <= 1.0 and 0.0 <= parts.steadiness <= 1.0
    assert parts.n_updates == n and parts.recorded
    assert float(combine_evidence(parts.evidence_mean, parts.steadiness, lam)) == pytest.approx(evidence(cfg, state))
    assert parts.steadiness == (u if n else 0.5)


def test_a_trial_reports_the_parts_of_its_final_raw_p_j(scenario) -> None:
    """``TrialResult.final_trust_evidence`` is taken with ``final_p_j_raw`` and gives it back; a constant has none."""
    from tgld.controllers import NO_TRUST_EVIDENCE
    from tgld.episode import ConstantTrust
    from tgld.study import trial_seed
    from tgld.trust.estimator import combine_evidence

    est = load_default_estimator(0.3)
    res = run_trial(scenario, "gap_acceptance", make_driver(0.3, 0.6), trial_seed(5, 0, 0), trust_model=est)
    ev = res.final_trust_evidence
    assert ev.n_updates > 0 and 0.0 <= ev.evidence_mean <= 1.0 and 0.0 <= ev.steadiness <= 1.0
    assert res.final_p_j_raw == pytest.approx(
        float(combine_evidence(ev.evidence_mean, ev.steadiness, est.config.steadiness_weight)), abs=1e-12
    )
    parts = [r for r in res.decisions if r["candidate_action"] == "" and r["quantity"].startswith("trust_")]
    assert {r["quantity"] for r in parts} == {"trust_evidence_mean", "trust_steadiness", "trust_updates"}
    const = run_trial(
        scenario, "gap_acceptance", make_driver(0.3, 0.6), trial_seed(5, 0, 0), trust_model=ConstantTrust()
    )
    assert const.final_trust_evidence is NO_TRUST_EVIDENCE
    assert not any(r["quantity"].startswith("trust_") for r in const.decisions), "a constant's records are as before"


def test_a_prior_from_an_earlier_drive_starts_the_trial_and_keeps_its_weight(scenario, estimator) -> None:
    """``with_prior(p0)``: p_j is p0 until the first interaction update, then (n0 p0 + n c(e)) / (n0 + n);
    0.5 gives back the estimator's own figures exactly."""
    from tgld.trust.estimator import calibrated_trust

    est = estimator.with_gamma(0.7)
    assert est.with_prior(0.5).initial_trust() == est.initial_trust() == 0.5
    high = est.with_prior(0.9)
    assert high.initial_trust() == 0.9 and high.init_state().p_j == 0.9 and high.gamma == 0.7
    assert high.with_gamma(0.3).prior_trust == 0.9
    trace_5, _ = _trace(scenario, est.with_prior(0.5), 0.7, 0.6, 11)
    trace_0, _ = _trace(scenario, est, 0.7, 0.6, 11)
    assert trace_5 == trace_0
    trace_9, _ = _trace(scenario, high, 0.7, 0.6, 11)
    assert trace_9[0] == 0.9
    from tgld.trust import TrustState

    n0, n = high.config.prior_weight, 40

    def after(prior: float) -> float:
        return calibrated_trust(None, high.config, TrustState(p_sum=n * 0.2, n_interaction=n, prior_trust=prior))

    # The evidence is weighed the same whatever the prior; only the prior's share n0 / (n0 + n) moves.
    assert after(0.9) - after(0.1) == pytest.approx(n0 * (0.9 - 0.1) / (n0 + n))
    for bad in (-0.1, 1.1, float("nan")):
        with pytest.raises(ParameterError, match="prior_trust"):
            est.with_prior(bad)


def test_the_evidence_holds_after_the_interaction_while_w_keeps_learning(scenario, estimator) -> None:
    """u is frozen at the last interaction update with m: after the interaction (the blinker off, or the response
    window over) W's posterior still moves, but the evidence, the raw value and p_j hold (docs/trust.md, Round 6)."""
    from tgld.trust.estimator import evidence

    est = estimator.with_gamma(0.5)
    cfg = EpisodeConfig.from_scenario(scenario, "gap_acceptance", hv_gamma=0.5, trust_model=est)
    rng = np.random.default_rng(3)
    ep = start_episode(cfg, rng)
    drv, ds = make_driver(0.5, 0.4), DriverState()
    after: list[tuple[float, float, float, float]] = []
    last_n = 0
    while not ep.ended:
        cmd, ds = driver_step(drv, ds, ep.world, cfg.dt_s, rng)
        ep, _ = advance(ep, cfg, cmd, rng)
        st_ = ep.trust_state
        if st_.n_interaction > last_n:
            last_n, after = st_.n_interaction, []
        elif last_n > 0:
            after.append((st_.w_var, evidence(est.config, st_), ep.p_j_raw, ep.p_j))
    assert last_n > 0 and len(after) > 10, "the trial must interact and go on after its interaction"
    assert len({a[0] for a in after}) > 1, "W keeps learning after the interaction"
    assert len({a[1:] for a in after}) == 1, "the evidence, the raw value and p_j hold"
