"""The TGLD controller (paper Sec. II-A to II-C), its baselines, and its ablation arms.

One decision (at ``Rates.decision_hz``, 10 Hz by default), each step a paragraph of
docs/controller.md and a method of ``TgldController``:

1. **Candidate gaps** (``_scene``): every gap of the target lane (lane 1) within the perception
   range (``ctx.perception_range_m``), each a two-vehicle sub-game between the SV and the gap's
   follower (``tgld.game``): cooperative against an AV, SV-led Stackelberg against the HV,
   none against the non-interacting leading AV2 or an open end.
2. **Planned actions** (``_predict``): an action (a, c) has a in ``accel_grid_mps2`` and c in
   {keep, left}; its longitudinal part is a minimum-jerk profile from the SV's current
   (x, v, a) to a target speed (``tgld.controllers.longitudinal``). The follower's responses
   are planned the same way from its own state. Every (gap, action, response) is evaluated at
   ``horizon_samples`` instants up to ``horizon_s``; lead vehicles keep their speed.
3. **Payoffs** (``_payoffs``): eqs. (4) and (8), comfort scored on the planned profile's jerk.
4. **The HV's predicted response** (``_response``): a trust-weighted mixture of a cooperating
   HV and one that takes no part in the merge (a non-participant).
5. **Feasibility** (``_feasibility``): predicted collisions under plausible responses.
6. **Trust reward** (``_trust_reward``): eqs. (5)-(7).
7. **Sub-games and choice** (``_solve``): the coalition value eq. (1) of every (gap, action);
   the highest is chosen. Only the plan's first decision interval is executed (receding horizon).
8. **Safety layer** (``tgld.controllers.safety``): critical-gap check (against the HV, its lag
   gap under the predicted response, in expectation or over its plausible responses,
   ``_lag_margin``), blinker lead time, abort rule, and an IDM
   bound on the executed acceleration (stop line before the ramp end).

Arms (``TGLD_VARIANTS``), all the same game and safety layer:

- ``tgld``: p_j from the trust estimator in the response and in eq. (1), with the trust reward;
- ``baseline``: no trust, p_j = 0 in the response and in eq. (1), k_trust = 0;
- ``static_trust``: p_j frozen at its prior 0.5 (isolates the paper's *dynamic* trust);
- ``tgld_no_reward``: p_j from the estimator, k_trust = 0 (isolates the trust reward, eqs. 5-7).

docs/controller.md gives every choice the paper leaves open.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from tgld.controllers import Candidate, Decision, DecisionContext, DecisionRecord, decision_record
from tgld.controllers.gap_acceptance import mainline_gaps
from tgld.controllers.longitudinal import PlannedProfiles, plan_accel_at_mps2, plan_profiles, plan_profiles_batch
from tgld.controllers.safety import (
    SafetyParams,
    abort_check,
    gap_beside,
    lag_margin_m,
    lane_accel_mps2,
    lane_change_check,
    ramp_end_accel_mps2,
)
from tgld.game import check_agreement, cooperative, stackelberg
from tgld.payoffs import (
    PayoffWeights,
    follower_payoffs,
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
from tgld.sim import World, idm_for
from tgld.vehicle import BLINKER_LEFT, BLINKER_OFF, ROLE_AV, ROLE_HV, Command, Vehicle

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

KIND_NONE = 0
"""Sub-game without a responding follower (open end, or the non-interacting AV2)."""
KIND_HV = 1
"""Non-cooperative Stackelberg sub-game against the HV."""
KIND_AV = 2
"""Cooperative sub-game against a partner AV."""
KIND_NAMES = {KIND_NONE: "none", KIND_HV: "stackelberg", KIND_AV: "cooperative"}

TrustSource = Literal["estimate", "static", "none"]
"""Where the arm's p_j comes from: the online estimate, the prior held fixed, or nowhere (p_j = 0)."""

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
    "plan_max_jerk_mps3",
)
"""Quantities of each candidate row: coalition value eq. (1), feasibility, the SV's expected payoff
eq. (8) and its parts, the trust terms eqs. (6)-(7), the follower's payoff and predicted response,
and the largest |jerk| of the SV's planned profile."""

_INFEASIBLE = (("value", float("-inf")), ("feasible", 0.0))

_EPS_SPEED_MPS = 0.1  # speeds are floored here in THW so a stopped vehicle's THW stays finite and signed


class Gap(NamedTuple):
    """A gap of the target lane: its label and the vehicles that bound it."""

    label: str
    """``"lead|lag"`` with ``-`` for an open end."""
    lead: Vehicle | None
    """The vehicle ahead of the gap (None: open ahead)."""
    lag: Vehicle | None
    """The vehicle behind the gap, the sub-game's follower (None: open behind)."""


