"""One trial as a pure state machine: the code path the live server and ``tgld simulate`` share.

``advance(ep, cfg, hv_command, rng)`` is one tick: it updates the trust
estimate at the trust rate, lets the SV controller decide at the decision
rate, steps the physics with the HV's command (keyboard or synthetic
driver) and the held controller commands, and reports the trial events.
The caller owns the loop, the clock, the I/O and the HV's input.

Holding commands between decisions: the last longitudinal command of each
controlled vehicle is held until the next decision (zero-order hold, as a
10 Hz controller on a 60 Hz plant), or ramped along its slope when it has one
(``Command.accel_rate_mps3``, a planned profile); one-shot requests (start or abort a
lane change) are applied on the tick of the decision only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np

from tgld.controllers import (
    NO_TRUST_EVIDENCE,
    Controller,
    DecisionContext,
    DecisionRecord,
    TrustEvidence,
    make_controller,
)
from tgld.road import MAIN_RIGHT_LANE
from tgld.scenario import Scenario, initial_world
from tgld.sim import World, step
from tgld.vehicle import BLINKER_LEFT, ROLE_HV, ROLE_SV, Command

if TYPE_CHECKING:  # annotations only: the TGLD model record
    from tgld.controllers.tgld import TgldParams

EVENT_KINDS = ("start", "blinker_on", "lane_change_start", "lane_change_abort", "merge_done", "collision", "end")
END_MERGED = "merged"
END_TIMEOUT = "timeout"
END_COLLISION = "collision"


class TrustModel(Protocol):
    """Online estimate of the HV's trust p_j (paper Sec. II-D)."""

    @property
    def name(self) -> str:
        """The estimator's name (read-only, so frozen dataclasses implement it)."""

    def init_state(self) -> Any:
        """State at the start of a trial."""

    def initial_trust(self) -> float:
        """p_j before the first update."""

    def update(self, state: Any, world: World, rng: np.random.Generator) -> tuple[float, Any]:
        """New (p_j, state) after observing ``world``."""

    def raw_trust(self, state: Any) -> float:
        """The raw evidence (before calibration) behind the last p_j: since trust round 6 e = (m + lambda u) /
        (1 + lambda), m in rounds 4-5."""

    def evidence_parts(self, state: Any) -> TrustEvidence:
        """The parts of the raw value (``TrustEvidence``); ``NO_TRUST_EVIDENCE`` for a model without them."""


@dataclass(frozen=True, slots=True)
class ConstantTrust:
    """p_j held at a constant: the paper's initial value 0.5 when no estimator runs."""

    value: float = 0.5
    """The constant trust [-]."""
    name: str = "constant"

    def init_state(self) -> None:
        """No state."""
        return None

    def initial_trust(self) -> float:
        """The constant."""
        return self.value

    def update(self, state: None, world: World, rng: np.random.Generator) -> tuple[float, None]:
        """The constant, whatever the world."""
        return self.value, None

    def raw_trust(self, state: None) -> float:
        """The constant (nothing is calibrated)."""
        return self.value

    def evidence_parts(self, state: None) -> TrustEvidence:
        """``NO_TRUST_EVIDENCE``: a constant has no evidence."""
        return NO_TRUST_EVIDENCE


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happened in a trial."""

    t_s: float
    """Sim time [s]."""
    kind: str
    """One of ``EVENT_KINDS``."""
    vid: str = ""
    """Vehicle concerned."""
    detail: str = ""
    """Free text (end reason, collision partner, ...)."""


@dataclass(frozen=True, slots=True)
class EpisodeConfig:
    """What stays fixed during a trial."""

    scenario: Scenario
    """The scenario."""
    controller: Controller
    """The SV controller."""
    trust_model: TrustModel = field(default_factory=ConstantTrust)
    """The online trust estimator (constant 0.5 when none)."""
    hv_gamma: float = 0.5
    """The HV's driving style as known to the controller [-]."""

    @classmethod
    def from_scenario(
        cls,
        scenario: Scenario,
        controller: str | None = None,
        hv_gamma: float = 0.5,
        trust_model: TrustModel | None = None,
        tgld_params: TgldParams | None = None,
    ) -> EpisodeConfig:
        """A config for ``scenario`` with the named controller (the scenario's own by default).

        ``tgld_params``: the TGLD arms' model (``make_controller``; the shipped defaults when None)."""
        ctrl = make_controller(controller or scenario.controller, tgld_params)
        return cls(scenario, ctrl, trust_model or ConstantTrust(), hv_gamma)

    @property
    def dt_s(self) -> float:
        """Physics step [s]."""
        return self.scenario.rates.dt_s


