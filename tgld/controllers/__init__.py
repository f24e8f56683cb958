"""SV controllers: the interface, the decision record, and the registry.

A controller is pure: ``decide(ctx, state, rng) -> (Decision, state)``. It
runs at the decision rate (``Rates.decision_hz``); between decisions the
episode holds its last longitudinal commands. A decision may command the
SV and, through a binding cooperative agreement, a partner AV.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np

from tgld.sim import World
from tgld.vehicle import Command

if TYPE_CHECKING:  # tgld.controllers.tgld imports this module
    from tgld.controllers.tgld import TgldParams


class TrustEvidence(NamedTuple):
    """The parts of the trust estimator's evidence e = (m + lambda u) / (1 + lambda) (``tgld.trust.estimator``).

    Recorded beside the raw p_j so that a study's own questionnaire data can choose lambda afterwards
    (``tgld calibrate-trust --steadiness-weight``). NaN parts (``NO_TRUST_EVIDENCE``) for a trust model that
    has none (a constant p_j)."""

    evidence_mean: float
    """m, the mean of eq. (15)'s p_hat over the interaction updates so far [-]; 0.5 before any."""
    steadiness: float
    """u = W0 / (W0 + W), the steadiness of W's posterior at the last interaction update [-]; 0.5 before any."""
    n_updates: int
    """Interaction updates behind m (the weight of the evidence against the prior's n0)."""

    @property
    def recorded(self) -> bool:
        """Whether the trust model gave the parts (False for ``NO_TRUST_EVIDENCE``)."""
        return math.isfinite(self.evidence_mean) and math.isfinite(self.steadiness)


NO_TRUST_EVIDENCE = TrustEvidence(math.nan, math.nan, 0)
"""The evidence parts of a trust model that has none."""
TRUST_EVIDENCE_QUANTITIES = ("trust_evidence_mean", "trust_steadiness", "trust_updates")
"""Decision-level quantities of ``TrustEvidence``'s fields, in order, after ``p_j_raw`` (``decision_record``)."""


@dataclass(frozen=True, slots=True)
class DecisionContext:
    """Everything a controller may look at when it decides."""

    world: World
    """The current snapshot."""
    sv_vid: str
    """Id of the SV."""
    hv_trust: float
    """Current trust estimate p_j of the HV towards the AVs [-] (paper eq. 15, calibrated when a
    calibration is loaded: ``tgld.trust.calibration``)."""
    hv_gamma: float
    """Driving style factor gamma of the HV [-] (paper eq. 4)."""
    perception_range_m: float
    """SV perception range [m]."""
    lane_change_duration_s: float
    """Duration of the SV's lane change [s]."""
    decision_dt_s: float
    """Time until the next decision [s]."""
    intention_x_m: float | None = None
    """SV front position at which the lane-change intention forms [m] (scenario ``sv.intention_x_m``)."""
    hv_trust_raw: float | None = None
    """The raw evidence (before calibration) [-]; None when it equals ``hv_trust``."""
    hv_trust_evidence: TrustEvidence = NO_TRUST_EVIDENCE
    """The parts of the raw value (``TrustEvidence``); NaN parts when the trust model has none."""

    @property
    def raw_trust(self) -> float:
        """The raw evidence before calibration (``hv_trust`` when no separate raw value was given) [-]."""
        return self.hv_trust if self.hv_trust_raw is None else self.hv_trust_raw


class Candidate(NamedTuple):
    """One evaluated option of a decision, with its named quantities (payoff parts, gaps, probabilities)."""

    action: str
    """Action label, e.g. ``"a=-1.0,c=keep"``."""
    gap: str
    """Gap label, e.g. ``"AV2|HV1"`` (leader|follower); ``""`` when not gap specific."""
    values: tuple[tuple[str, float], ...]
    """(quantity, value) pairs, SI units in the quantity name."""


