"""A plain rule-based gap-acceptance controller for the SV (a reference, not the paper's method).

Rules, in order, at each decision:
1. Past the merge, follow the lane with IDM, blinker off.
2. During the lane change, abort when the safety layer says the gap closed.
3. On the ramp: signal left from 30 m before the acceleration lane opens;
   after the blinker has been on for ``signal_lead_s``, start the lane
   change as soon as the gap beside passes the safety layer's critical
   gaps; otherwise steer the speed towards the nearest gap large enough
   (a proportional rule on position and speed), never faster than IDM
   against the ramp end allows, so it stops before the end and waits.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from tgld.controllers import Candidate, Decision, DecisionContext, DecisionRecord, decision_record
from tgld.controllers.safety import (
    SafetyParams,
    abort_check,
    lane_accel_mps2,
    lane_change_check,
    ramp_end_accel_mps2,
)
from tgld.road import MAIN_RIGHT_LANE, RAMP_LANE
from tgld.sim import World
from tgld.vehicle import BLINKER_LEFT, BLINKER_OFF, Command, Vehicle


@dataclass(frozen=True, slots=True)
class GapAcceptanceParams:
    """Parameters of the rule-based controller."""

    safety: SafetyParams = field(default_factory=SafetyParams)
    """Critical gaps and the ramp-end rule."""
    signal_before_merge_m: float = 30.0
    """Blinker on this far before the acceleration lane opens [m]."""
    signal_lead_s: float = 1.0
    """Blinker on at least this long before the lateral move [s]."""
    k_pos_per_s2: float = 0.25
    """Gain on the position error to the target gap [1/s^2]."""
    k_speed_per_s: float = 0.8
    """Gain on the speed error to the target gap [1/s]."""
    accel_bounds_mps2: tuple[float, float] = (-2.0, 1.5)
    """Bounds of the gap-seeking acceleration [m/s^2]."""


@dataclass(frozen=True, slots=True)
class GapAcceptanceState:
    """Memory between decisions."""

    blinker_on_t_s: float | None = None
    """When the blinker came on [s]."""


def mainline_gaps(world: World, sv: Vehicle, range_m: float) -> list[tuple[str, Vehicle | None, Vehicle | None]]:
    """Gaps of lane 1 within ``range_m`` of the SV, front to back: (label, lead, lag)."""
    seen = sorted(
        (v for v in world.vehicles if v.vid != sv.vid and v.lane == MAIN_RIGHT_LANE and abs(v.x_m - sv.x_m) <= range_m),
        key=lambda v: -v.x_m,
    )
    gaps: list[tuple[str, Vehicle | None, Vehicle | None]] = []
    prev: Vehicle | None = None
    for v in seen:
        gaps.append((f"{prev.vid if prev else '-'}|{v.vid}", prev, v))
        prev = v
    gaps.append((f"{prev.vid if prev else '-'}|-", prev, None))
    return gaps


class GapAcceptanceController:
    """Rule-based gap acceptance (named as such: it is the reference, not TGLD)."""

    name = "gap_acceptance"

    def __init__(self, params: GapAcceptanceParams | None = None) -> None:
        self.params = params or GapAcceptanceParams()

    def init_state(self) -> GapAcceptanceState:
        """Fresh memory for a trial."""
        return GapAcceptanceState()

    def decide(
        self, ctx: DecisionContext, state: GapAcceptanceState, rng: np.random.Generator
    ) -> tuple[Decision, GapAcceptanceState]:
        """One decision of the SV."""
        p = self.params
        world = ctx.world
        sv = world.vehicle(ctx.sv_vid)
        road = world.params.road

        def record(
            action: str,
            gap: str,
            accel: float,
            lc: bool,
            blinker: int,
            override: str = "",
            cands: Iterable[Candidate] = (),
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
            )

        if sv.lane == MAIN_RIGHT_LANE and sv.plan is None:
            a = lane_accel_mps2(world, sv, p.safety)
            cmd = Command(accel_mps2=a, blinker=BLINKER_OFF)
            return Decision({sv.vid: cmd}, record("follow", "", a, False, BLINKER_OFF)), state

        if sv.plan is not None:
            a = lane_accel_mps2(world, sv, p.safety)
            reason = abort_check(world, sv, p.safety)
            if reason:
                cmd = Command(accel_mps2=a, abort_lane_change=True, blinker=BLINKER_OFF)
                rec = record("abort", "", a, False, BLINKER_OFF, override=f"abort: {reason}")
                return Decision({sv.vid: cmd}, rec), GapAcceptanceState(None)
            blinker = BLINKER_LEFT if not sv.plan.aborted else BLINKER_OFF
            return Decision(
                {sv.vid: Command(accel_mps2=a, blinker=blinker)}, record("changing", "", a, False, blinker)
            ), state

        # On the ramp.
        blinker_t = state.blinker_on_t_s
        blinker = sv.blinker
        on_x_m = road.merge_start_m - p.signal_before_merge_m if ctx.intention_x_m is None else ctx.intention_x_m
        if sv.lane == RAMP_LANE and (sv.x_m if ctx.intention_x_m is None else sv.front_x_m) >= on_x_m:
            blinker = BLINKER_LEFT
            if blinker_t is None:
                blinker_t = world.t_s
        ok, reason, gap = lane_change_check(world, sv, ctx.lane_change_duration_s, p.safety)
        a_ramp = ramp_end_accel_mps2(world, sv, p.safety)
        a_lane = lane_accel_mps2(world, sv, p.safety)
        signalled = blinker_t is not None and world.t_s - blinker_t >= p.signal_lead_s
        cands = []
        best = None
        for label, lead, lag in mainline_gaps(world, sv, ctx.perception_range_m):
            lead_x = lead.rear_x_m if lead else sv.x_m + ctx.perception_range_m
            lag_x = lag.front_x_m if lag else sv.x_m - ctx.perception_range_m
            size = lead_x - lag_x
            needed = sv.length_m + 2.0 * p.safety.min_gap_m + 2.0 * p.safety.lead_headway_s * sv.speed_mps
            mid = 0.5 * (lead_x + lag_x)
            speeds = [v.speed_mps for v in (lead, lag) if v is not None]
            v_gap = sum(speeds) / len(speeds) if (lead or lag) else sv.speed_mps
            cands.append(
                Candidate(
                    "seek", label, (("gap_size_m", size), ("gap_needed_m", needed), ("gap_mid_rel_m", mid - sv.x_m))
                )
            )
            if size >= needed and (best is None or abs(mid - sv.x_m) < abs(best[1] - sv.x_m)):
                best = (label, mid, float(v_gap))
        lo, hi = p.accel_bounds_mps2
        if best is None:
            a_seek, target = lo, ""
        else:
            target = best[0]
            a_seek = min(max(p.k_pos_per_s2 * (best[1] - sv.x_m) + p.k_speed_per_s * (best[2] - sv.speed_mps), lo), hi)
        cands.append(
            Candidate(
                "accept_check",
                gap.label,
                (("lead_gap_m", gap.lead_gap_m), ("lag_gap_m", gap.lag_gap_m), ("accept", float(ok))),
            )
        )
        if ok and signalled:
            a = min(a_lane, max(a_seek, 0.0))
            cmd = Command(
                accel_mps2=a,
                lane_change_to=MAIN_RIGHT_LANE,
                blinker=BLINKER_LEFT,
                lane_change_duration_s=ctx.lane_change_duration_s,
            )
            return Decision(
                {sv.vid: cmd}, record("merge", gap.label, a, True, BLINKER_LEFT, cands=cands)
            ), GapAcceptanceState(blinker_t)
        a = min(a_seek, a_ramp, a_lane)
        override = "" if a == a_seek else "ramp end: stop before the hard end" if a == a_ramp else "lane leader"
        cmd = Command(accel_mps2=a, blinker=blinker)
        return Decision(
            {sv.vid: cmd},
            record("wait" if sv.x_m >= road.merge_start_m else "approach", target, a, False, blinker, override, cands),
        ), GapAcceptanceState(blinker_t)
