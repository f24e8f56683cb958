"""The headless study: synthetic participants drive trials through the same ``advance`` as the live server.

Design (paper Sec. III-A): half the participants are defensive
(gamma = 0.3) and half aggressive (gamma = 0.7), alternating by index.
Each has a latent trust drawn uniformly from [0.05, 0.95] for the
participant and jittered by N(0, 0.05) per trial, so that trust varies
within and between drivers; a trial is "high trust" when its latent trust
is at least 0.5 (the protocol's questionnaire threshold plays this role in
the live study). Every controller drives the same trials: trial seeds
depend on (study seed, participant, trial) only, so the comparison of
controllers is paired, as in the paper's Wilcoxon ablation.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from tgld.controllers import NO_TRUST_EVIDENCE, TrustEvidence
from tgld.drivers import GAMMA_AGGRESSIVE, GAMMA_DEFENSIVE, DriverParams, DriverState, driver_step, make_driver
from tgld.episode import EpisodeConfig, Event, TrustModel, advance, sample_rows, start_episode, start_events
from tgld.metrics import Track, TrialMetrics, first_lane_change_t_s, trial_metrics
from tgld.population import Population
from tgld.road import MAIN_RIGHT_LANE
from tgld.scenario import Scenario
from tgld.sim import World, follower_in_lane, leader_in_lane, share_lane

if TYPE_CHECKING:  # annotations only: the TGLD model record
    from tgld.controllers.tgld import TgldParams

TRUST_HIGH_THRESHOLD = 0.5
"""Latent trust at or above which a synthetic trial counts as high trust."""


@dataclass(frozen=True, slots=True)
class SyntheticParticipant:
    """A synthetic participant."""

    index: int
    """Participant number, from 0."""
    code: str
    """Participant code, e.g. ``"S001"``."""
    gamma: float
    """Driving style factor [-]."""
    trust: float
    """Participant-level latent trust [-]."""

    @property
    def style(self) -> str:
        """``"D"`` (defensive) or ``"A"`` (aggressive)."""
        return "A" if self.gamma > 0.5 else "D"


@dataclass(frozen=True, slots=True)
class TrialResult:
    """Everything one trial produced."""

    metrics: TrialMetrics
    """The paper's metrics."""
    samples: list[dict[str, Any]]
    """Sample rows (every ``sample_every``-th tick)."""
    decisions: list[dict[str, Any]]
    """Decision rows (long format)."""
    events: tuple[Event, ...]
    """Trial events."""
    end_reason: str
    """How the trial ended."""
    final_p_j: float
    """Trust estimate at the end of the interaction [-]."""
    ticks: int
    """Ticks simulated."""
    final_p_j_raw: float = float("nan")
    """The raw evidence (before calibration) behind ``final_p_j`` [-]: since trust round 6 e = (m + lambda u) /
    (1 + lambda), m in rounds 4-5."""
    final_trust_evidence: TrustEvidence = NO_TRUST_EVIDENCE
    """The parts of ``final_p_j_raw`` (m, u, n), taken with it; NaN parts for a trust model without them."""


def make_participants(n: int, seed: int) -> list[SyntheticParticipant]:
    """``n`` synthetic participants, defensive and aggressive alternating."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7_919]))
    out = []
    for i in range(n):
        gamma = GAMMA_DEFENSIVE if i % 2 == 0 else GAMMA_AGGRESSIVE
        out.append(SyntheticParticipant(i, f"S{i + 1:03d}", gamma, float(rng.uniform(0.05, 0.95))))
    return out


def trial_seed(seed: int, participant: int, trial: int) -> np.random.SeedSequence:
    """Seed of one trial; it does not depend on the controller, so controllers are paired."""
    return np.random.SeedSequence([seed, participant, trial])


def child_seed(seq: np.random.SeedSequence, i: int) -> np.random.SeedSequence:
    """The ``i``-th child stream of ``seq``, without ``spawn``'s side effect on ``seq``."""
    return np.random.SeedSequence(entropy=seq.entropy, spawn_key=(*seq.spawn_key, i))


def trial_trust(p: SyntheticParticipant, seq: np.random.SeedSequence) -> float:
    """Latent trust of one trial: the participant's, jittered by N(0, 0.05), clipped to [0, 1]."""
    rng = np.random.default_rng(child_seed(seq, 0))
    return float(np.clip(p.trust + 0.05 * rng.standard_normal(), 0.0, 1.0))


