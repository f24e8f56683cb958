"""The Intelligent Driver Model (Treiber, Hennecke & Helbing 2000), optionally as the ACC model.

IDM drives every AV that no controller commands, and it is the car-following
core of the synthetic human drivers. With ``coolness`` > 0 it becomes the ACC
model of Kesting, Treiber & Helbing (2010, Phil. Trans. R. Soc. A 368), which
blends IDM with the constant-acceleration heuristic (CAH): when a gap is
smaller than IDM wants but not dangerous (a cut-in, or a start at a short
gap), the driver eases off at about the comfortable deceleration instead of
IDM's emergency-like braking. The synthetic human drivers use it (c = 0.99,
the paper's value); the AVs keep plain IDM.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tgld.errors import ParameterError


@dataclass(frozen=True, slots=True)
class IdmParams:
    """IDM parameters (defaults after HighwayEnv's ``IDMVehicle``)."""

    desired_speed_mps: float = 15.0
    """Free-road speed v0 [m/s]."""
    time_headway_s: float = 1.5
    """Desired time headway T [s]."""
    min_gap_m: float = 5.0
    """Jam distance s0, bumper to bumper [m] (HighwayEnv: 10 m centre to centre for 5 m cars)."""
    accel_mps2: float = 3.0
    """Maximum acceleration a [m/s^2]."""
    comfort_decel_mps2: float = 5.0
    """Comfortable deceleration b [m/s^2]."""
    delta: float = 4.0
    """Acceleration exponent delta [-]."""
    coolness: float = 0.0
    """Coolness c of the ACC model [-]: 0 is plain IDM, 0.99 Kesting et al.'s value."""

    def __post_init__(self) -> None:
        for name in ("desired_speed_mps", "time_headway_s", "accel_mps2", "comfort_decel_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f"{name}: must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.min_gap_m) and self.min_gap_m >= 0.0):
            raise ParameterError(f"min_gap_m: must be a finite number >= 0, got {self.min_gap_m!r}")
        if not 0.0 <= self.coolness < 1.0:
            raise ParameterError(f"coolness: must be in [0, 1), got {self.coolness!r}")


def idm_accel_mps2(
    p: IdmParams, speed_mps: float, gap_m: float | None, leader_speed_mps: float, leader_accel_mps2: float = 0.0
) -> float:
    """IDM (or ACC-model) acceleration [m/s^2] for a follower ``gap_m`` behind its leader (bumper to bumper).

    ``gap_m=None`` means a free road.
    """
    # float ** float is typed Any in typeshed (a negative base gives a complex); the ratio is >= 0 here.
    free: float = 1.0 - (speed_mps / p.desired_speed_mps) ** p.delta
    if gap_m is None:
        return p.accel_mps2 * free
    dv = speed_mps - leader_speed_mps
    s_star = p.min_gap_m + max(
        0.0, speed_mps * p.time_headway_s + speed_mps * dv / (2.0 * math.sqrt(p.accel_mps2 * p.comfort_decel_mps2))
    )
    gap = max(gap_m, 0.01)
    a_idm = p.accel_mps2 * (free - (s_star / gap) ** 2)
    if p.coolness == 0.0:
        return a_idm
    # ACC model (Kesting et al. 2010, eqs. 2.2-2.4): CAH acceleration with the leader's
    # acceleration capped at a, then a smooth blend when IDM asks for more braking than CAH.
    a_l = min(leader_accel_mps2, p.accel_mps2)
    if leader_speed_mps * dv <= -2.0 * gap * a_l:
        denom = leader_speed_mps**2 - 2.0 * gap * a_l
        a_cah = speed_mps**2 * a_l / denom if denom > 1e-9 else a_l
    else:
        a_cah = a_l - (max(dv, 0.0) ** 2) / (2.0 * gap)
    if a_idm >= a_cah:
        return a_idm
    b = p.comfort_decel_mps2
    return (1.0 - p.coolness) * a_idm + p.coolness * (a_cah + b * math.tanh((a_idm - a_cah) / b))
