"""A constructed decision state shared by the controller's trust tests: the HV closing in behind the SV.

Used by ``test_trust_gap.py`` (rounds 2-4 of the HV's answer) and ``test_controller_round6.py``
(round 6's options): the SV in the acceleration lane at 12 m/s, HV1 22 m behind it at 14 m/s, AV2
well ahead, AV3 behind the HV.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tgld.controllers import DecisionContext
from tgld.controllers.gap_acceptance import mainline_gaps
from tgld.controllers.tgld import Gap, SubGameEvaluation, TgldController, _hv_in_range
from tgld.scenario import Scenario, initial_world
from tgld.sim import World, with_vehicle


def decision_context(world: World, scenario: Scenario, trust: float) -> DecisionContext:
    """The context of one decision with p_j = ``trust`` and a defensive HV (gamma 0.3)."""
    return DecisionContext(
        world=world,
        sv_vid="SV",
        hv_trust=trust,
        hv_gamma=0.3,
        perception_range_m=scenario.perception_range_m,
        lane_change_duration_s=scenario.sv_lane_change_duration_s,
        decision_dt_s=0.1,
    )


def moved(world: World, vid: str, **kw: Any) -> World:
    """``world`` with vehicle ``vid``'s fields replaced."""
    return with_vehicle(world, world.vehicle(vid)._replace(**kw))


def hv_closing_in(scenario: Scenario, av3_x_m: float = 100.0) -> World:
    """SV at x = 160 m, 12 m/s; HV1 at 138 m, 14 m/s (a 17.2 m bumper gap); AV2 at 200 m; AV3 at ``av3_x_m``."""
    w = initial_world(scenario)
    w = moved(w, "SV", x_m=160.0, speed_mps=12.0)
    w = moved(w, "HV1", x_m=138.0, speed_mps=14.0)
    w = moved(w, "AV2", x_m=200.0)
    return moved(w, "AV3", x_m=av3_x_m)


def evaluate(
    ctrl: TgldController, world: World, scenario: Scenario, trust: float, signalled: bool = False
) -> SubGameEvaluation:
    """Steps 1-7 of one decision (``TgldController._evaluate``), a lane change allowed into the HV's gap only."""
    sv = world.vehicle("SV")
    gaps = [Gap(*g) for g in mainline_gaps(world, sv, scenario.perception_range_m)]
    hv = _hv_in_range(world, sv, scenario.perception_range_m)
    leader = next((g.lead for g in gaps if g.lag is hv), None)
    change_ok = np.array([g.lag is hv for g in gaps], dtype=bool)
    return ctrl._evaluate(decision_context(world, scenario, trust), sv, gaps, change_ok, hv, leader, signalled)