@dataclass(frozen=True, slots=True)
class TgldParams:
    """Parameters of the TGLD controller and of its arms."""

    trust_source: TrustSource = "estimate"
    """Where p_j comes from: ``"estimate"`` (the episode's trust model), ``"static"``
    (``static_p_j``), ``"none"`` (p_j = 0: the no-trust baseline)."""
    static_p_j: float = 0.5
    """p_j of the ``"static"`` source: the estimator's prior (paper Sec. II-D) [-]."""
    trust_reward: bool = True
    """False: k_trust = 0, no trust reward (eqs. 5-7) in U_SV."""
    name: str = "tgld"
    """Name of the arm in records and results."""
    weights: PayoffWeights = PayoffWeights()
    """Payoff weights and normalisation (eqs. 4, 5, 8)."""
    safety: SafetyParams = field(default_factory=SafetyParams)
    """The shared safety layer (its defaults: critical gaps, abort rule, stop line before the ramp end)."""
    accel_grid_mps2: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    """The SV's discrete actions a [m/s^2]: the acceleration a planned profile settles to
    (``tgld.controllers.longitudinal``)."""
    response_grid_mps2: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    """The follower's discrete responses a^FV [m/s^2], planned the same way."""
    horizon_s: float = 3.0
    """Prediction horizon of one action [s]."""
    horizon_samples: int = 6
    """Instants at which the rollout is evaluated, evenly spaced up to the horizon [-]."""
    plan_time_s: float = 3.0
    """Shortest transition time of a planned profile to its target speed [s] (the horizon)."""
    plan_jerk_mps3: float = 1.0
    """A planned profile takes longer rather than exceed this |jerk| [m/s^3]. Round 7: an automated
    vehicle's comfort bound, Autoware's "normal" planning jerk of +-1.0 m/s^3 (autoware_launch,
    ``config/planning/scenario_planning/common/common.param.yaml``; its hard limit is 1.5), below
    the executor's 2.5 m/s^3 (ISO 15622) safety bound. Rounds 3-6 used 2.0, chosen only to be
    below the limiter (docs/controller.md, "Round 7")."""
    follow_jerk_mps3: float = 1.0
    """The command approaches the safety layer's IDM bound (or the lane-following IDM) at most
    this fast when the bound asks for no more than ``urgent_decel_mps2`` [m/s^3]; the same comfort
    bound as ``plan_jerk_mps3`` (round 7; 2.0 before)."""
    response_jerk_mps3: float = 2.0
    """The followers' predicted responses (a^FV) are planned within this |jerk| [m/s^3]: a driver's
    bound, not the SV's comfort bound, so round 7 leaves the responses as rounds 3-6 planned
    them (they shared ``plan_jerk_mps3`` = 2.0 until then)."""
    urgent_decel_mps2: float = 2.0
    """An IDM bound below this deceleration (a negative acceleration beyond -this) is applied at
    once, whatever the jerk: comfort never delays urgent braking [m/s^2]."""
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
    """Safety bound on the executed acceleration's rate of change [m/s^3]: the plan is
    followed within it (the safety layer's IDM bound applies at once)."""
    partner_min_speed_mps: float = 5.0
    """A cooperative agreement may slow the partner AV to this speed but never further: a
    mainline AV that stops for a waiting SV stalls both (observed as a deadlock) [m/s]."""
    sv_desired_speed_mps: float = 15.0
    """v_desired of the SV [m/s]."""
    fv_desired_speed_mps: float = 15.0
    """v_desired the SV assumes for followers [m/s] (the mainline speed)."""
    hv_noncoop: Literal["non_participant", "selfish_follower", "uniform"] = "non_participant"
    """The non-cooperative component of the HV's predicted response (weight 1 - p_j): an HV that
    takes no part in the SV's merge and answers its own leader as if the SV stayed out
    (``"non_participant"``), the self-interested Stackelberg follower of eq. (6) that
    anticipates the SV (``"selfish_follower"``, the model registered 2026-12-16), or an HV whose
    response the SV cannot predict at all, every response equally likely (``"uniform"``: a
    development measurement after registration 8, docs/controller.md "Round 7"; §III-C's D-L
    drivers show "inconsistent, unstable reactions")."""
    hv_coop_on: Literal["lane_change", "any_action", "signalled"] = "any_action"
    """Which SV actions the HV's cooperative component answers. Round 6 (registration 5): ``"any_action"``,
    the mixture as issue 10 writes it, P(a_FV | a_SV) = p_j softmax(U_FV + U_SV) + (1 - p_j) softmax(U_FV)
    for every SV action, chosen on development seeds 1400-1402 with ``coalition_value = "as_printed_hv"``
    (docs/controller.md, "Round 6"). Rounds 4-5 (registrations 3-4) used ``"lane_change"``. With
    ``"lane_change"`` the HV's cooperation (yielding) answers the SV's lane change into its gap
    only; to a keep action the HV answers as the non-cooperative component, whatever p_j, so a
    keep action is not credited with a yield it has not asked for (docs/controller.md, "Round 4").
    ``"any_action"`` is registration 2's model (the cooperative component answers keep too).
    ``"signalled"`` (round 6): the cooperative component answers the SV's lane change always, and
    its keep actions too once the blinker is on: the HV answers the signalled intention ("When the
    SV initiates a lane-changing intention by activating the left-turn signal, the HV could decide
    whether to yield or not", Sec. III-A); before the blinker it is ``"lane_change"``."""
    coalition_value: Literal["hv_disagreement", "as_printed", "as_printed_hv"] = "as_printed_hv"
    """How eq. (1) counts the follower's payoff in a sub-game's coalition value (round 6,
    docs/controller.md, "Round 6"; the default since registration 5 is ``"as_printed_hv"``). ``"hv_disagreement"`` (rounds 2-5): against the HV
    ``E[U_SV] + p_j (E[U_HV] - E_nc[U_HV])``, the HV measured from its disagreement point (0 at
    p_j = 0 and small); against AV3 ``U_SV + (U_AV3 - U_AV3^0)``. ``"as_printed"``: eq. (1) as the
    paper prints it, "v(Omega) = sum u_i + sum (p_j u_j)", with no reference: against the HV
    ``E[U_SV] + p_j E[U_HV]`` for every candidate (keep included), against AV3 ``U_SV + U_AV3``,
    with no follower ``U_SV``. ``"as_printed_hv"``: the HV's term as printed, the AV's measured
    from its status quo as before (``U_SV + (U_AV3 - U_AV3^0)``)."""
    trust1_response: Literal["mixture", "payoff_fv"] = "mixture"
    """The HV response that U_trust,1 (eq. 6) scores in the HV's gap: the trust-weighted mixture the
    game predicts (``"mixture"``, rounds 2-5: a trusting HV predicted to brake hard for the SV counts
    as an impact), or, as the paper models it, the logit response to the HV's own payoff U_FV,
    "assuming rational behavior guided by their payoff function U_FV" (Sec. II-C; ``"payoff_fv"``,
    round 6's candidate 4: p_j then does not enter U_trust,1)."""
    predicted_lag_check: bool = True
    """True: against the HV, the safety layer's critical lag gap is checked under the HV's
    predicted response (the trust-weighted mixture, in expectation) instead of a lag that keeps
    its speed; False: the fixed rule for every lag (docs/controller.md, "The critical gap
    against the HV")."""
    lag_check_response: Literal["expected", "plausible"] = "expected"
    """How the predicted critical lag gap against the HV (``predicted_lag_check``) reads the HV's
    predicted response: its margin in expectation under the trust-weighted mixture
    (``"expected"``, rounds 3-7), or the smallest margin over every response at least
    ``plausible_prob`` likely (``"plausible"``, a development measurement after registration 8):
    the critical gap must then hold in every response the prediction cannot rule out, as the
    collision check (``min_predicted_gap_m``) already must. The non-cooperative component weighs
    1 - p_j, so at low trust more of its responses count ("This lack of trust can lead to
    uncertain human responses", Sec. I; "low-trust human drivers tend to induce more defensive
    behaviors from AVs", Sec. IV). docs/controller.md, "Round 8". No effect when
    ``predicted_lag_check`` is False. The most likely response always counts (it is the only one
    when ``plausible_prob`` exceeds every response's probability)."""
    game_before_intention: bool = True
    """True (rounds 1-8): the game chooses the gap and the SV's action from the first decision on the
    ramp, before the intention forms. False (a development measurement): before the intention the
    SV follows the ramp lane (its IDM) and the game starts with the blinker, in the order of the
    design: the SV "signals left when it forms its lane-change intention, chooses a gap and a time"."""
    lead_urgency_check: bool = True
    """True (round 7): a lane change may start only if the SV's IDM acceleration behind the gap's
    lead (the lane-following IDM of the safety layer) is no harsher than ``-urgent_decel_mps2``,
    so a move never begins with the urgent braking the execution applies at once, whatever the
    jerk (MOBIL's safety criterion, Kesting, Treiber & Helbing 2007, bounds the new follower's
    deceleration by b_safe; this bounds the SV's own). False: rounds 3-6, where at p_j = 0.1 a
    quarter of the lane changes began with braking at the 2.5 m/s^3 limiter (docs/controller.md,
    "Round 7")."""

    @property
    def trust_aware(self) -> bool:
        """True when p_j enters the response and eq. (1) at all (every arm but ``baseline``)."""
        return self.trust_source != "none"


@dataclass(frozen=True, slots=True)
class TgldState:
    """The controller's memory between decisions."""

    blinker_on_t_s: float | None = None
    """When the lane-change intention formed and the blinker came on [s]."""
    abort_t_s: float | None = None
    """Time of the last abort [s]."""
    accel_cmd_mps2: float = 0.0
    """Last executed acceleration command [m/s^2]."""


class Scene(NamedTuple):
    """Step 1: the candidate gaps and their vehicles as arrays (G gaps).

    The records of one decision's steps are NamedTuples: built several times per decision, they
    cost a fraction of a frozen dataclass's construction (issue 10, decision latency).
    """

    gaps: tuple[Gap, ...]
    """The candidate gaps, front to back."""
    kinds: IntArray
    """Sub-game kind per gap (``KIND_*``); shape (G,)."""
    lead_x0_m: FloatArray
    """Rear bumper of each gap's lead (inf: open) [m]; shape (G,)."""
    lead_v_mps: FloatArray
    """Speed of each gap's lead [m/s]; shape (G,)."""
    lag_x0_m: FloatArray
    """Front bumper of each gap's follower (-inf: open) [m]; shape (G,)."""
    lag_v_mps: FloatArray
    """Speed of each gap's follower [m/s]; shape (G,)."""
    lag_a_mps2: FloatArray
    """Acceleration of each gap's follower [m/s^2]; shape (G,)."""
    hv_rows: BoolArray
    """kinds == KIND_HV, as a column; shape (G, 1)."""
    av_rows: BoolArray
    """kinds == KIND_AV, as a column; shape (G, 1)."""
    none_rows: BoolArray
    """kinds == KIND_NONE, as a column; shape (G, 1)."""
    hv_gaps: list[int]
    """Indices of the gaps whose follower is the HV."""
    av_gaps: list[int]
    """Indices of the gaps whose follower is a partner AV."""