class EpisodeState(NamedTuple):
    """A trial in progress (a named tuple: one is built every tick, and tuples build fastest)."""

    world: World
    """Current snapshot."""
    sv_vid: str
    """Id of the SV."""
    hv_vid: str
    """Id of the HV."""
    ctrl_state: Any
    """Controller memory."""
    trust_state: Any
    """Trust estimator memory."""
    p_j: float
    """Current trust estimate, calibrated when the trust model has a calibration [-]."""
    p_j_raw: float
    """The raw evidence (before calibration) behind ``p_j`` [-] (equal to it without a calibration)."""
    trust_evidence: TrustEvidence = NO_TRUST_EVIDENCE
    """The parts of ``p_j_raw`` (``TrustModel.evidence_parts``), taken with it."""
    held: tuple[tuple[str, Command], ...] = ()
    """Commands held from the last decision, by vehicle id."""
    blinker_on_t_s: float | None = None
    """First time the SV's blinker came on [s]."""
    lane_change_t_s: float | None = None
    """Start of the SV's (last) lane change [s]."""
    merge_t_s: float | None = None
    """When the SV's merge completed [s]."""
    ended: bool = False
    """True once the trial is over."""
    end_reason: str = ""
    """``merged``, ``timeout`` or ``collision``."""
    last_decision: DecisionRecord | None = None
    """The most recent decision record."""


@dataclass(frozen=True, slots=True)
class TickOutput:
    """What one tick produced besides the new state."""

    events: tuple[Event, ...] = ()
    """Events of this tick."""
    decision: DecisionRecord | None = None
    """The decision taken this tick, if any."""


_NO_OUTPUT = TickOutput()


def start_episode(
    cfg: EpisodeConfig, rng: np.random.Generator | None = None, world: World | None = None
) -> EpisodeState:
    """A new trial: the scenario's start (jittered when ``rng`` is given), or ``world``."""
    w = world if world is not None else initial_world(cfg.scenario, rng)
    sv = next(v for v in w.vehicles if v.role == ROLE_SV)
    hv = next(v for v in w.vehicles if v.role == ROLE_HV)
    trust_state = cfg.trust_model.init_state()
    return EpisodeState(
        world=w,
        sv_vid=sv.vid,
        hv_vid=hv.vid,
        ctrl_state=cfg.controller.init_state(),
        trust_state=trust_state,
        p_j=cfg.trust_model.initial_trust(),
        p_j_raw=cfg.trust_model.initial_trust(),
        trust_evidence=cfg.trust_model.evidence_parts(trust_state),
    )


def start_events(ep: EpisodeState) -> tuple[Event, ...]:
    """The events that open a trial."""
    return (Event(ep.world.t_s, "start"),)


