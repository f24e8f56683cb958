"""Per-trial metrics of paper Sec. III-C: safety, efficiency, comfort, and the merge itself.

The interaction window runs from the moment the SV's blinker first comes on
(the paper plots trajectories "from the moment the SV initiates a
lane-changing intention") to the end of the trial, which is the merge's
completion plus the scenario's settle time (or the timeout); without a
blinker it is the whole trial. Every metric but the merge facts is computed
over that window:

- minimum THW between SV and HV: the bumper-to-bumper longitudinal gap
  (floored at 0) divided by the speed of whichever of the two is behind,
  over the ticks where SV and HV share a lane (THW is a car-following
  measure: side by side in two lanes it would read 0 without any risk);
  a follower at rest, or a window in which they never share a lane, gives
  an infinite THW;
- minimum distance between SV and HV: Euclidean distance of their centres;
- average speed of the HV and of the SV: time average over the window;
- maximum |longitudinal jerk| of the HV and of the SV;
- for the SV also the RMS jerk, the share of the window spent at the
  executor's jerk limiter (|jerk| within 1 % of ``jerk_limit_mps3``), which
  tells a planned, smooth profile from a bang-bang one riding the limiter,
  and the largest |jerk| while nearly stopped (speed below
  ``STOP_SPEED_MPS``), which is where an un-limited stop shows.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True, slots=True)
class Track:
    """One vehicle's trajectory sampled every tick."""

    x_m: npt.NDArray[np.float64]
    """Longitudinal centre positions [m]."""
    y_m: npt.NDArray[np.float64]
    """Lateral centre positions [m]."""
    speed_mps: npt.NDArray[np.float64]
    """Speeds [m/s]."""
    jerk_mps3: npt.NDArray[np.float64]
    """Longitudinal jerks [m/s^3]."""
    length_m: float
    """Body length [m]."""


@dataclass(frozen=True, slots=True)
class TrialMetrics:
    """The paper's metrics for one trial, plus the facts of the merge."""

    min_thw_s: float
    """Minimum time headway between SV and HV in the window [s]."""
    min_distance_m: float
    """Minimum centre distance between SV and HV in the window [m]."""
    avg_speed_hv_mps: float
    """Average HV speed in the window [m/s]."""
    avg_speed_sv_mps: float
    """Average SV speed in the window [m/s]."""
    max_jerk_hv_mps3: float
    """Maximum |jerk| of the HV in the window [m/s^3]."""
    max_jerk_sv_mps3: float
    """Maximum |jerk| of the SV in the window [m/s^3]."""
    rms_jerk_sv_mps3: float
    """Root mean square jerk of the SV in the window [m/s^3]."""
    limiter_share_sv: float
    """Share of the window's ticks with the SV's |jerk| at the executor's jerk limiter [-]."""
    max_stop_jerk_sv_mps3: float
    """Maximum |jerk| of the SV while nearly stopped (speed < ``STOP_SPEED_MPS``) in the window
    [m/s^3] (0 when it never nearly stops)."""
    collision: bool
    """Whether any collision happened."""
    merge_completed: bool
    """Whether the SV completed its merge."""
    merge_time_s: float
    """Time from trial start to merge completion [s] (NaN without a merge)."""
    intention_to_merge_s: float
    """Time from blinker on to merge completion [s] (NaN without a merge or blinker)."""
    merge_position_m: float
    """SV position at merge completion, from the start of the acceleration lane [m] (NaN without a merge)."""
    gap_taken: str
    """``"lead|lag"`` of the gap the SV merged into; ``""`` without a merge."""
    window_start_s: float
    """Start of the interaction window [s]."""
    window_end_s: float
    """End of the interaction window [s]."""

    def as_row(self) -> dict[str, float | bool | str]:
        """The metrics as a flat dict (for CSV)."""
        return asdict(self)


STOP_SPEED_MPS = 0.5
"""Below this speed a vehicle counts as (coming to) a stop for ``max_stop_jerk_sv_mps3`` [m/s]."""

DEFAULT_JERK_LIMIT_MPS3 = 2.5
"""The AVs' comfort jerk limiter of the shipped scenario (ISO 15622) [m/s^3]."""

