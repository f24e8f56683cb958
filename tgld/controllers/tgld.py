"""The TGLD controller (paper Sec. II-A to II-C) and its baseline without trust-awareness (Sec. III-D).

One decision (at ``Rates.decision_hz``, 10 Hz by default):

1. **Candidate gaps**: every gap of the target lane (lane 1) within the perception range
   (``ctx.perception_range_m``), each a two-vehicle sub-game between the SV and the gap's
   follower (``tgld.game``): cooperative against an AV, SV-led Stackelberg against the HV,
   none against the non-interacting leading AV2 or an open end.
2. **Actions** (a, c): a in ``accel_grid_mps2`` ({-2, -1, 0, +1, +2} m/s^2, after Ji et al.
   2023 in LITERATURE.md), c in {keep, left}. The follower's responses are accelerations in
   ``response_grid_mps2`` with c^FV = keep (a follower in lane 1 does not change lanes here).
3. **Prediction**: every (gap, action, response) is rolled out with constant accelerations
   over ``horizon_s`` (3 s, sampled at ``horizon_samples`` instants); lead vehicles keep their
   speed. Payoffs (``tgld.payoffs``) are evaluated on these rollouts (see ``_evaluate``).
4. **Choice**: the (gap, action) of the highest coalition value, eq. (1). Only the first
   step is executed; the plan is re-decided at the next decision (receding horizon).
5. **Safety layer** (``tgld.controllers.safety``): actions predicted to collide are never
   candidates; a chosen lane change must also pass the critical-gap check and the blinker
   must have been on for ``signal_lead_s``, else the best keep action of the same gap is
   executed and the override is recorded; the executed acceleration never exceeds the IDM
   acceleration against the ramp lane, the ramp end and the layer's stop line before it (so
   the SV waits where it can still move over, rather than crash); a lane change whose gap
   closes in its first half is aborted.

The baseline ("without trust-awareness") is the same game with k_trust = 0 (no trust reward,
eqs. 5-7) and p_j = 0 in the coalition (eq. 1): the HV is treated as a purely non-cooperative
follower whose payoff the SV does not weigh, although its response is still predicted from
its eq. (4) payoff with gamma. docs/controller.md gives every choice the paper leaves open.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from tgld.controllers import Candidate, Decision, DecisionContext, DecisionRecord
from tgld.controllers.gap_acceptance import mainline_gaps
from tgld.controllers.safety import (
    SafetyParams,
    abort_check,
    gap_beside,
    lane_accel_mps2,
    lane_change_check,
    ramp_end_accel_mps2,
)
from tgld.game import check_agreement, cooperative, stackelberg
from tgld.payoffs import (
    PayoffWeights,
    SvWeights,
    hv_payoff,
    logit_probs,
    sv_payoff,
    trust_1,
    trust_2,
    trust_reward,
    u_comfort,
    u_efficiency,
    u_safe,
)
from tgld.road import MAIN_RIGHT_LANE, RAMP_LANE
from tgld.sim import idm_for
from tgld.vehicle import BLINKER_LEFT, BLINKER_OFF, ROLE_AV, ROLE_HV, Command

KIND_NONE = 0
"""Sub-game without a responding follower (open end, or the non-interacting AV2)."""
KIND_HV = 1
"""Non-cooperative Stackelberg sub-game against the HV."""
KIND_AV = 2
"""Cooperative sub-game against a partner AV."""
KIND_NAMES = {KIND_NONE: "none", KIND_HV: "stackelberg", KIND_AV: "cooperative"}

_CANDIDATE_QUANTITIES = (
    "value",
    "feasible",
    "u_sv",
    "u_safe_sv",
    "u_eff_sv",
    "u_com_sv",
    "u_trust1",
    "u_trust2",
    "u_fv",
    "fv_response_mps2",
)
"""Quantities of each candidate row: coalition value eq. (1), feasibility, the SV's expected payoff
eq. (8) and its parts, the trust terms eqs. (6)-(7), the follower's payoff and predicted response."""

_INFEASIBLE = (("value", float("-inf")), ("feasible", 0.0))

_EPS_SPEED_MPS = 0.1  # speeds are floored here in THW so a stopped vehicle's THW stays finite and signed


