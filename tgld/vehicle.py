"""Vehicle state, commands, limits and the lateral lane-change path.

Vehicle states are immutable named tuples: a step builds new ones, it never
mutates. Named tuples rather than frozen dataclasses because the simulation
builds several per tick and tuple construction is several times cheaper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from tgld.errors import ParameterError

ROLE_SV = "sv"
"""The automated subject vehicle merging from the ramp (orange in the paper)."""
ROLE_HV = "hv"
"""The human-driven vehicle HV1 (blue)."""
ROLE_AV = "av"
"""Another automated vehicle that can cooperate, AV3 (purple)."""
ROLE_LV = "lv"
"""The leading automated vehicle AV2, which does not interact (green)."""
ROLES = (ROLE_SV, ROLE_HV, ROLE_AV, ROLE_LV)

BLINKER_LEFT = 1
BLINKER_OFF = 0
BLINKER_RIGHT = -1


class LateralPlan(NamedTuple):
    """A quintic lateral path y(t) for a lane change or its abort.

    y(s) = c0 + c1 s + ... + c5 s^5, with s = t - t0_s the time since the
    start [s]. The paper does not give the lateral path; a quintic is the
    minimum-jerk path between two rest states (zero lateral speed and
    acceleration at both ends), the same minimum-jerk choice as the
    longitudinal plans of docs/controller.md.
    """

    t0_s: float
    """Sim time at which the path starts [s]."""
    duration_s: float
    """Duration of the path [s]."""
    coeffs: tuple[float, float, float, float, float, float]
    """Polynomial coefficients c0..c5 in m, m/s, m/s^2, m/s^3, m/s^4, m/s^5."""
    from_lane: int
    """Lane the manoeuvre leaves."""
    to_lane: int
    """Lane the manoeuvre ends in."""
    aborted: bool = False
    """True when this path returns to ``to_lane`` after an aborted change."""


def quintic_plan(
    t0_s: float,
    duration_s: float,
    y0_m: float,
    vy0_mps: float,
    ay0_mps2: float,
    y1_m: float,
    from_lane: int,
    to_lane: int,
    aborted: bool = False,
) -> LateralPlan:
    """Minimum-jerk quintic from (y0, vy0, ay0) to rest at y1 after ``duration_s``.

    The general boundary-value form lets an abort start from a moving state
    without a jump in lateral speed or acceleration.
    """
    if not duration_s > 0.0:
        raise ParameterError(f"duration_s: must be > 0, got {duration_s!r}")
    t = duration_s
    h = y1_m - y0_m
    c3 = (20.0 * h - 12.0 * vy0_mps * t - 3.0 * ay0_mps2 * t * t) / (2.0 * t**3)
    c4 = (-30.0 * h + 16.0 * vy0_mps * t + 3.0 * ay0_mps2 * t * t) / (2.0 * t**4)
    c5 = (12.0 * h - 6.0 * vy0_mps * t - ay0_mps2 * t * t) / (2.0 * t**5)
    return LateralPlan(t0_s, duration_s, (y0_m, vy0_mps, 0.5 * ay0_mps2, c3, c4, c5), from_lane, to_lane, aborted)


def plan_eval(plan: LateralPlan, t_s: float) -> tuple[float, float, float, float]:
    """Lateral (y_m, vy_mps, ay_mps2, jy_mps3) of ``plan`` at sim time ``t_s``.

    Past the end the vehicle rests on the final value.
    """
    c0, c1, c2, c3, c4, c5 = plan.coeffs
    s = t_s - plan.t0_s
    if s >= plan.duration_s:
        s = plan.duration_s
        y = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
        return y, 0.0, 0.0, 0.0
    s = max(s, 0.0)
    y = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
    vy = c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))
    ay = 2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))
    jy = 6.0 * c3 + s * (24.0 * c4 + s * 60.0 * c5)
    return y, vy, ay, jy


class Vehicle(NamedTuple):
    """The state of one vehicle at one instant."""

    vid: str
    """Stable identifier, e.g. ``"SV"``, ``"HV1"``, ``"AV2"``, ``"AV3"``."""
    role: str
    """One of ``ROLES``."""
    x_m: float
    """Longitudinal position of the centre [m]."""
    y_m: float
    """Lateral position of the centre [m]."""
    speed_mps: float
    """Longitudinal speed [m/s], never negative."""
    accel_mps2: float
    """Longitudinal acceleration over the last step [m/s^2]."""
    jerk_mps3: float
    """Longitudinal jerk over the last step [m/s^3]."""
    heading_rad: float
    """Heading relative to the road direction [rad], positive to the left."""
    lane: int
    """Lane whose centre is nearest to the vehicle."""
    target_lane: int
    """Lane the vehicle is driving to (equal to ``lane`` outside a lane change)."""
    blinker: int
    """-1 right, 0 off, +1 left."""
    length_m: float
    """Body length [m]."""
    width_m: float
    """Body width [m]."""
    plan: LateralPlan | None = None
    """Active lateral path, or None when keeping the lane."""

    @property
    def changing_lane(self) -> bool:
        """True while a lateral path is active."""
        return self.plan is not None

    @property
    def rear_x_m(self) -> float:
        """Longitudinal position of the rear bumper [m]."""
        return self.x_m - 0.5 * self.length_m

    @property
    def front_x_m(self) -> float:
        """Longitudinal position of the front bumper [m]."""
        return self.x_m + 0.5 * self.length_m


class Command(NamedTuple):
    """What a driver or controller asks of one vehicle for the next step.

    Any field left None keeps the default behaviour: with no acceleration
    the vehicle follows IDM, with no blinker it keeps its current one.
    """

    accel_mps2: float | None = None
    """Desired longitudinal acceleration [m/s^2]; limits are applied in the step."""
    lane_change_to: int | None = None
    """Start a lane change to this adjacent lane (ignored while one is active)."""
    abort_lane_change: bool = False
    """Return to the lane being left on a smooth path."""
    blinker: int | None = None
    """Set the blinker (-1, 0, +1)."""
    lane_change_duration_s: float | None = None
    """Duration of a lane change started by this command [s]."""
    accel_rate_mps3: float = 0.0
    """Rate at which a held ``accel_mps2`` ramps between decisions [m/s^3]: a controller that
    follows a planned profile commands its acceleration at the decision and its slope, and the
    episode moves the target along the slope every tick (0: a constant command)."""


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """Physical and comfort limits of one kind of vehicle."""

    max_accel_mps2: float = 3.0
    """Largest forward acceleration [m/s^2]."""
    max_decel_mps2: float = 8.0
    """Largest braking deceleration, a positive number [m/s^2]."""
    max_jerk_mps3: float = 10.0
    """Largest rate of change of acceleration [m/s^3]; always allowed for hard braking."""
    comfort_jerk_mps3: float | None = None
    """Jerk limit of normal driving [m/s^3]; None means ``max_jerk_mps3`` everywhere."""
    emergency_decel_mps2: float = 3.5
    """A braking request at least this hard gets ``max_jerk_mps3`` instead of the comfort limit [m/s^2]."""
    lane_change_duration_s: float = 4.0
    """Default duration of a lane change [s] (3-6 s in field data)."""
    max_speed_mps: float = 40.0
    """Top speed [m/s]."""


def lateral_peak_accel_mps2(offset_m: float, duration_s: float) -> float:
    """Peak |lateral acceleration| of a rest-to-rest quintic: 5.7735 D/T^2 [m/s^2]."""
    return 10.0 / math.sqrt(3.0) * abs(offset_m) / duration_s**2


def lateral_peak_jerk_mps3(offset_m: float, duration_s: float) -> float:
    """Peak |lateral jerk| of a rest-to-rest quintic: 60 D/T^3 [m/s^3]."""
    return 60.0 * abs(offset_m) / duration_s**3