_LIMITER_TOL = 0.01
"""|jerk| at least (1 - this) times the limit counts as at the limiter [-]."""


def window_mask(t_s: npt.NDArray[np.float64], start_s: float | None, end_s: float | None) -> npt.NDArray[np.bool_]:
    """Ticks inside the interaction window."""
    lo = -math.inf if start_s is None else start_s
    hi = math.inf if end_s is None else end_s
    m = (t_s >= lo - 1e-9) & (t_s <= hi + 1e-9)
    return m if m.any() else np.ones_like(t_s, dtype=bool)


def thw_series_s(sv: Track, hv: Track) -> npt.NDArray[np.float64]:
    """Time headway between SV and HV at every sample [s]."""
    hv_behind = hv.x_m < sv.x_m
    half = 0.5 * (sv.length_m + hv.length_m)
    gap = np.maximum(np.abs(sv.x_m - hv.x_m) - half, 0.0)
    follower_speed = np.where(hv_behind, hv.speed_mps, sv.speed_mps)
    with np.errstate(divide="ignore", invalid="ignore"):
        thw = np.where(follower_speed > 1e-6, gap / np.maximum(follower_speed, 1e-12), np.inf)
    return thw


def trial_metrics(
    t_s: npt.NDArray[np.float64],
    sv: Track,
    hv: Track,
    *,
    shared_lane: npt.NDArray[np.bool_],
    blinker_on_t_s: float | None,
    merge_t_s: float | None,
    merge_x_m: float | None,
    merge_start_m: float,
    gap_taken: str,
    collision: bool,
    jerk_limit_mps3: float = DEFAULT_JERK_LIMIT_MPS3,
) -> TrialMetrics:
    """The metrics of one trial from its SV and HV tracks.

    ``shared_lane[k]`` is True where SV and HV occupy a common lane at sample k.
    """
    m = window_mask(t_s, blinker_on_t_s, None)
    sv_w = Track(sv.x_m[m], sv.y_m[m], sv.speed_mps[m], sv.jerk_mps3[m], sv.length_m)
    hv_w = Track(hv.x_m[m], hv.y_m[m], hv.speed_mps[m], hv.jerk_mps3[m], hv.length_m)
    dist = np.hypot(sv_w.x_m - hv_w.x_m, sv_w.y_m - hv_w.y_m)
    merged = merge_t_s is not None
    thw = thw_series_s(sv_w, hv_w)[shared_lane[m]]
    stopping = sv_w.speed_mps < STOP_SPEED_MPS
    return TrialMetrics(
        min_thw_s=float(np.min(thw)) if thw.size else math.inf,
        min_distance_m=float(np.min(dist)),
        avg_speed_hv_mps=float(np.mean(hv_w.speed_mps)),
        avg_speed_sv_mps=float(np.mean(sv_w.speed_mps)),
        max_jerk_hv_mps3=float(np.max(np.abs(hv_w.jerk_mps3))),
        max_jerk_sv_mps3=float(np.max(np.abs(sv_w.jerk_mps3))),
        rms_jerk_sv_mps3=float(np.sqrt(np.mean(np.square(sv_w.jerk_mps3)))),
        limiter_share_sv=float(np.mean(np.abs(sv_w.jerk_mps3) >= (1.0 - _LIMITER_TOL) * jerk_limit_mps3)),
        max_stop_jerk_sv_mps3=float(np.max(np.abs(sv_w.jerk_mps3[stopping]))) if stopping.any() else 0.0,
        collision=bool(collision),
        merge_completed=merged,
        merge_time_s=float(merge_t_s) if merge_t_s is not None else math.nan,
        intention_to_merge_s=(
            float(merge_t_s - blinker_on_t_s) if merge_t_s is not None and blinker_on_t_s is not None else math.nan
        ),
        merge_position_m=float(merge_x_m - merge_start_m) if merged and merge_x_m is not None else math.nan,
        gap_taken=gap_taken if merged else "",
        window_start_s=float(t_s[m][0]),
        window_end_s=float(t_s[m][-1]),
    )