@dataclass(frozen=True, slots=True, kw_only=True)
class DecisionRecord:
    """What one decision saw, weighed and chose; the server stores the same record."""

    t_s: float
    """Sim time of the decision [s]."""
    tick: int
    """Sim tick of the decision."""
    controller: str
    """Controller name."""
    p_j: float
    """Trust estimate used [-]."""
    gamma: float
    """HV driving style used [-]."""
    chosen_action: str
    """Label of the action executed."""
    chosen_gap: str
    """Gap the SV is aiming for."""
    accel_mps2: float
    """SV acceleration commanded [m/s^2]."""
    lane_change: bool
    """True when this decision starts the lane change."""
    blinker: int
    """SV blinker after the decision."""
    override: str = ""
    """Why the safety layer overrode the game's choice; empty when it did not."""
    candidates: tuple[Candidate, ...] = ()
    """Every evaluated option."""
    extra: tuple[tuple[str, float], ...] = ()
    """Decision-level quantities (e.g. the predicted FV response distribution)."""

    def to_rows(self) -> list[dict[str, Any]]:
        """Long format: one row per (candidate, quantity); decision-level quantities have an empty candidate."""
        base = {
            "t_s": self.t_s,
            "tick": self.tick,
            "controller": self.controller,
            "p_j": self.p_j,
            "gamma": self.gamma,
            "chosen_action": self.chosen_action,
            "chosen_gap": self.chosen_gap,
            "accel_mps2": self.accel_mps2,
            "lane_change": int(self.lane_change),
            "blinker": self.blinker,
            "override": self.override,
        }
        rows = [
            {**base, "candidate_action": "", "candidate_gap": "", "quantity": q, "value": val} for q, val in self.extra
        ]
        for c in self.candidates:
            rows.extend(
                {**base, "candidate_action": c.action, "candidate_gap": c.gap, "quantity": q, "value": val}
                for q, val in c.values
            )
        if not rows:
            rows.append({**base, "candidate_action": "", "candidate_gap": "", "quantity": "", "value": float("nan")})
        return rows


DECISION_COLUMNS = (
    "t_s",
    "tick",
    "controller",
    "p_j",
    "gamma",
    "chosen_action",
    "chosen_gap",
    "accel_mps2",
    "lane_change",
    "blinker",
    "override",
    "candidate_action",
    "candidate_gap",
    "quantity",
    "value",
)


@dataclass(frozen=True, slots=True)
class Decision:
    """A controller's output: commands by vehicle id, and the record."""

    commands: dict[str, Command] = field(default_factory=dict)
    """Commands for the SV and, under a cooperative agreement, partner AVs."""
    record: DecisionRecord | None = None
    """The decision record."""


def decision_record(
    ctx: DecisionContext,
    controller: str,
    *,
    action: str,
    gap: str,
    accel_mps2: float,
    lane_change: bool,
    blinker: int,
    override: str = "",
    candidates: Iterable[Candidate] = (),
    extra: Iterable[tuple[str, float]] = (),
) -> DecisionRecord:
    """The record of a decision taken in ``ctx``: time, tick, p_j and gamma from the context.

    The raw evidence (before calibration) leads the decision-level quantities (``p_j_raw``) so that the live trial's
    ``final_p_j_raw`` can be read back from the stored decisions whatever the controller; the parts of
    that raw value (``TRUST_EVIDENCE_QUANTITIES``) follow it when the trust model gives them, so a
    constant trust model's records are as before.
    """
    world = ctx.world
    ev = ctx.hv_trust_evidence
    parts = (
        tuple(zip(TRUST_EVIDENCE_QUANTITIES, (ev.evidence_mean, ev.steadiness, float(ev.n_updates)), strict=True))
        if ev.recorded
        else ()
    )
    return DecisionRecord(
        t_s=world.t_s,
        tick=world.tick,
        controller=controller,
        p_j=ctx.hv_trust,
        gamma=ctx.hv_gamma,
        chosen_action=action,
        chosen_gap=gap,
        accel_mps2=accel_mps2,
        lane_change=lane_change,
        blinker=blinker,
        override=override,
        candidates=tuple(candidates),
        extra=(("p_j_raw", ctx.raw_trust), *parts, *extra),
    )


class Controller(Protocol):
    """An SV controller."""

    name: str

    def init_state(self) -> Any:
        """The controller's state at the start of a trial."""

    def decide(self, ctx: DecisionContext, state: Any, rng: np.random.Generator) -> tuple[Decision, Any]:
        """Decide at this instant; return the decision and the new state."""


CONTROLLER_NAMES = ("tgld", "baseline", "static_trust", "tgld_no_reward", "gap_acceptance")
"""Names ``make_controller`` accepts: the TGLD arms (``tgld.controllers.tgld.TGLD_VARIANTS``:
trust-aware TGLD, the no-trust baseline, p_j frozen at 0.5, p_j without the trust reward) and the
rule-based gap-acceptance SV."""


def make_controller(name: str, tgld_params: TgldParams | None = None) -> Controller:
    """The controller registered under ``name`` (one of ``CONTROLLER_NAMES``).

    ``tgld_params``: the model of the TGLD arms (their arm fields are still the arm's; the shipped
    defaults when None). The rule-based ``gap_acceptance`` has no TGLD model and ignores it.
    """
    from tgld.errors import ParameterError

    if name == "gap_acceptance":
        from tgld.controllers.gap_acceptance import GapAcceptanceController

        return GapAcceptanceController()
    if name in CONTROLLER_NAMES:
        from tgld.controllers.tgld import make_tgld_arm

        return make_tgld_arm(name, tgld_params)
    raise ParameterError(f"controller: unknown name {name!r}; choose one of {', '.join(CONTROLLER_NAMES)}")