def run_trial(
    scenario: Scenario,
    controller: str,
    driver: DriverParams,
    seq: np.random.SeedSequence,
    *,
    trust_model: TrustModel | None = None,
    hv_gamma: float | None = None,
    sample_every: int = 1,
    randomise: bool = True,
    tgld_params: TgldParams | None = None,
) -> TrialResult:
    """Run one trial with a synthetic HV driver; returns its metrics and records.

    ``tgld_params``: the TGLD arms' model (the shipped defaults when None)."""
    cfg = EpisodeConfig.from_scenario(
        scenario,
        controller,
        hv_gamma=driver.gamma if hv_gamma is None else hv_gamma,
        trust_model=trust_model,
        tgld_params=tgld_params,
    )
    # Separate streams for the start, the driver and the loop (trust estimator and controller),
    # so that two controllers on one trial seed see the same start and the same driver noise
    # however many numbers each controller or estimator draws.
    ep = start_episode(cfg, np.random.default_rng(child_seed(seq, 1)) if randomise else None)
    driver_rng = np.random.default_rng(child_seed(seq, 2))
    rng = np.random.default_rng(child_seed(seq, 3))
    events: list[Event] = list(start_events(ep))
    dstate = DriverState()
    dt = cfg.dt_s
    samples: list[dict[str, Any]] = []
    decisions: list[dict[str, Any]] = []
    ts, sv_rows, hv_rows, shared = [], [], [], []
    i_sv = ep.world.index(ep.sv_vid)
    i_hv = ep.world.index(ep.hv_vid)
    gap_taken = ""
    merge_x = None
    p_j_at_merge = None
    p_j_raw_at_merge = None
    evidence_at_merge: TrustEvidence | None = None

    def record(world: World) -> None:
        ts.append(world.t_s)
        s, h = world.vehicles[i_sv], world.vehicles[i_hv]
        sv_rows.append((s.x_m, s.y_m, s.speed_mps, s.jerk_mps3))
        hv_rows.append((h.x_m, h.y_m, h.speed_mps, h.jerk_mps3))
        shared.append(share_lane(s, h))

    record(ep.world)
    samples.extend(sample_rows(ep.world))
    while not ep.ended:
        cmd, dstate = driver_step(driver, dstate, ep.world, dt, driver_rng)
        ep, out = advance(ep, cfg, cmd, rng)
        record(ep.world)
        if ep.world.tick % sample_every == 0:
            samples.extend(sample_rows(ep.world))
        if out.decision is not None:
            decisions.extend(out.decision.to_rows())
        for e in out.events:
            events.append(e)
            if e.kind == "merge_done":
                sv = ep.world.vehicles[i_sv]
                lead = leader_in_lane(ep.world.vehicles, sv, MAIN_RIGHT_LANE)
                lag = follower_in_lane(ep.world.vehicles, sv, MAIN_RIGHT_LANE)
                gap_taken = f"{lead.vid if lead else '-'}|{lag.vid if lag else '-'}"
                merge_x = sv.x_m
                p_j_at_merge = ep.p_j
                p_j_raw_at_merge = ep.p_j_raw
                evidence_at_merge = ep.trust_evidence
    sv0 = ep.world.vehicles[i_sv]
    hv0 = ep.world.vehicles[i_hv]
    t_arr = np.asarray(ts)
    sv_a = np.asarray(sv_rows)
    hv_a = np.asarray(hv_rows)
    metrics = trial_metrics(
        t_arr,
        Track(sv_a[:, 0], sv_a[:, 1], sv_a[:, 2], sv_a[:, 3], sv0.length_m),
        Track(hv_a[:, 0], hv_a[:, 1], hv_a[:, 2], hv_a[:, 3], hv0.length_m),
        shared_lane=np.asarray(shared, dtype=bool),
        blinker_on_t_s=ep.blinker_on_t_s,
        lane_change_t_s=first_lane_change_t_s(events, ep.sv_vid),
        merge_t_s=ep.merge_t_s,
        merge_x_m=merge_x,
        merge_start_m=scenario.road.merge_start_m,
        gap_taken=gap_taken,
        collision=ep.world.collided,
    )
    return TrialResult(
        metrics,
        samples,
        decisions,
        tuple(events),
        ep.end_reason,
        ep.p_j if p_j_at_merge is None else p_j_at_merge,
        ep.world.tick,
        final_p_j_raw=ep.p_j_raw if p_j_raw_at_merge is None else p_j_raw_at_merge,
        final_trust_evidence=ep.trust_evidence if evidence_at_merge is None else evidence_at_merge,
    )


@dataclass(frozen=True, slots=True)
class StudyTrial:
    """One trial of the headless study, with its design cell."""

    participant: SyntheticParticipant
    """Who drove."""
    controller: str
    """SV controller."""
    trial: int
    """Trial number within the controller's block, from 0."""
    trust: float
    """Latent trust of this trial [-]."""
    result: TrialResult
    """What it produced."""

    @property
    def trust_group(self) -> str:
        """``"H"`` or ``"L"``."""
        return "H" if self.trust >= TRUST_HIGH_THRESHOLD else "L"

    @property
    def group(self) -> str:
        """The paper's group label: D-H, D-L, A-H or A-L."""
        return f"{self.participant.style}-{self.trust_group}"


def study_design(
    n_participants: int, trials_per_condition: int, controllers: tuple[str, ...], seed: int
) -> Iterator[tuple[SyntheticParticipant, str, int, np.random.SeedSequence, float]]:
    """The (participant, controller, trial, seed sequence, trust) cells of the study, in run order."""
    participants = make_participants(n_participants, seed)
    for p in participants:
        for k in range(trials_per_condition):
            seq = trial_seed(seed, p.index, k)
            trust = trial_trust(p, seq)
            for c in controllers:
                yield p, c, k, seq, trust


def run_study_trial(
    scenario: Scenario,
    participant: SyntheticParticipant,
    controller: str,
    trial: int,
    seq: np.random.SeedSequence,
    trust: float,
    *,
    trust_model: TrustModel | None = None,
    sample_every: int = 6,
    population: Population | None = None,
    tgld_params: TgldParams | None = None,
) -> StudyTrial:
    """Run one cell of ``study_design`` (the caller chooses the order and the processes)."""
    driver = make_driver(participant.gamma, trust, population, np.random.default_rng(child_seed(seq, 4)))
    res = run_trial(
        scenario, controller, driver, seq, trust_model=trust_model, sample_every=sample_every, tgld_params=tgld_params
    )
    return StudyTrial(participant, controller, trial, trust, res)