class Prediction(NamedTuple):
    """Step 2: planned profiles and the bumper gaps and headways they give (K samples)."""

    plan: PlannedProfiles
    """Every plan of the decision in one batch: the SV's na actions, then each follower's F
    responses (na + G F rows); ``sv_plan`` and ``fv_plan`` are its two parts."""
    desired_speed_mps: FloatArray
    """v_desired of each plan of the batch (the SV's, then the followers') [m/s]; (na + G F,)."""
    sv_plan: PlannedProfiles
    """The SV's planned profile per acceleration; positions and speeds (na, K)."""
    fv_plan: PlannedProfiles
    """Each follower's planned response; positions and speeds (G, F, K)."""
    lead_rear_m: FloatArray
    """Each lead's rear bumper at the samples [m]; (G, K)."""
    front_gap_m: FloatArray
    """Bumper gap SV -> lead [m]; (G, na, K)."""
    rear_gap_m: FloatArray
    """Bumper gap follower -> SV [m]; (G, na, F, K)."""
    thw_pair_s: FloatArray
    """The smaller of the SV's and the follower's THW [s]; (G, na, F, K)."""
    sv_rear_m: FloatArray
    """The SV's rear bumper at the samples [m]; (na, K)."""
    sv_speed_floor_mps: FloatArray
    """The SV's planned speeds floored at ``_EPS_SPEED_MPS`` (the THW denominators) [m/s]; (na, K)."""
    fv_speed_floor_mps: FloatArray
    """The followers' planned speeds floored the same way [m/s]; (G, F, K)."""


class Payoffs(NamedTuple):
    """Step 3: every payoff of every (gap, action, response) (A = 2 na actions)."""

    us_sv: FloatArray
    """SV safety utility; (G, A, F)."""
    ue_sv: FloatArray
    """SV efficiency utility; (A,)."""
    uc_sv: FloatArray
    """SV comfort utility, from its planned profile's jerk; (A,)."""
    u_sv_base: FloatArray
    """SV payoff eq. (8) without the trust reward; (G, A, F)."""
    u_hv: FloatArray
    """The follower's payoff as an HV, eq. (4); (G, A, F)."""
    u_hv0: FloatArray
    """The follower's eq. (4) payoff if the SV stays out of its gap; (G, F)."""
    u_hv_stack: FloatArray
    """The follower's eq. (4) payoff per SV acceleration (the same for keep and change), then
    with the SV out of its gap (row na); (G, na + 1, F)."""
    u_av: FloatArray
    """The follower's payoff as an AV, eq. (8) without trust reward; (G, A, F)."""
    u_av0: FloatArray
    """The AV follower's payoff if the SV stays out; (G, F)."""
    collide: BoolArray
    """A predicted bumper gap below ``min_predicted_gap_m``; (G, A, F)."""


class HvResponse(NamedTuple):
    """Step 4: the HV's predicted response distributions over the response grid; each (G, A, F)."""

    mixture: FloatArray
    """The trust-weighted mixture p_j coop + (1 - p_j) noncoop: the prediction the game uses."""
    noncooperative: FloatArray
    """The non-cooperative component: a non-participant (``TgldParams.hv_noncoop``, default) or
    the self-interested logit follower of eq. (6)."""
    cooperative: FloatArray
    """The coalition member's response, a logit of U_FV + U_SV."""
    status_quo: FloatArray
    """The HV's logit response (eq. 6) with the SV out of its gap, per gap; (G, F)."""


class CoopInfo(NamedTuple):
    """What the decision record keeps of a cooperative sub-game."""

    disagreement_u_sv: float
    """SV payoff at the disagreement point [-]."""
    disagreement_u_av: float
    """Partner payoff at the disagreement point [-]."""
    unconstrained_refused: bool
    """The best joint action broke individual rationality and was refused."""
    u_av_ref: float
    """The partner's payoff if the SV stayed out of its gap [-]."""


class SubGameEvaluation(NamedTuple):
    """The evaluation of every sub-game of one decision: what ``decide`` chooses from and records."""

    kinds: IntArray
    """Sub-game kind per gap; (G,)."""
    value: FloatArray
    """Coalition value eq. (1), -inf where infeasible; (G, A)."""
    feasible: BoolArray
    """Feasible (gap, action); (G, A)."""
    us_sv: FloatArray
    """SV safety utility; (G, A, F)."""
    ue_sv: FloatArray
    """SV efficiency utility; (A,)."""
    uc_sv: FloatArray
    """SV comfort utility; (A,)."""
    u_trust1: FloatArray
    """U_trust,1, eq. (6); (G, A)."""
    u_trust2: FloatArray
    """U_trust,2, eq. (7) per action; (A,)."""
    u_sv: FloatArray
    """SV payoff eq. (8) with the trust reward; (G, A, F)."""
    e_u_sv: FloatArray
    """Expected (or agreed) SV payoff; (G, A)."""
    e_u_fv: FloatArray
    """Expected (or agreed) follower payoff; (G, A)."""
    u_av: FloatArray
    """AV follower payoffs; (G, A, F)."""
    probs: FloatArray
    """The HV's predicted response distribution (the trust-weighted mixture); (G, A, F)."""
    resp_idx: IntArray
    """The follower's most likely or agreed response; (G, A)."""
    agreed: BoolArray
    """A binding agreement exists (cooperative gaps); (G, A)."""
    coop: dict[int, CoopInfo]
    """Per cooperative gap index: disagreement point and refusal."""
    p_j_response: float
    """Weight of the cooperative component of the HV's response [-]."""
    p_j_coalition: float
    """Weight of the HV's payoff in eq. (1) [-]."""
    plan_max_jerk_mps3: FloatArray
    """Largest |jerk| of the SV's plan per action [m/s^3]; (A,)."""
    sv_plan: PlannedProfiles
    """The SV's planned profiles (per acceleration)."""
    lag_margin_m: FloatArray
    """Expected margin of the critical lag gap under the HV's predicted response (the mixture;
    NaN where the follower is not the HV) [m]; (G, A)."""


