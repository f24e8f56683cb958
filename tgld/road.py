"""Road geometry of the on-ramp merge (paper Fig. 1).

Frame: x is the distance along the mainline [m], y is lateral, positive to
the left [m]. Lanes are numbered from the right: lane 0 is the on-ramp and
its acceleration lane, lane 1 the right-hand mainline lane, lane 2 the left
one. A lane's centre line sits at y = lane * lane_width_m.

The ramp runs parallel to the mainline. Before ``merge_start_m`` a barrier
separates it from lane 1; between ``merge_start_m`` and ``ramp_end_m`` it is
an acceleration lane that joins lane 1; at ``ramp_end_m`` it ends hard.
"""

from __future__ import annotations

from dataclasses import dataclass

RAMP_LANE = 0
"""Index of the on-ramp / acceleration lane."""
MAIN_RIGHT_LANE = 1
"""Index of the right-hand mainline lane, the SV's target lane."""


@dataclass(frozen=True, slots=True)
class Road:
    """The road: two mainline lanes plus an acceleration lane with a hard end."""

    lane_width_m: float = 3.5
    """Width of every lane [m]."""
    n_mainline_lanes: int = 2
    """Number of mainline lanes (lanes 1..n)."""
    length_m: float = 800.0
    """Mainline length that is simulated and drawn [m]."""
    ramp_start_m: float = 0.0
    """Where the on-ramp begins (drawn from here) [m]."""
    merge_start_m: float = 100.0
    """Where the acceleration lane opens onto lane 1 [m]."""
    ramp_end_m: float = 350.0
    """Hard end of the acceleration lane [m]."""

    @property
    def accel_lane_length_m(self) -> float:
        """Length of the acceleration lane [m]."""
        return self.ramp_end_m - self.merge_start_m

    @property
    def lanes(self) -> tuple[int, ...]:
        """All lane indices, ramp first."""
        return tuple(range(self.n_mainline_lanes + 1))

    def lane_center_y_m(self, lane: int) -> float:
        """Lateral position of a lane's centre line [m]."""
        return lane * self.lane_width_m

    def lane_of_y(self, y_m: float) -> int:
        """Index of the lane whose centre is nearest to ``y_m``."""
        lane = int(round(y_m / self.lane_width_m))
        return min(max(lane, 0), self.n_mainline_lanes)

    def can_change_lane(self, x_m: float, from_lane: int, to_lane: int) -> bool:
        """Whether a lane change from ``from_lane`` to ``to_lane`` may start at ``x_m``.

        Mainline lanes are always connected. The ramp connects to lane 1 only
        along the acceleration lane.
        """
        if abs(from_lane - to_lane) != 1 or not (0 <= to_lane <= self.n_mainline_lanes):
            return False
        if RAMP_LANE in (from_lane, to_lane):
            return self.merge_start_m <= x_m < self.ramp_end_m
        return True