@dataclass(frozen=True, slots=True)
class TgldParams:
    """Parameters of the TGLD controller."""

    trust_aware: bool = True
    """False for the baseline: k_trust = 0 and p_j = 0 in the coalition."""
    weights: PayoffWeights = PayoffWeights()
    """Payoff weights and normalisation (eqs. 4, 5, 8)."""
    safety: SafetyParams = field(default_factory=SafetyParams)
    """The shared safety layer (its defaults: critical gaps, abort rule, stop line before the ramp end)."""
    accel_grid_mps2: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    """The SV's discrete accelerations a [m/s^2]."""
    response_grid_mps2: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    """The follower's discrete responses a^FV [m/s^2]."""
    horizon_s: float = 3.0
    """Prediction horizon of one action [s]."""
    horizon_samples: int = 6
    """Instants at which the rollout is evaluated, evenly spaced up to the horizon [-]."""
    jerk_time_s: float = 1.0
    """An acceleration change is assumed to take this long, so jerk = delta a / this [s]."""
    beta_fv: float = 0.1
    """Logit temperature of the follower's response (eq. 6) [-]."""
    beta_sv: float = 0.1
    """Logit temperature of an observer's model of the SV (eq. 7) [-]."""
    favourable_min_accel_mps2: float = -1.0
    """A favourable FV response (eq. 6) brakes no harder than this [m/s^2]."""
    merge_share: float = 0.5
    """Share of the SV's efficiency payoff earned by merging (the rest: speed deviation) [-]."""
    plausible_prob: float = 0.02
    """HV responses at least this likely are checked for a predicted collision [-]."""
    min_predicted_gap_m: float = 1.0
    """A predicted bumper gap below this counts as a collision [m]."""
    signal_lead_s: float = 1.0
    """The blinker is on at least this long before the lateral move starts [s]."""
    abort_cooldown_s: float = 1.0
    """No new lane change this soon after an abort [s]."""
    exec_jerk_mps3: float = 2.5
    """The executed acceleration moves towards the chosen one at most this fast [m/s^3]
    (the safety layer's IDM bound applies at once)."""
    partner_min_speed_mps: float = 5.0
    """A cooperative agreement may slow the partner AV to this speed but never further: a
    mainline AV that stops for a waiting SV stalls both (observed as a deadlock) [m/s]."""
    sv_desired_speed_mps: float = 15.0
    """v_desired of the SV [m/s]."""
    fv_desired_speed_mps: float = 15.0
    """v_desired the SV assumes for followers [m/s] (the mainline speed)."""


@dataclass(frozen=True, slots=True)
class TgldState:
    """The controller's memory between decisions."""

    blinker_on_t_s: float | None = None
    """When the lane-change intention formed and the blinker came on [s]."""
    abort_t_s: float | None = None
    """Time of the last abort [s]."""
    accel_cmd_mps2: float = 0.0
    """Last executed acceleration command [m/s^2]."""


