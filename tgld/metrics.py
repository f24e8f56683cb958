"""Per-trial metrics of paper Sec. III-C: safety, efficiency, comfort, and the merge itself.

Two windows.

- The **interaction window** runs from the moment the SV's blinker first
  comes on (the paper plots trajectories "from the moment the SV initiates a
  lane-changing intention", Sec. III-B) to the end of the trial, which is
  the merge's completion plus the scenario's settle time (or the timeout);
  without a blinker it is the whole trial. Speeds and jerks (efficiency and
  comfort) are computed over it, and the safety minima again as
  ``min_thw_from_blinker_s`` / ``min_distance_from_blinker_m``.
- The **lane-change window** runs from the SV's lane-change start (its first
  lateral move towards the target lane: the first ``lane_change_start`` of
  the SV) to the lane-change end (the merge's completion); a lane change
  that never completes (aborted for good, timeout, collision) runs to the
  end of the trial. The headline safety metrics ``min_thw_s`` and
  ``min_distance_m`` are computed over it, because Sec. III-C defines them
  there: "Safety is assessed by the minimum THW and minimum distance between
  the SV and HV during lane changes". A trial without any SV lane change has
  an empty window, and the minimum over an empty window is ``inf`` (the
  identity of ``min``), for THW and distance alike: the same rule as THW
  when SV and HV never share a lane (no lane change, so no exposure of the
  HV to one). The analysis counts ``inf`` apart and leaves it out of the
  quantiles (``tgld.analysis``).

Over the interaction window:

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
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Protocol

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
    """Minimum time headway between SV and HV during the SV's lane change (paper Sec. III-C) [s]
    (``inf`` without a lane change, or when they never share a lane in it)."""
    min_distance_m: float
    """Minimum centre distance between SV and HV during the SV's lane change (Sec. III-C) [m]
    (``inf`` without a lane change)."""
    min_thw_from_blinker_s: float
    """Minimum time headway between SV and HV in the interaction window (blinker on to end) [s]."""
    min_distance_from_blinker_m: float
    """Minimum centre distance between SV and HV in the interaction window (blinker on to end) [m]."""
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
    lane_change_start_s: float
    """Start of the lane-change window: the SV's first lane-change start [s] (NaN without one)."""
    lane_change_end_s: float
    """End of the lane-change window: the merge's completion, else the trial's end [s] (NaN without a
    lane change)."""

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


class _TimedEvent(Protocol):
    @property
    def t_s(self) -> float: ...
    @property
    def kind(self) -> str: ...
    @property
    def vid(self) -> str: ...


def first_lane_change_t_s(events: Iterable[_TimedEvent], sv_vid: str) -> float | None:
    """Time of the SV's first ``lane_change_start`` event [s]: the start of the lane-change window."""
    return next((e.t_s for e in events if e.kind == "lane_change_start" and e.vid == sv_vid), None)


LANE_CHANGE_WINDOW_COLUMN = "lane_change_start_s"
"""Metrics rows (trials.csv, a stored trial's metrics) that hold this key have the safety minima over the
lane change; rows written before the window moved there lack it."""
FROM_BLINKER_COLUMNS = {"min_thw_s": "min_thw_from_blinker_s", "min_distance_m": "min_distance_from_blinker_m"}
"""Headline safety metric -> its blinker-window column: what the headline held in rows without
``LANE_CHANGE_WINDOW_COLUMN`` (the export and the analysis move such values there)."""


def _safety_minima(
    dist_m: npt.NDArray[np.float64],
    thw_s: npt.NDArray[np.float64],
    shared_lane: npt.NDArray[np.bool_],
    in_window: npt.NDArray[np.bool_],
) -> tuple[float, float]:
    """(min THW [s], min centre distance [m]) over the ticks ``in_window``; ``inf`` for an empty set."""
    if not in_window.any():
        return math.inf, math.inf
    thw = thw_s[in_window & shared_lane]
    return (float(np.min(thw)) if thw.size else math.inf), float(np.min(dist_m[in_window]))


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
    lane_change_t_s: float | None,
    merge_t_s: float | None,
    merge_x_m: float | None,
    merge_start_m: float,
    gap_taken: str,
    collision: bool,
    jerk_limit_mps3: float = DEFAULT_JERK_LIMIT_MPS3,
) -> TrialMetrics:
    """The metrics of one trial from its SV and HV tracks.

    ``shared_lane[k]`` is True where SV and HV occupy a common lane at sample k.
    ``lane_change_t_s`` is the SV's first lane-change start (None without one), ``merge_t_s``
    the merge's completion (None without one): the lane-change window between them.
    """
    m = window_mask(t_s, blinker_on_t_s, None)
    sv_w = Track(sv.x_m[m], sv.y_m[m], sv.speed_mps[m], sv.jerk_mps3[m], sv.length_m)
    hv_w = Track(hv.x_m[m], hv.y_m[m], hv.speed_mps[m], hv.jerk_mps3[m], hv.length_m)
    merged = merge_t_s is not None
    dist_m = np.hypot(sv.x_m - hv.x_m, sv.y_m - hv.y_m)
    thw_s = thw_series_s(sv, hv)
    thw_bl, dist_bl = _safety_minima(dist_m, thw_s, shared_lane, m)
    # Paper Sec. III-C: "Safety is assessed by the minimum THW and minimum distance between the SV
    # and HV during lane changes": the headline minima are over the lane change itself.
    if lane_change_t_s is None:
        lc = np.zeros_like(t_s, dtype=bool)
        lc_end = math.nan
    else:
        lc_end = float(merge_t_s) if merge_t_s is not None else float(t_s[-1])
        lc = (t_s >= lane_change_t_s - 1e-9) & (t_s <= lc_end + 1e-9)
    thw_lc, dist_lc = _safety_minima(dist_m, thw_s, shared_lane, lc)
    stopping = sv_w.speed_mps < STOP_SPEED_MPS
    return TrialMetrics(
        min_thw_s=thw_lc,
        min_distance_m=dist_lc,
        min_thw_from_blinker_s=thw_bl,
        min_distance_from_blinker_m=dist_bl,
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
        lane_change_start_s=float(lane_change_t_s) if lane_change_t_s is not None else math.nan,
        lane_change_end_s=lc_end,
    )
