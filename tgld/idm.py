"""The Intelligent Driver Model (Treiber, Hennecke & Helbing 2000).

IDM drives every AV that no controller commands, and it is the car-following
core of the synthetic human drivers.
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

    def __post_init__(self) -> None:
        for name in ("desired_speed_mps", "time_headway_s", "accel_mps2", "comfort_decel_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f"{name}: must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.min_gap_m) and self.min_gap_m >= 0.0):
            raise ParameterError(f"min_gap_m: must be a finite number >= 0, got {self.min_gap_m!r}")


def idm_accel_mps2(p: IdmParams, speed_mps: float, gap_m: float | None, leader_speed_mps: float) -> float:
    """IDM acceleration [m/s^2] for a follower ``gap_m`` behind its leader (bumper to bumper).

    ``gap_m=None`` means a free road.
    """
    free = 1.0 - (speed_mps / p.desired_speed_mps) ** p.delta
    if gap_m is None:
        return p.accel_mps2 * free
    dv = speed_mps - leader_speed_mps
    s_star = p.min_gap_m + max(
        0.0, speed_mps * p.time_headway_s + speed_mps * dv / (2.0 * math.sqrt(p.accel_mps2 * p.comfort_decel_mps2))
    )
    gap = max(gap_m, 0.01)
    return p.accel_mps2 * (free - (s_star / gap) ** 2)