class TgldController:
    """The trust-aware game-theoretic lane-changing controller, or one of its arms."""

    def __init__(self, params: TgldParams | None = None) -> None:
        p = params or TgldParams()
        if not p.trust_reward:
            p = replace(p, weights=replace(p.weights, sv=replace(p.weights.sv, k_trust=0.0)))
        self.params = p
        self.name = p.name
        acc = np.asarray(p.accel_grid_mps2, dtype=float)
        self._acc = acc
        self._n_acc = acc.size
        self._resp = np.asarray(p.response_grid_mps2, dtype=float)
        self._f0 = int(np.argmin(np.abs(self._resp)))  # "keep speed" response of a non-interacting vehicle
        self._t = np.linspace(p.horizon_s / p.horizon_samples, p.horizon_s, p.horizon_samples)
        self._favourable = self._resp >= p.favourable_min_accel_mps2
        self._resp_up = self._resp > 0.0
        self._labels = tuple(f"a={a:+.1f},c={c}" for c in ("keep", "left") for a in acc)
        self._change = np.repeat([False, True], acc.size)
        self._a_of = np.tile(acc, 2)
        # Constants of every decision, computed once (the same numbers each decision would compute).
        self._merge_bonus = p.merge_share * self._change  # the merge share of U_eff per action
        self._a_idx = np.arange(2 * acc.size)[None, :]
        self._p_fv_labels = tuple(f"p_fv_a={r:+.1f}" for r in self._resp)
        # The samples within the safety layer's closing horizon (``_lag_margin``): a prefix of the
        # ascending samples, with t = 0 in front.
        keep_t = self._t <= p.safety.closing_horizon_s + 1e-9
        self._n_close = int(np.count_nonzero(keep_t))
        self._t_close = np.concatenate([[0.0], self._t[keep_t]])
        self._plan_batch: dict[int, tuple[FloatArray, FloatArray, FloatArray]] = {}

    def init_state(self) -> TgldState:
        """Fresh memory for a trial."""
        return TgldState()

    def trust_weight(self, hv_trust: float) -> float:
        """The arm's p_j given the episode's estimate: the estimate, the prior, or 0."""
        p = self.params
        if p.trust_source == "none":
            return 0.0
        # min/max on floats: the value of np.clip(x, 0, 1), without its per-call cost.
        if p.trust_source == "static":
            return float(min(max(p.static_p_j, 0.0), 1.0))
        return float(min(max(hv_trust, 0.0), 1.0))

    # -- the game, step by step (docs/controller.md, "One decision") ------------------------

    def _scene(self, gaps: list[Gap]) -> Scene:
        """Step 1: the candidate gaps' vehicles as arrays, and the sub-game of each gap."""

        def kind(f: Vehicle | None) -> int:
            if f is None:
                return KIND_NONE
            return KIND_HV if f.role == ROLE_HV else KIND_AV if f.role == ROLE_AV else KIND_NONE

        lags = [g.lag for g in gaps]
        kinds = [kind(f) for f in lags]
        kind_col = np.array(kinds, dtype=np.int64)[:, None]
        return Scene(
            gaps=tuple(gaps),
            kinds=kind_col[:, 0],
            lead_x0_m=np.array([g.lead.x_m - 0.5 * g.lead.length_m if g.lead else np.inf for g in gaps]),
            lead_v_mps=np.array([g.lead.speed_mps if g.lead else 0.0 for g in gaps]),
            lag_x0_m=np.array([f.x_m + 0.5 * f.length_m if f else -np.inf for f in lags]),
            lag_v_mps=np.array([f.speed_mps if f else 0.0 for f in lags]),
            lag_a_mps2=np.array([f.accel_mps2 if f else 0.0 for f in lags]),
            hv_rows=kind_col == KIND_HV,
            av_rows=kind_col == KIND_AV,
            none_rows=kind_col == KIND_NONE,
            hv_gaps=[i for i, k in enumerate(kinds) if k == KIND_HV],
            av_gaps=[i for i, k in enumerate(kinds) if k == KIND_AV],
        )

    def _batch_of(self, n_gaps: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(planned acceleration, v_desired, jerk bound) of each plan of one batch: the SV's actions,
        then each follower's responses (the same for every decision with ``n_gaps`` gaps: kept)."""
        batch = self._plan_batch.get(n_gaps)
        if batch is None:
            p = self.params
            n = n_gaps * self._resp.size
            batch = (
                np.concatenate([self._acc, np.tile(self._resp, n_gaps)]),
                np.concatenate([np.full(self._n_acc, p.sv_desired_speed_mps), np.full(n, p.fv_desired_speed_mps)]),
                np.concatenate([np.full(self._n_acc, p.plan_jerk_mps3), np.full(n, p.response_jerk_mps3)]),
            )
            self._plan_batch[n_gaps] = batch
        return batch

    def _predict(self, sv: Vehicle, sc: Scene) -> Prediction:
        """Step 2: planned profiles of the SV's actions and the followers' responses, and their gaps."""
        p = self.params
        t = self._t
        na, n_f, n_g = self._n_acc, self._resp.size, sc.kinds.size
        lag_known = np.isfinite(sc.lag_x0_m)
        # One batch of plans: the SV's na actions, then every follower's F responses (G F plans).
        lag_x0 = np.where(lag_known, sc.lag_x0_m, 0.0)
        batch_accel, batch_desired_speed, batch_jerk = self._batch_of(n_g)
        plan = plan_profiles_batch(
            np.array([sv.x_m] * na + [x for x in lag_x0.tolist() for _ in range(n_f)]),
            np.array([sv.speed_mps] * na + [v for v in sc.lag_v_mps.tolist() for _ in range(n_f)]),
            np.array([sv.accel_mps2] * na + [a for a in sc.lag_a_mps2.tolist() for _ in range(n_f)]),
            batch_accel,
            t,
            p.plan_time_s,
            max_jerk_mps3=batch_jerk,
        )
        sv_plan = PlannedProfiles(
            plan.x_m[:na],
            plan.speed_mps[:na],
            plan.max_abs_jerk_mps3[:na],
            plan.duration_s[:na],
            plan.c3[:na],
            plan.c4[:na],
        )  # (na, K)
        xf = np.where(lag_known[:, None, None], plan.x_m[na:].reshape(n_g, n_f, -1), -np.inf)
        g_f = (n_g, n_f)
        fv_plan = PlannedProfiles(
            xf,
            plan.speed_mps[na:].reshape(n_g, n_f, -1),
            plan.max_abs_jerk_mps3[na:].reshape(g_f),
            plan.duration_s[na:].reshape(g_f),
            plan.c3[na:].reshape(g_f),
            plan.c4[na:].reshape(g_f),
        )  # (G, F, K)
        half_s = 0.5 * sv.length_m
        xs, vs = sv_plan.x_m, sv_plan.speed_mps
        sv_rear = xs - half_s
        lead_rear = sc.lead_x0_m[:, None] + sc.lead_v_mps[:, None] * t  # (G, K)
        front_gap = lead_rear[:, None, :] - (xs + half_s)[None]
        rear_gap = sv_rear[None, :, None, :] - xf[:, None, :, :]
        vs_f = np.maximum(vs, _EPS_SPEED_MPS)
        vf_f = np.maximum(fv_plan.speed_mps, _EPS_SPEED_MPS)
        thw_front = front_gap / vs_f[None]
        thw_rear = rear_gap / vf_f[:, None]
        thw_pair = np.minimum(thw_front[:, :, None, :], thw_rear)
        return Prediction(
            plan,
            batch_desired_speed,
            sv_plan,
            fv_plan,
            lead_rear,
            front_gap,
            rear_gap,
            thw_pair,
            sv_rear,
            vs_f,
            vf_f,
        )

    def _payoffs(self, ctx: DecisionContext, sv: Vehicle, sc: Scene, pr: Prediction) -> Payoffs:
        """Step 3: the SV's eq. (8) and the follower's eq. (4) (or an AV's eq. 8) on the planned profiles."""
        p = self.params
        w = p.weights
        norm = w.norm
        road = ctx.world.params.road
        half_s = 0.5 * sv.length_m
        xs, vs_f = pr.sv_plan.x_m, pr.sv_speed_floor_mps
        xf, vf_f = pr.fv_plan.x_m, pr.fv_speed_floor_mps

        # SV safety. Change: the worst headway over the horizon, in the lane. Keep: the headways
        # the SV would have if it moved into the gap at the horizon (so keep actions steer it
        # towards the gap), and the headway to the stop line before the ramp end.
        # (u_safe is monotone, so the smaller of two headways gives the smaller of their utilities.)
        na = self._n_acc
        n_g, n_f = xf.shape[:2]
        thw_sv = np.empty((n_g, 2 * na, n_f))
        stop_x = road.ramp_end_m - p.safety.ramp_stop_margin_m
        thw_end = (stop_x - (xs[:, -1] + half_s)) / vs_f[:, -1]
        np.minimum(pr.thw_pair_s[..., -1], thw_end[None, :, None], out=thw_sv[:, :na])  # keep
        pr.thw_pair_s.min(axis=-1, out=thw_sv[:, na:])  # change
        us_sv = u_safe(thw_sv, norm)  # (G, A, F)
        # Efficiency at the horizon, and comfort on the planned profile: its largest |jerk| (the
        # paper's comfort metric is max jerk); for the SV's plans and the followers' in one batch.
        ue_plan = u_efficiency(pr.plan.speed_mps[:, -1], pr.desired_speed_mps)
        uc_plan = u_comfort(pr.plan.max_abs_jerk_mps3, norm)
        ue_speed = ue_plan[:na]
        ue_sv = (1.0 - p.merge_share) * np.concatenate([ue_speed, ue_speed]) + self._merge_bonus  # (A,)
        uc_sv = np.concatenate([uc_plan[:na], uc_plan[:na]])  # (A,)
        collide = np.zeros((n_g, 2 * na, n_f), dtype=bool)  # keep actions never collide in lane 1
        np.less(
            np.minimum(pr.front_gap_m[:, :, None, :], pr.rear_gap_m).min(axis=-1),
            p.min_predicted_gap_m,
            out=collide[:, na:],
        )

        # Follower payoffs. Its leader is the gap's lead, and the SV once the SV is ahead of it:
        # the follower anticipates the signalling SV coming into its gap, for keep and change alike.
        # Row na of the action axis: the SV stays out (the status quo, U^0).
        fv_lead_gap = pr.lead_rear_m[:, None, :] - xf  # (G, F, K)
        sv_ahead = pr.sv_rear_m[None, :, None, :] > xf[:, None, :, :]
        fv_gap = np.empty((n_g, na + 1) + xf.shape[1:])
        np.minimum(fv_lead_gap[:, None], np.where(sv_ahead, pr.rear_gap_m, np.inf), out=fv_gap[:, :na])
        fv_gap[:, na] = fv_lead_gap
        fv_us = u_safe((fv_gap / vf_f[:, None]).min(axis=-1), norm)  # (G, na + 1, F)
        fv_ue = ue_plan[na:].reshape(n_g, n_f)  # (G, F)
        fv_uc = uc_plan[na:].reshape(n_g, n_f)  # (G, F): the response's planned jerk
        # Eq. (4) as an HV, and an AV's eq. (8) without trust reward; c does not change the follower's view.
        u_hv_all, u_av_all = follower_payoffs(ctx.hv_gamma, fv_us, fv_ue[:, None], fv_uc[:, None], w)
        u_hv = np.concatenate([u_hv_all[:, :na], u_hv_all[:, :na]], axis=1)  # (G, A, F)
        u_av = np.concatenate([u_av_all[:, :na], u_av_all[:, :na]], axis=1)
        u_hv0, u_av0 = u_hv_all[:, na], u_av_all[:, na]  # (G, F): the SV stays out
        u_sv_base = sv_payoff(us_sv, ue_sv[None, :, None], uc_sv[None, :, None], 0.0, w.sv)  # (G, A, F)
        return Payoffs(us_sv, ue_sv, uc_sv, u_sv_base, u_hv, u_hv0, u_hv_all, u_av, u_av0, collide)

    def _response(self, pay: Payoffs, p_resp: float, signalled: bool = False) -> HvResponse:
        """Step 4: the HV's predicted response, the trust-weighted mixture, and its two components.

        Meaningful where kind == HV. The cooperative component maximises the pair's value
        U_FV + U_SV, with the SV's payoff without its trust reward (the reward itself depends on
        this response: no recursion). The non-cooperative component is, by default
        (``hv_noncoop = "non_participant"``), an HV that takes no part in the SV's merge: the
        logit (eq. 6) of its payoff with the SV out of its gap, U_FV^0 (the "payoff if V_i does
        not participate in the coalition" of eq. 2); with ``"selfish_follower"`` it is the
        self-interested Stackelberg follower of eq. (6), which anticipates the SV's action.
        """
        p = self.params
        beta = p.beta_fv
        na = self._n_acc
        # Round 6 ("signalled"): once the blinker is on, the HV answers every action of the SV.
        coop_on = "any_action" if p.hv_coop_on == "signalled" and signalled else p.hv_coop_on
        coop_on = "lane_change" if coop_on == "signalled" else coop_on
        if coop_on == "lane_change":
            # The cooperative component's logit of each lane change (U_FV + U_SV) and the
            # status quo's (U_FV^0) in one call: row na of the stack is the status quo.
            z = np.empty(pay.u_hv_stack.shape)
            np.add(pay.u_hv_stack[:, :na], pay.u_sv_base[:, na:], out=z[:, :na])
            z[:, na] = pay.u_hv0
            both = logit_probs(z, beta, axis=-1)
            status_quo, coop_change = both[:, na], both[:, :na]
        else:
            status_quo = logit_probs(pay.u_hv0, beta, axis=-1)  # (G, F)
        if p.hv_noncoop == "non_participant":
            noncoop = np.empty(pay.u_hv.shape)
            noncoop[:] = status_quo[:, None, :]
        elif p.hv_noncoop == "uniform":
            noncoop = np.full(pay.u_hv.shape, 1.0 / pay.u_hv.shape[-1])
        else:
            noncoop = logit_probs(pay.u_hv, beta, axis=-1)
        if coop_on == "lane_change":
            # Round 4: the HV's cooperation is its answer to the SV's lane change ("When the SV
            # initiates a lane-changing intention ... the HV could decide whether to yield or not",
            # §III-A; the sub-game is a lane-changing game). To a keep action, the SV stays out of
            # the HV's lane over the horizon, so there is nothing to yield to: the HV answers as
            # the non-cooperative component, and p_j does not enter the keep actions' value.
            coop = np.concatenate([noncoop[:, :na], coop_change], axis=1)
        else:
            coop = logit_probs(pay.u_hv + pay.u_sv_base, beta, axis=-1)
        if p_resp == 0.0:
            return HvResponse(noncoop, noncoop, coop, status_quo)
        return HvResponse(p_resp * coop + (1.0 - p_resp) * noncoop, noncoop, coop, status_quo)

    def _feasibility(self, sc: Scene, pay: Payoffs, probs: FloatArray, change_ok: BoolArray) -> BoolArray:
        """Step 5: lane changes only into the gap beside, and no predicted collision under plausible responses."""
        p = self.params
        feasible = np.where(self._change[None, :], change_ok[:, None], True)  # (G, A)
        plausible = probs >= p.plausible_prob
        hv_collide = (pay.collide & plausible).any(axis=-1)
        fixed_collide = pay.collide[:, :, self._f0]
        feasible &= np.where(sc.hv_rows, ~hv_collide, np.where(sc.none_rows, ~fixed_collide, True))
        return np.asarray(feasible, dtype=bool)

    def _trust_reward(
        self, sc: Scene, pay: Payoffs, probs: FloatArray, feasible: BoolArray, p0_hv: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """Step 6: U_trust,1 (eq. 6) per (gap, action) and U_trust,2 (eq. 7) per action."""
        p = self.params
        n_g = sc.kinds.size
        u1 = np.ones((n_g, 2 * self._n_acc))
        u2 = np.zeros(2 * self._n_acc)
        if p.weights.sv.k_trust == 0.0:
            return u1, u2
        # eq. (6) under the mixture, favourable responses, in the HV's gap; elsewhere the HV's
        # status-quo response (1 without an HV in range).
        # Round 6 ("payoff_fv"): the paper's eq. (6), the HV's rational response to its own U_FV.
        p_t1 = probs if p.trust1_response == "mixture" else logit_probs(pay.u_hv, p.beta_fv, axis=-1)
        u1 = np.where(
            sc.hv_rows,
            trust_1(p_t1, self._favourable),
            trust_1(p0_hv, self._favourable) if p0_hv is not None else 1.0,
        )
        # The FV's most likely response given each SV action, and an observer's model of the SV
        # conditioned on it (eq. 7). An AV follower is predicted by its best response.
        f_hat = np.where(sc.hv_rows, probs.argmax(axis=-1), np.where(sc.av_rows, pay.u_av.argmax(axis=-1), self._f0))
        base = pay.u_sv_base[np.arange(n_g)[:, None], self._a_idx, f_hat]
        obs = np.where(feasible, base, -np.inf).max(axis=0)  # (A,): best over gaps
        u2 = trust_2(logit_probs(obs, p.beta_sv))
        return u1, u2

    def _solve(
        self,
        sc: Scene,
        pr: Prediction,
        pay: Payoffs,
        u_sv: FloatArray,
        feasible: BoolArray,
        probs: FloatArray,
        noncoop: FloatArray,
        p_coal: float,
    ) -> tuple[FloatArray, FloatArray, FloatArray, IntArray, BoolArray, dict[int, CoopInfo]]:
        """Step 7: every sub-game's value (eq. 1) per action, the followers' responses and agreements."""
        p = self.params
        n_g = sc.kinds.size
        n_a = 2 * self._n_acc
        agreed = np.zeros((n_g, n_a), dtype=bool)
        coop: dict[int, CoopInfo] = {}
        # A gap without a responding follower: the SV's payoff against a follower that keeps its speed.
        none_rows = sc.none_rows
        fixed = u_sv[:, :, self._f0]
        value = np.where(none_rows, fixed, -np.inf)
        e_u_sv = np.where(none_rows, fixed, 0.0)
        e_u_fv = np.zeros((n_g, n_a))
        if not sc.hv_gaps:
            resp_idx = np.full((n_g, n_a), self._f0, dtype=np.int64)
        else:
            # Eq. (1) with the HV measured from its disagreement point: its expected payoff
            # if it answered the same SV action as the non-cooperative component (what it
            # gets "if it does not participate in the coalition", as for eq. 2). The HV's
            # term is then the cost of its cooperation, and with the SV's gain from that
            # cooperation the coalition's surplus, which grows with p_j (docs/controller.md).
            # Solved for every gap at once; only the HV's gap keeps it.
            # Round 6 ("as_printed", "as_printed_hv"): eq. (1) as printed, the HV's whole
            # expected payoff weighted by p_j, "used to adjust the HV's contribution to the
            # overall coalition payoff" (Sec. II-A), for every candidate of its gap.
            ref = 0.0 if p.coalition_value != "hv_disagreement" else (noncoop * pay.u_hv).sum(axis=-1)  # (G, A)
            sol = stackelberg(u_sv, pay.u_hv, p.beta_fv, p_coal, ref, probs=probs)
            hv_rows = sc.hv_rows
            value = np.where(hv_rows, sol.value, value)
            e_u_fv = np.where(hv_rows, sol.e_u_fv, e_u_fv)
            e_u_sv = np.where(hv_rows, sol.e_u_sv, e_u_sv)
            resp_idx = np.where(hv_rows, probs.argmax(axis=-1), self._f0)
        for gi in sc.av_gaps:
            # Eq. (1) as printed (round 6, "as_printed"): the AV's payoff with no reference.
            ref_av = 0.0 if p.coalition_value == "as_printed" else float(pay.u_av0[gi].max())
            # The partner may yield down to a floor speed; below it, it may only speed up.
            resp_ok = (pr.fv_plan.speed_mps[gi, :, -1] >= p.partner_min_speed_mps - 1e-9) | self._resp_up
            pairs = feasible[gi][:, None] & ~pay.collide[gi] & resp_ok[None, :]
            csol = cooperative(u_sv[gi], pay.u_av[gi], pairs, ref_av)
            value[gi] = csol.value
            e_u_fv[gi] = csol.u_av
            e_u_sv[gi] = csol.u_sv
            resp_idx[gi] = csol.response
            agreed[gi] = csol.agreed
            d_sv, d_av = csol.disagreement
            coop[gi] = CoopInfo(d_sv, d_av, csol.unconstrained_refused, ref_av)
        value = np.where(feasible, value, -np.inf)
        return value, e_u_sv, e_u_fv, resp_idx, agreed, coop

    def _evaluate(
        self,
        ctx: DecisionContext,
        sv: Vehicle,
        gaps: list[Gap],
        change_ok: BoolArray,
        hv: Vehicle | None,
        hv_leader: Vehicle | None,
        signalled: bool = False,
    ) -> SubGameEvaluation:
        """Steps 1-7: payoffs, predictions and values of every (gap, action).

        ``signalled``: the blinker is on (the SV's lane-change intention is signalled); used by
        ``hv_coop_on = "signalled"`` only.
        """
        p = self.params
        p_j = self.trust_weight(ctx.hv_trust)
        sc = self._scene(gaps)
        pr = self._predict(sv, sc)
        pay = self._payoffs(ctx, sv, sc, pr)
        resp = self._response(pay, p_j, signalled)
        probs, noncoop = resp.mixture, resp.noncooperative
        feasible = self._feasibility(sc, pay, probs, change_ok)
        p0_hv: FloatArray | None
        if sc.hv_gaps:
            p0_hv = resp.status_quo[sc.hv_gaps[0]]
        elif hv is not None:
            p0_hv = self._hv_status_quo(hv, hv_leader, ctx.hv_gamma)
        else:
            p0_hv = None
        lag_margin = self._lag_margin(sv, sc, pr, probs)
        u1, u2 = self._trust_reward(sc, pay, probs, feasible, p0_hv)
        sv_w = p.weights.sv
        ut = trust_reward(u1, u2[None, :], sv_w) if sv_w.k_trust != 0.0 else u1  # eq. (5), (G, A)
        # eq. (8); without a trust reward (k_trust = 0) the term adds 0 and is left out.
        u_sv = pay.u_sv_base + sv_w.k_trust * ut[..., None] if sv_w.k_trust != 0.0 else pay.u_sv_base
        value, e_u_sv, e_u_fv, resp_idx, agreed, coop = self._solve(sc, pr, pay, u_sv, feasible, probs, noncoop, p_j)
        return SubGameEvaluation(
            kinds=sc.kinds,
            value=value,
            feasible=feasible,
            us_sv=pay.us_sv,
            ue_sv=pay.ue_sv,
            uc_sv=pay.uc_sv,
            u_trust1=u1,
            u_trust2=u2,
            u_sv=u_sv,
            e_u_sv=e_u_sv,
            e_u_fv=e_u_fv,
            u_av=pay.u_av,
            probs=probs,
            resp_idx=resp_idx,
            agreed=agreed,
            coop=coop,
            p_j_response=p_j,
            p_j_coalition=p_j,
            plan_max_jerk_mps3=np.concatenate([pr.sv_plan.max_abs_jerk_mps3, pr.sv_plan.max_abs_jerk_mps3]),
            sv_plan=pr.sv_plan,
            lag_margin_m=lag_margin,
        )

    def _lag_margin(self, sv: Vehicle, sc: Scene, pr: Prediction, probs: FloatArray) -> FloatArray:
        """The critical lag gap against the HV under its predicted response, per (gap, action).

        The safety layer's rule takes the lag to keep its speed over the closing horizon. Against
        the HV the game predicts how it answers each SV action (the trust-weighted mixture of a
        cooperating and a non-participating HV), so the check uses that prediction: the margin of
        ``safety.lag_margin_m`` under each planned response, weighted by its probability (E_P,
        ``lag_check_response = "expected"``), or its smallest value over the responses at least
        ``plausible_prob`` likely and the most likely one (``"plausible"``). With a
        non-participant that keeps its speed the expectation is the rule exactly. NaN where the
        follower is not the HV.
        docs/controller.md, "The critical gap against the HV" and "Round 8".
        """
        p = self.params
        out = np.full(probs.shape[:2], np.nan)
        if not sc.hv_gaps:
            return out
        t = self._t_close  # t = 0 and the samples within the closing horizon
        k = self._n_close
        rear0 = sv.x_m - 0.5 * sv.length_m
        n_f = self._resp.size
        for gi in sc.hv_gaps:
            x0, v0 = sc.lag_x0_m[gi], sc.lag_v_mps[gi]
            travel = np.zeros((n_f, k + 1))
            travel[:, 1:] = pr.fv_plan.x_m[gi, :, :k] - x0
            speed = np.empty((n_f, k + 1))
            speed[:, 0] = v0
            speed[:, 1:] = pr.fv_plan.speed_mps[gi, :, :k]
            margin = lag_margin_m(rear0 - x0, sv.speed_mps, t, travel, speed, p.safety)  # (F,)
            if p.lag_check_response == "plausible":
                # The smallest margin over the responses that are not ruled out, per SV action; the
                # most likely response always counts, so the minimum is never over an empty set.
                p_resp = probs[gi]
                counted = (p_resp >= p.plausible_prob) | (p_resp == p_resp.max(axis=1, keepdims=True))
                out[gi] = np.min(np.where(counted, margin[None, :], np.inf), axis=1)
            else:
                out[gi] = probs[gi] @ margin
        return out

    def _hv_status_quo(self, hv: Vehicle, hv_leader: Vehicle | None, gamma: float) -> FloatArray:
        """The HV's response distribution (eq. 6) to its own lane leader, the SV staying out."""
        p = self.params
        norm = p.weights.norm
        t = self._t
        plan = plan_profiles(
            hv.x_m + 0.5 * hv.length_m,
            hv.speed_mps,
            hv.accel_mps2,
            self._resp,
            t,
            p.plan_time_s,
            max_jerk_mps3=p.response_jerk_mps3,
        )
        xf, vf = plan.x_m, plan.speed_mps
        if hv_leader is None:
            us = np.ones(self._resp.size)
        else:
            lead = hv_leader.x_m - 0.5 * hv_leader.length_m + hv_leader.speed_mps * t
            us = u_safe(np.min((lead[None, :] - xf) / np.maximum(vf, _EPS_SPEED_MPS), axis=-1), norm)
        ue = u_efficiency(vf[:, -1], p.fv_desired_speed_mps)
        uc = u_comfort(plan.max_abs_jerk_mps3, norm)
        return logit_probs(hv_payoff(gamma, us, ue, uc, p.weights.hv), p.beta_fv)

    # -- execution --------------------------------------------------------------------------

    def _follow(self, sv: Vehicle, a_target: float, dt: float, rate_mps3: float) -> tuple[float, float]:
        """(accel, rate) of a command that ramps from the SV's acceleration towards ``a_target``.

        The ramp reaches ``a_target`` at the next decision when it can within ``rate_mps3``.
        A target below ``-urgent_decel_mps2`` that needs harder braking than the ramp gives is
        commanded at once (the vehicle's own jerk limits then apply): comfort never delays
        urgent braking.
        """
        p = self.params
        a0 = sv.accel_mps2
        if a_target < -p.urgent_decel_mps2 and a_target < a0 - rate_mps3 * dt - 1e-9:
            return a_target, 0.0
        rate = min(max((a_target - a0) / dt, -rate_mps3), rate_mps3)
        return a0, rate

    def _ramp_bound_mps2(self, world: World, sv: Vehicle) -> float:
        """The safety layer's IDM bound on the ramp: the ramp lane and the stop line before its end [m/s^2]."""
        p = self.params
        return min(lane_accel_mps2(world, sv, p.safety), ramp_end_accel_mps2(world, sv, p.safety))

    # -- the decision -----------------------------------------------------------------------

    def decide(self, ctx: DecisionContext, state: TgldState, rng: np.random.Generator) -> tuple[Decision, TgldState]:
        """One decision of the SV; ``rng`` is unused (the controller is deterministic)."""
        p = self.params
        world = ctx.world
        sv = world.vehicle(ctx.sv_vid)
        road = world.params.road
        t = world.t_s
        dt = ctx.decision_dt_s

        def record(
            action: str,
            gap: str,
            accel: float,
            lc: bool,
            blinker: int,
            override: str = "",
            cands: tuple[Candidate, ...] = (),
            extra: tuple[tuple[str, float], ...] = (),
        ) -> DecisionRecord:
            return decision_record(
                ctx,
                self.name,
                action=action,
                gap=gap,
                accel_mps2=accel,
                lane_change=lc,
                blinker=blinker,
                override=override,
                candidates=cands,
                extra=extra,
            )

        def follow_only(action: str, a_target: float) -> tuple[Decision, TgldState]:
            """Follow the lane towards the IDM bound ``a_target``, blinker off, no game."""
            a, rate = self._follow(sv, a_target, dt, p.follow_jerk_mps3)
            a_next = a + rate * dt
            cmd = Command(accel_mps2=a, blinker=BLINKER_OFF, accel_rate_mps3=rate)
            rec = record(action, "", a_next, False, BLINKER_OFF)
            return Decision({sv.vid: cmd}, rec), TgldState(state.blinker_on_t_s, state.abort_t_s, a_next)

        # Merged: follow the lane.
        if sv.lane != RAMP_LANE and sv.plan is None:
            return follow_only("follow", lane_accel_mps2(world, sv, p.safety))

        # Changing lanes: carry on, or abort and return when the gap closes (safety layer).
        if sv.plan is not None:
            a, rate = self._follow(sv, lane_accel_mps2(world, sv, p.safety), dt, p.follow_jerk_mps3)
            reason = abort_check(world, sv, p.safety)
            if reason:
                cmd = Command(accel_mps2=a, abort_lane_change=True, blinker=BLINKER_LEFT, accel_rate_mps3=rate)
                rec = record("abort", "", a + rate * dt, False, BLINKER_LEFT, override=f"abort: {reason}")
                return Decision({sv.vid: cmd}, rec), TgldState(state.blinker_on_t_s, t, a + rate * dt)
            action = "returning" if sv.plan.aborted else "changing"
            rec = record(action, gap_beside(world, sv).label, a + rate * dt, False, BLINKER_LEFT)
            cmd = Command(accel_mps2=a, blinker=BLINKER_LEFT, accel_rate_mps3=rate)
            return Decision({sv.vid: cmd}, rec), TgldState(state.blinker_on_t_s, state.abort_t_s, a + rate * dt)

        # On the ramp: the lane-change intention forms once the acceleration lane is within reach
        # of the planning horizon; the blinker comes on then and stays on until the merge.
        blinker_t = state.blinker_on_t_s
        reach_x_m = sv.front_x_m + sv.speed_mps * p.horizon_s if ctx.intention_x_m is None else sv.front_x_m
        if blinker_t is None and reach_x_m >= (road.merge_start_m if ctx.intention_x_m is None else ctx.intention_x_m):
            blinker_t = t
        blinker = BLINKER_LEFT if blinker_t is not None else BLINKER_OFF
        if blinker_t is None and not p.game_before_intention:
            # No lane-change decision before the intention: the SV follows the ramp lane.
            return follow_only("approach", self._ramp_bound_mps2(world, sv))

        gaps = [Gap(*g) for g in mainline_gaps(world, sv, ctx.perception_range_m)]
        beside_label = gap_beside(world, sv).label
        road_ok = road.can_change_lane(sv.x_m, RAMP_LANE, MAIN_RIGHT_LANE)
        change_ok = np.array([road_ok and g.label == beside_label for g in gaps], dtype=bool)
        hv = _hv_in_range(world, sv, ctx.perception_range_m)
        hv_leader = next((g.lead for g in gaps if g.lag is hv), None) if hv is not None else None
        ev = self._evaluate(ctx, sv, gaps, change_ok, hv, hv_leader, blinker_t is not None)
        value = ev.value
        gi, ai = divmod(int(value.argmax()), value.shape[1])
        override = ""
        lane_change = False
        if self._change[ai]:
            margin = float(ev.lag_margin_m[gi, ai])
            use_margin = p.predicted_lag_check and ev.kinds[gi] == KIND_HV and np.isfinite(margin)
            ok, why, _ = lane_change_check(
                world,
                sv,
                ctx.lane_change_duration_s,
                p.safety,
                lag_margin=margin if use_margin else None,
                lead_min_accel_mps2=-p.urgent_decel_mps2 if p.lead_urgency_check else None,
            )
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
        # Execution: follow the chosen plan over the next decision interval (receding horizon),
        # within the rate bound, and never above the safety layer's IDM bound.
        i_acc = ai % self._n_acc
        a_plan = plan_accel_at_mps2(ev.sv_plan, i_acc, sv.accel_mps2, dt)
        a_lane = self._ramp_bound_mps2(world, sv)
        if a_lane < a_plan - 1e-9:
            a, rate = self._follow(sv, a_lane, dt, p.follow_jerk_mps3)
            if not override:
                override = "IDM bound: ramp lane / stop before the ramp end"
        else:
            a, rate = self._follow(sv, a_plan, dt, p.exec_jerk_mps3)
            if a + rate * dt > a_lane + 1e-9 and a_lane < -p.urgent_decel_mps2:
                # The plan's ramp would end above an urgent bound: the bound applies at once.
                a, rate = a_lane, 0.0
        a_next = a + rate * dt

        commands = {
            sv.vid: Command(
                accel_mps2=a,
                lane_change_to=MAIN_RIGHT_LANE if lane_change else None,
                blinker=blinker,
                lane_change_duration_s=ctx.lane_change_duration_s if lane_change else None,
                accel_rate_mps3=rate,
            )
        }
        extra: list[tuple[str, float]] = [
            ("p_j_coalition", ev.p_j_coalition),
            ("p_j_response", ev.p_j_response),
            ("k_trust", p.weights.sv.k_trust),
            ("n_gaps", float(len(gaps))),
            ("game_kind", float(ev.kinds[gi])),
            ("plan_accel_mps2", a_plan),
        ]
        kind = int(ev.kinds[gi])
        partner = gaps[gi].lag
        if kind == KIND_HV:
            extra.extend(zip(self._p_fv_labels, ev.probs[gi, ai].tolist(), strict=True))
        elif kind == KIND_AV and partner is not None:
            info = ev.coop[gi]
            agreed = bool(ev.agreed[gi, ai])
            r_idx = int(ev.resp_idx[gi, ai])
            u_s, u_p = float(ev.u_sv[gi, ai, r_idx]), float(ev.u_av[gi, ai, r_idx])
            chk = check_agreement((u_s, u_p), (info.disagreement_u_sv, info.disagreement_u_av), u_s + u_p)
            agreed = agreed and chk.accepted
            extra.extend(
                [
                    ("agreement", float(agreed)),
                    ("agreed_partner_accel_mps2", float(self._resp[r_idx])),
                    ("disagreement_u_sv", info.disagreement_u_sv),
                    ("disagreement_u_av", info.disagreement_u_av),
                    ("unconstrained_refused", float(info.unconstrained_refused)),
                ]
            )
            extra.extend((label, float(i == r_idx)) for i, label in enumerate(self._p_fv_labels))
            if agreed and blinker_t is not None:
                # The binding agreement: the partner AV really executes its part, never faster
                # than its own IDM allows (the safety layer applies to it too).
                a_partner = min(float(self._resp[r_idx]), idm_for(world.vehicles, partner, world.params.av_idm, road))
                commands[partner.vid] = Command(accel_mps2=a_partner)
        cands = self._candidates(gaps, ev)
        rec = record(self._labels[ai], gaps[gi].label, a_next, lane_change, blinker, override, cands, tuple(extra))
        return Decision(commands, rec), TgldState(blinker_t, state.abort_t_s, a_next)

    def _candidates(self, gaps: list[Gap], ev: SubGameEvaluation) -> tuple[Candidate, ...]:
        """One candidate row per (gap, action) with its payoff components."""
        n_g, n_a = ev.value.shape
        ri = ev.resp_idx
        # The table of _CANDIDATE_QUANTITIES, one column each (per-action quantities broadcast
        # over the gaps by the assignment).
        table = np.empty((n_g, n_a, len(_CANDIDATE_QUANTITIES)))
        table[..., 0] = ev.value
        table[..., 1] = ev.feasible
        table[..., 2] = ev.e_u_sv
        table[..., 3] = ev.us_sv[np.arange(n_g)[:, None], self._a_idx, ri]
        table[..., 4] = ev.ue_sv
        table[..., 5] = ev.uc_sv
        table[..., 6] = ev.u_trust1
        table[..., 7] = ev.u_trust2
        table[..., 8] = ev.e_u_fv
        table[..., 9] = self._resp[ri]
        table[..., 10] = ev.plan_max_jerk_mps3
        names = _CANDIDATE_QUANTITIES
        labels = self._labels
        new = tuple.__new__  # Candidate(...) without the keyword handling of its __new__
        out: list[Candidate] = []
        append = out.append
        # An infeasible candidate keeps only its value (-inf) and feasibility: its payoff parts
        # were never in the running, and leaving them out halves the size of decisions.csv.
        for gap, rows in zip(gaps, table.tolist(), strict=True):
            g_label = gap.label
            for label, row in zip(labels, rows, strict=True):
                append(new(Candidate, (label, g_label, tuple(zip(names, row, strict=True)) if row[1] else _INFEASIBLE)))
        return tuple(out)


def _hv_in_range(world: World, sv: Vehicle, range_m: float) -> Vehicle | None:
    """The HV when it is in lane 1 within the SV's perception range (the last such vehicle)."""
    hv: Vehicle | None = None
    for v in world.vehicles:
        if v.role == ROLE_HV and v.lane == MAIN_RIGHT_LANE and abs(v.x_m - sv.x_m) <= range_m:
            hv = v
    return hv


TGLD_VARIANTS: dict[str, tuple[TrustSource, bool]] = {
    "tgld": ("estimate", True),
    "baseline": ("none", False),
    "static_trust": ("static", True),
    "tgld_no_reward": ("estimate", False),
}
"""The arms of the game: name -> (p_j source, trust reward on)."""


def make_tgld_arm(name: str, params: TgldParams | None = None) -> TgldController:
    """The TGLD arm registered under ``name`` (``TGLD_VARIANTS``)."""
    source, reward = TGLD_VARIANTS[name]
    base = params or TgldParams()
    return TgldController(replace(base, trust_source=source, trust_reward=reward, name=name))


def make_tgld_controller(trust_aware: bool = True, params: TgldParams | None = None) -> TgldController:
    """The TGLD controller ("tgld"), or with ``trust_aware=False`` the no-trust baseline ("baseline")."""
    return make_tgld_arm("tgld" if trust_aware else "baseline", params)


__all__ = [
    "TGLD_VARIANTS",
    "CoopInfo",
    "Gap",
    "SubGameEvaluation",
    "TgldController",
    "TgldParams",
    "TgldState",
    "TrustSource",
    "make_tgld_arm",
    "make_tgld_controller",
]