def _rollout(x0, v0, a, t):
    """Constant-acceleration positions and speeds, stopping at zero speed (broadcasting)."""
    a = np.asarray(a, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_stop = np.where(a < 0.0, v0 / np.where(a < 0.0, -a, 1.0), np.inf)
    te = np.minimum(t, t_stop)
    return x0 + v0 * te + 0.5 * a * te * te, np.maximum(v0 + a * te, 0.0)


class TgldController:
    """The trust-aware game-theoretic lane-changing controller (or its no-trust baseline)."""

    def __init__(self, params: TgldParams | None = None) -> None:
        p = params or TgldParams()
        if not p.trust_aware:
            p = replace(p, weights=replace(p.weights, sv=replace(p.weights.sv, k_trust=0.0)))
        self.params = p
        self.name = "tgld" if p.trust_aware else "baseline"
        acc = np.asarray(p.accel_grid_mps2, dtype=float)
        self._acc = acc
        self._n_acc = acc.size
        self._resp = np.asarray(p.response_grid_mps2, dtype=float)
        self._f0 = int(np.argmin(np.abs(self._resp)))  # "keep speed" response of a non-interacting vehicle
        self._t = np.linspace(p.horizon_s / p.horizon_samples, p.horizon_s, p.horizon_samples)
        self._favourable = self._resp >= p.favourable_min_accel_mps2
        self._labels = tuple(f"a={a:+.1f},c={c}" for c in ("keep", "left") for a in acc)
        self._change = np.repeat([False, True], acc.size)
        self._a_of = np.tile(acc, 2)

    def init_state(self) -> TgldState:
        """Fresh memory for a trial."""
        return TgldState()

    # -- the game ---------------------------------------------------------------------------

    def _evaluate(self, ctx: DecisionContext, sv, gaps, change_ok: np.ndarray, hv, hv_leader):
        """Payoffs, predictions and values of every (gap, action). Returns a dict of arrays."""
        p = self.params
        w: PayoffWeights = p.weights
        norm = w.norm
        t = self._t
        road = ctx.world.params.road
        n_g = len(gaps)
        na = self._n_acc
        resp = self._resp
        gamma = ctx.hv_gamma
        p_j = float(np.clip(ctx.hv_trust, 0.0, 1.0)) if p.trust_aware else 0.0

        # Rollouts. SV: (na, K). Leads: (G, K). Followers: (G, F, K).
        xs, vs = _rollout(sv.x_m, sv.speed_mps, self._acc[:, None], t)
        half_s = 0.5 * sv.length_m
        lead_x0 = np.array([g[1].x_m - 0.5 * g[1].length_m if g[1] is not None else np.inf for g in gaps])
        lead_v = np.array([g[1].speed_mps if g[1] is not None else 0.0 for g in gaps])
        lag = [g[2] for g in gaps]
        lag_x0 = np.array([f.x_m + 0.5 * f.length_m if f is not None else -np.inf for f in lag])
        lag_v0 = np.array([f.speed_mps if f is not None else 0.0 for f in lag])
        lag_a0 = np.array([f.accel_mps2 if f is not None else 0.0 for f in lag])
        kinds = np.array(
            [
                KIND_NONE
                if f is None
                else KIND_HV
                if f.role == ROLE_HV
                else KIND_AV
                if f.role == ROLE_AV
                else KIND_NONE
                for f in lag
            ]
        )
        lead_rear = lead_x0[:, None] + lead_v[:, None] * t  # (G, K)
        with np.errstate(invalid="ignore"):
            xf, vf = _rollout(lag_x0[:, None, None], lag_v0[:, None, None], resp[None, :, None], t)  # (G, F, K)
            xf = np.where(np.isfinite(lag_x0)[:, None, None], xf, -np.inf)
        # Bumper gaps SV -> lead (G, na, K) and follower -> SV (G, na, F, K).
        front_gap = lead_rear[:, None, :] - (xs + half_s)[None]
        rear_gap = (xs - half_s)[None, :, None, :] - xf[:, None, :, :]
        vs_f = np.maximum(vs, _EPS_SPEED_MPS)
        vf_f = np.maximum(vf, _EPS_SPEED_MPS)
        thw_front = front_gap / vs_f[None]
        thw_rear = rear_gap / vf_f[:, None]
        thw_pair = np.minimum(thw_front[:, :, None, :], thw_rear)  # (G, na, F, K)

        # SV safety. Change: the worst headway over the horizon, in the lane. Keep: the headways
        # the SV would have if it moved into the gap at the horizon (so keep actions steer it
        # towards the gap), and the headway to the stop line before the ramp end.
        us_change = u_safe(np.min(thw_pair, axis=-1), norm)
        stop_x = road.ramp_end_m - p.safety.ramp_stop_margin_m
        thw_end = (stop_x - (xs[:, -1] + half_s)) / vs_f[:, -1]
        us_keep = np.minimum(u_safe(thw_pair[..., -1], norm), u_safe(thw_end, norm)[None, :, None])
        us_sv = np.concatenate([us_keep, us_change], axis=1)  # (G, A, F)
        ue_speed = u_efficiency(vs[:, -1], p.sv_desired_speed_mps)
        ue_sv = (1.0 - p.merge_share) * np.tile(ue_speed, 2) + p.merge_share * self._change  # (A,)
        uc_sv = u_comfort((self._a_of - sv.accel_mps2) / p.jerk_time_s, norm)  # (A,)
        collide = np.min(np.minimum(front_gap[:, :, None, :], rear_gap), axis=-1) < p.min_predicted_gap_m
        collide = np.concatenate([np.zeros_like(collide), collide], axis=1)  # keep actions never collide in lane 1

        # Follower payoffs. Its leader is the gap's lead, and the SV once the SV is ahead of it:
        # the follower anticipates the signalling SV coming into its gap, for keep and change alike.
        fv_lead_gap = lead_rear[:, None, :] - xf  # (G, F, K)
        sv_ahead = (xs - half_s)[None, :, None, :] > xf[:, None, :, :]
        fv_gap = np.minimum(fv_lead_gap[:, None], np.where(sv_ahead, rear_gap, np.inf))  # (G, na, F, K)
        fv_us = u_safe(np.min(fv_gap / vf_f[:, None], axis=-1), norm)
        fv_us0 = u_safe(np.min(fv_lead_gap / vf_f, axis=-1), norm)  # (G, F): the SV stays out
        fv_ue = u_efficiency(vf[..., -1], p.fv_desired_speed_mps)  # (G, F)
        fv_uc = u_comfort((resp[None, :] - lag_a0[:, None]) / p.jerk_time_s, norm)  # (G, F)
        fv_us = np.concatenate([fv_us, fv_us], axis=1)  # (G, A, F): c does not change the follower's view
        sv_w = w.sv
        u_hv = hv_payoff(gamma, fv_us, fv_ue[:, None], fv_uc[:, None], w.hv)  # eq. (4)
        u_hv0 = hv_payoff(gamma, fv_us0, fv_ue, fv_uc, w.hv)
        av_w = SvWeights(sv_w.k_safe, sv_w.k_eff, sv_w.k_com, 0.0)
        u_av = sv_payoff(fv_us, fv_ue[:, None], fv_uc[:, None], 0.0, av_w)  # an AV's eq. (8), no trust reward
        u_av0 = sv_payoff(fv_us0, fv_ue, fv_uc, 0.0, av_w)
        u_sv_base = sv_payoff(us_sv, ue_sv[None, :, None], uc_sv[None, :, None], 0.0, sv_w)  # (G, A, F)

        # The HV's predicted response (eq. 6) where it is the follower; elsewhere the SV stays out
        # of its way and it answers its own lane leader.
        probs = logit_probs(u_hv, p.beta_fv, axis=-1)  # (G, A, F), meaningful where kind == HV
        hv_gap = np.flatnonzero(kinds == KIND_HV)
        if hv_gap.size:
            p0_hv = logit_probs(u_hv0[hv_gap[0]], p.beta_fv)
        elif hv is not None:
            p0_hv = self._hv_status_quo(hv, hv_leader, gamma, t)
        else:
            p0_hv = None

        feasible = np.where(self._change[None, :], change_ok[:, None], True)  # (G, A)
        is_hv = kinds == KIND_HV
        plausible = probs >= p.plausible_prob
        hv_collide = np.any(collide & plausible, axis=-1)
        fixed_collide = collide[:, :, self._f0]
        feasible &= np.where(is_hv[:, None], ~hv_collide, np.where(kinds[:, None] == KIND_NONE, ~fixed_collide, True))

        # Trust reward, eqs. (5)-(7) (TGLD only).
        u1 = np.ones((n_g, 2 * na))
        u2 = np.zeros(2 * na)
        if p.trust_aware and sv_w.k_trust != 0.0:
            u1[:] = trust_1(p0_hv, self._favourable) if p0_hv is not None else 1.0
            u1[is_hv] = trust_1(probs[is_hv], self._favourable)  # eq. (6), summed over favourable responses
            # The FV's most likely response given each SV action, and an observer's model of the SV
            # conditioned on it (eq. 7). An AV follower is predicted by its best response.
            f_hat = np.where(
                is_hv[:, None],
                np.argmax(probs, axis=-1),
                np.where((kinds == KIND_AV)[:, None], np.argmax(u_av, axis=-1), self._f0),
            )
            base = np.take_along_axis(u_sv_base, f_hat[..., None], axis=-1)[..., 0]
            obs = np.max(np.where(feasible, base, -np.inf), axis=0)  # (A,): best over gaps
            u2 = trust_2(logit_probs(obs, p.beta_sv))
        ut = trust_reward(u1, u2[None, :], sv_w)  # (G, A)
        u_sv = u_sv_base + sv_w.k_trust * ut[..., None]  # eq. (8)

        value = np.full((n_g, 2 * na), -np.inf)
        e_u_fv = np.zeros((n_g, 2 * na))
        e_u_sv = np.zeros((n_g, 2 * na))
        resp_idx = np.full((n_g, 2 * na), self._f0)
        agreed = np.zeros((n_g, 2 * na), dtype=bool)
        coop_info: dict[int, tuple] = {}
        for gi in range(n_g):
            k = kinds[gi]
            if k == KIND_HV:
                sol = stackelberg(u_sv[gi], u_hv[gi], p.beta_fv, p_j, u_hv0[gi].max())
                value[gi] = sol.value
                e_u_fv[gi] = sol.e_u_fv
                e_u_sv[gi] = sol.e_u_sv
                resp_idx[gi] = np.argmax(sol.probs, axis=-1)
            elif k == KIND_AV:
                ref = float(u_av0[gi].max())
                # The partner may yield down to a floor speed; below it, it may only speed up.
                resp_ok = (vf[gi, :, -1] >= p.partner_min_speed_mps - 1e-9) | (resp > 0.0)
                pairs = feasible[gi][:, None] & ~collide[gi] & resp_ok[None, :]
                sol = cooperative(u_sv[gi], u_av[gi], pairs, ref)
                value[gi] = sol.value
                e_u_fv[gi] = sol.u_av
                e_u_sv[gi] = sol.u_sv
                resp_idx[gi] = sol.response
                agreed[gi] = sol.agreed
                coop_info[gi] = (sol.disagreement, sol.unconstrained_refused, ref)
            else:
                value[gi] = u_sv[gi, :, self._f0]
                e_u_sv[gi] = value[gi]
        value = np.where(feasible, value, -np.inf)
        return {
            "kinds": kinds,
            "value": value,
            "feasible": feasible,
            "us_sv": us_sv,
            "ue_sv": ue_sv,
            "uc_sv": uc_sv,
            "u1": u1,
            "u2": u2,
            "u_sv": u_sv,
            "e_u_sv": e_u_sv,
            "e_u_fv": e_u_fv,
            "u_hv": u_hv,
            "u_av": u_av,
            "probs": probs,
            "resp_idx": resp_idx,
            "agreed": agreed,
            "coop": coop_info,
            "p_j": p_j,
        }

    def _hv_status_quo(self, hv, hv_leader, gamma: float, t) -> np.ndarray:
        """The HV's response distribution (eq. 6) to its own lane leader, the SV staying out."""
        p = self.params
        norm = p.weights.norm
        xf, vf = _rollout(hv.x_m + 0.5 * hv.length_m, hv.speed_mps, self._resp[:, None], t)
        if hv_leader is None:
            us = np.ones(self._resp.size)
        else:
            lead = hv_leader.x_m - 0.5 * hv_leader.length_m + hv_leader.speed_mps * t
            us = u_safe(np.min((lead[None, :] - xf) / np.maximum(vf, _EPS_SPEED_MPS), axis=-1), norm)
        ue = u_efficiency(vf[:, -1], p.fv_desired_speed_mps)
        uc = u_comfort((self._resp - hv.accel_mps2) / p.jerk_time_s, norm)
        return logit_probs(hv_payoff(gamma, us, ue, uc, p.weights.hv), p.beta_fv)

    # -- the decision -----------------------------------------------------------------------

    def decide(self, ctx: DecisionContext, state: TgldState, rng: np.random.Generator) -> tuple[Decision, TgldState]:
        """One decision of the SV; ``rng`` is unused (the controller is deterministic)."""
        p = self.params
        world = ctx.world
        sv = world.vehicle(ctx.sv_vid)
        road = world.params.road
        t = world.t_s
        dt = ctx.decision_dt_s
        a_prev = state.accel_cmd_mps2
        step_up = a_prev + p.exec_jerk_mps3 * dt

        def record(action, gap, accel, lc, blinker, override="", cands=(), extra=()):
            return DecisionRecord(
                t, world.tick, self.name, ctx.hv_trust, ctx.hv_gamma, action, gap, accel, lc, blinker, override,
                tuple(cands), tuple(extra),
            )  # fmt: skip

        # Merged: follow the lane.
        if sv.lane != RAMP_LANE and sv.plan is None:
            a = min(lane_accel_mps2(world, sv, p.safety), step_up)
            dec = Decision({sv.vid: Command(accel_mps2=a, blinker=BLINKER_OFF)}, record("follow", "", a, False, 0))
            return dec, TgldState(state.blinker_on_t_s, state.abort_t_s, a)

        # Changing lanes: carry on, or abort and return when the gap closes (safety layer).
        if sv.plan is not None:
            a = min(lane_accel_mps2(world, sv, p.safety), step_up)
            reason = abort_check(world, sv, p.safety)
            if reason:
                cmd = Command(accel_mps2=a, abort_lane_change=True, blinker=BLINKER_LEFT)
                rec = record("abort", "", a, False, BLINKER_LEFT, override=f"abort: {reason}")
                return Decision({sv.vid: cmd}, rec), TgldState(state.blinker_on_t_s, t, a)
            action = "returning" if sv.plan.aborted else "changing"
            rec = record(action, gap_beside(world, sv).label, a, False, BLINKER_LEFT)
            return Decision({sv.vid: Command(accel_mps2=a, blinker=BLINKER_LEFT)}, rec), TgldState(
                state.blinker_on_t_s, state.abort_t_s, a
            )

        # On the ramp: the lane-change intention forms once the acceleration lane is within reach
        # of the planning horizon; the blinker comes on then and stays on until the merge.
        blinker_t = state.blinker_on_t_s
        reach_x_m = sv.front_x_m + sv.speed_mps * p.horizon_s if ctx.intention_x_m is None else sv.front_x_m
        if blinker_t is None and reach_x_m >= (road.merge_start_m if ctx.intention_x_m is None else ctx.intention_x_m):
            blinker_t = t
        blinker = BLINKER_LEFT if blinker_t is not None else BLINKER_OFF

        gaps = mainline_gaps(world, sv, ctx.perception_range_m)
        beside = gap_beside(world, sv)
        beside_label = beside.label
        road_ok = road.can_change_lane(sv.x_m, RAMP_LANE, MAIN_RIGHT_LANE)
        change_ok = np.array([road_ok and g[0] == beside_label for g in gaps], dtype=bool)
        hv = hv_leader = None
        for v in world.vehicles:
            if v.role == ROLE_HV and v.lane == MAIN_RIGHT_LANE and abs(v.x_m - sv.x_m) <= ctx.perception_range_m:
                hv = v
        if hv is not None:
            hv_leader = next((g[1] for g in gaps if g[2] is hv), None)
        ev = self._evaluate(ctx, sv, gaps, change_ok, hv, hv_leader)
        value = ev["value"]
        gi, ai = np.unravel_index(int(np.argmax(value)), value.shape)
        gi, ai = int(gi), int(ai)
        override = ""
        lane_change = False
        if self._change[ai]:
            ok, why, _ = lane_change_check(world, sv, ctx.lane_change_duration_s, p.safety)
            if not ok:
                override = f"lane change refused: {why}"
            elif blinker_t is None or t - blinker_t < p.signal_lead_s - 1e-9:
                override = "lane change deferred: blinker not on long enough"
            elif state.abort_t_s is not None and t - state.abort_t_s < p.abort_cooldown_s:
                override = "lane change deferred: just aborted"
            else:
                lane_change = True
            if not lane_change:
                ai = int(np.argmax(value[gi, : self._n_acc]))
        a_game = float(self._a_of[ai])
        a_smooth = min(max(a_game, a_prev - p.exec_jerk_mps3 * dt), step_up)
        a_lane = min(lane_accel_mps2(world, sv, p.safety), ramp_end_accel_mps2(world, sv, p.safety))
        a = min(a_smooth, a_lane)
        if a < a_smooth - 1e-9 and not override:
            override = "IDM bound: ramp lane / stop before the ramp end"

        commands = {
            sv.vid: Command(
                accel_mps2=a,
                lane_change_to=MAIN_RIGHT_LANE if lane_change else None,
                blinker=blinker,
                lane_change_duration_s=ctx.lane_change_duration_s if lane_change else None,
            )
        }
        extra: list[tuple[str, float]] = [
            ("p_j_coalition", ev["p_j"]),
            ("k_trust", p.weights.sv.k_trust),
            ("n_gaps", float(len(gaps))),
            ("game_kind", float(ev["kinds"][gi])),
        ]
        kind = int(ev["kinds"][gi])
        partner = gaps[gi][2]
        if kind == KIND_HV:
            extra.extend((f"p_fv_a={r:+.1f}", float(q)) for r, q in zip(self._resp, ev["probs"][gi, ai], strict=True))
        elif kind == KIND_AV:
            (d_sv, d_av), refused, ref = ev["coop"][gi]
            agreed = bool(ev["agreed"][gi, ai])
            r_idx = int(ev["resp_idx"][gi, ai])
            u_s, u_p = float(ev["u_sv"][gi, ai, r_idx]), float(ev["u_av"][gi, ai, r_idx])
            chk = check_agreement((u_s, u_p), (d_sv, d_av), u_s + u_p)
            agreed = agreed and chk.accepted
            extra.extend(
                [
                    ("agreement", float(agreed)),
                    ("agreed_partner_accel_mps2", float(self._resp[r_idx])),
                    ("disagreement_u_sv", d_sv),
                    ("disagreement_u_av", d_av),
                    ("unconstrained_refused", float(refused)),
                ]
            )
            extra.extend((f"p_fv_a={r:+.1f}", float(i == r_idx)) for i, r in enumerate(self._resp))
            if agreed and blinker_t is not None:
                # The binding agreement: the partner AV really executes its part, never faster
                # than its own IDM allows (the safety layer applies to it too).
                a_partner = min(float(self._resp[r_idx]), idm_for(world.vehicles, partner, world.params.av_idm, road))
                commands[partner.vid] = Command(accel_mps2=a_partner)
        cands = self._candidates(gaps, ev)
        rec = record(self._labels[ai], gaps[gi][0], a, lane_change, blinker, override, cands, extra)
        return Decision(commands, rec), TgldState(blinker_t, state.abort_t_s, a)

    def _candidates(self, gaps, ev) -> list[Candidate]:
        """One candidate row per (gap, action) with its payoff components."""
        n_g, n_a = ev["value"].shape
        ri = ev["resp_idx"]
        g_idx = np.arange(n_g)[:, None]
        a_idx = np.arange(n_a)[None, :]
        table = np.stack(
            [
                ev["value"],
                ev["feasible"],
                ev["e_u_sv"],
                ev["us_sv"][g_idx, a_idx, ri],
                np.broadcast_to(ev["ue_sv"], (n_g, n_a)),
                np.broadcast_to(ev["uc_sv"], (n_g, n_a)),
                ev["u1"],
                np.broadcast_to(ev["u2"], (n_g, n_a)),
                ev["e_u_fv"],
                self._resp[ri],
            ],
            axis=-1,
        ).tolist()
        names = _CANDIDATE_QUANTITIES
        labels = self._labels
        # An infeasible candidate keeps only its value (-inf) and feasibility: its payoff parts
        # were never in the running, and leaving them out halves the size of decisions.csv.
        return [
            Candidate(labels[a], gaps[g][0], tuple(zip(names, row, strict=True)) if row[1] else _INFEASIBLE)
            for g, rows in enumerate(table)
            for a, row in enumerate(rows)
        ]


def make_tgld_controller(trust_aware: bool = True, params: TgldParams | None = None) -> TgldController:
    """The TGLD controller ("tgld"), or with ``trust_aware=False`` the baseline ("baseline")."""
    base = params or TgldParams()
    return TgldController(replace(base, trust_aware=trust_aware))


__all__ = ["TgldController", "TgldParams", "TgldState", "make_tgld_controller"]