def advance(
    ep: EpisodeState, cfg: EpisodeConfig, hv_command: Command, rng: np.random.Generator
) -> tuple[EpisodeState, TickOutput]:
    """One tick of the trial. An ended trial is returned unchanged."""
    if ep.ended:
        return ep, TickOutput()
    rates = cfg.scenario.rates
    world = ep.world
    tick = world.tick

    p_j, p_j_raw, trust_evidence, trust_state = ep.p_j, ep.p_j_raw, ep.trust_evidence, ep.trust_state
    if tick % rates.ticks_per_trust_update == 0:
        p_j, trust_state = cfg.trust_model.update(trust_state, world, rng)
        p_j_raw = cfg.trust_model.raw_trust(trust_state)
        trust_evidence = cfg.trust_model.evidence_parts(trust_state)

    held = ep.held
    ctrl_state = ep.ctrl_state
    decision_rec = None
    if tick % rates.ticks_per_decision == 0:
        ctx = DecisionContext(
            world=world,
            sv_vid=ep.sv_vid,
            hv_trust=p_j,
            hv_trust_raw=p_j_raw,
            hv_trust_evidence=trust_evidence,
            hv_gamma=cfg.hv_gamma,
            perception_range_m=cfg.scenario.perception_range_m,
            lane_change_duration_s=cfg.scenario.sv_lane_change_duration_s,
            decision_dt_s=1.0 / rates.decision_hz,
            intention_x_m=cfg.scenario.intention_x_m,
        )
        decision, ctrl_state = cfg.controller.decide(ctx, ctrl_state, rng)
        decision_rec = decision.record
        commands = dict(decision.commands)
        held = tuple(
            (vid, c._replace(lane_change_to=None, abort_lane_change=False)) for vid, c in decision.commands.items()
        )
    else:
        commands = dict(held)
    # A command that follows a planned profile ramps along its slope: the target at the end of
    # the k-th tick after the decision is accel + rate (k + 1) dt, so it reaches the plan's value
    # at the next decision (a first-order hold of the plan; a constant command is a zero-order hold).
    ramp_s = (tick % rates.ticks_per_decision + 1) * cfg.dt_s
    for vid, c in commands.items():
        if c.accel_rate_mps3 != 0.0 and c.accel_mps2 is not None:
            commands[vid] = c._replace(accel_mps2=c.accel_mps2 + c.accel_rate_mps3 * ramp_s)
    commands[ep.hv_vid] = hv_command

    new_world = step(world, commands, cfg.dt_s)
    events, bl_t, lc_t, merge_t = _events(ep, world, new_world)
    ended, reason = False, ""
    t = new_world.t_s
    if len(new_world.collisions) > len(world.collisions):
        ended, reason = True, END_COLLISION
    elif merge_t is not None and t >= merge_t + cfg.scenario.settle_after_merge_s - 1e-9:
        ended, reason = True, END_MERGED
    elif t >= cfg.scenario.timeout_s - 1e-9:
        ended, reason = True, END_TIMEOUT
    if ended:
        events.append(Event(t, "end", "", reason))
    new_ep = EpisodeState(
        world=new_world,
        sv_vid=ep.sv_vid,
        hv_vid=ep.hv_vid,
        ctrl_state=ctrl_state,
        trust_state=trust_state,
        p_j=p_j,
        p_j_raw=p_j_raw,
        trust_evidence=trust_evidence,
        held=held,
        blinker_on_t_s=bl_t,
        lane_change_t_s=lc_t,
        merge_t_s=merge_t,
        ended=ended,
        end_reason=reason,
        last_decision=decision_rec or ep.last_decision,
    )
    if not events and decision_rec is None:
        return new_ep, _NO_OUTPUT
    return new_ep, TickOutput(tuple(events), decision_rec)


def _events(ep: EpisodeState, old: World, new: World) -> tuple[list[Event], float | None, float | None, float | None]:
    t = new.t_s
    events: list[Event] = []
    bl_t, lc_t, merge_t = ep.blinker_on_t_s, ep.lane_change_t_s, ep.merge_t_s
    for before, after in zip(old.vehicles, new.vehicles, strict=True):
        if before.plan is None and after.plan is not None:
            lc_t = t if after.role == ROLE_SV else lc_t
            events.append(Event(t, "lane_change_start", after.vid, f"{after.plan.from_lane}->{after.plan.to_lane}"))
        elif after.plan is not None and after.plan.aborted and (before.plan is None or not before.plan.aborted):
            events.append(Event(t, "lane_change_abort", after.vid, f"back to {after.plan.to_lane}"))
        if after.role != ROLE_SV:
            continue
        if before.blinker != BLINKER_LEFT and after.blinker == BLINKER_LEFT:
            if bl_t is None:
                bl_t = t
            events.append(Event(t, "blinker_on", after.vid, "left"))
        if merge_t is None and after.plan is None and after.lane == MAIN_RIGHT_LANE:
            merge_t = t
            events.append(Event(t, "merge_done", after.vid, f"x_m={after.x_m:.2f}"))
    for ct, a, b in new.collisions[len(old.collisions) :]:
        events.append(Event(ct, "collision", a, b))
    return events, bl_t, lc_t, merge_t


SAMPLE_COLUMNS = (
    "tick",
    "t_s",
    "vid",
    "role",
    "x_m",
    "y_m",
    "speed_mps",
    "accel_mps2",
    "jerk_mps3",
    "heading_rad",
    "lane",
    "target_lane",
    "blinker",
)


def sample_rows(world: World) -> list[dict[str, Any]]:
    """One row per vehicle of ``world``: the stored sample."""
    return [
        {
            "tick": world.tick,
            "t_s": world.t_s,
            "vid": v.vid,
            "role": v.role,
            "x_m": v.x_m,
            "y_m": v.y_m,
            "speed_mps": v.speed_mps,
            "accel_mps2": v.accel_mps2,
            "jerk_mps3": v.jerk_mps3,
            "heading_rad": v.heading_rad,
            "lane": v.lane,
            "target_lane": v.target_lane,
            "blinker": v.blinker,
        }
        for v in world.vehicles
    ]
