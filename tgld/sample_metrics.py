"""``tgld.metrics`` from stored per-tick samples and events: the live server's path to the same metrics.

``tgld simulate`` computes a trial's ``TrialMetrics`` from the world it steps
(``tgld.study.run_trial``); the live server stores one sample row per vehicle
per tick (``tgld.episode.sample_rows``) and the trial's events, and computes
the same metrics from those afterwards with ``metrics_from_samples``. Both
end in ``tgld.metrics.trial_metrics``; a test checks that a simulated trial's
samples (every tick) give exactly the metrics ``run_trial`` gave.

What a sample lacks, and how it is recovered:

- body lengths are not sampled: they come from the scenario's vehicle specs
  (``lengths_m``, by vehicle id);
- the lateral plan is not sampled, but ``tgld.sim.occupies`` needs both lanes
  of an active lane change. A vehicle without a plan has
  ``target_lane == lane`` and sits exactly on its lane's centre line
  (``tgld.sim.step`` sets it there when a change completes, and leaves ``y``
  alone otherwise); during a change it is off that line or heading for
  another lane. A plan starts from the lane of the tick before it, and an
  abort swaps its two lanes, so the lane pair of a change is
  {lane before it, target lane} until the vehicle is plan-free again.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

from tgld.controllers import NO_TRUST_EVIDENCE, TrustEvidence
from tgld.metrics import Track, TrialMetrics, first_lane_change_t_s, trial_metrics
from tgld.road import MAIN_RIGHT_LANE
from tgld.vehicle import ROLE_HV, ROLE_SV

SAMPLE_FIELDS = ("tick", "t_s", "vid", "role", "x_m", "y_m", "lane", "target_lane")
"""Sample columns this module reads besides the ``Track`` arrays."""


@dataclass(frozen=True, slots=True)
class StoredEvent:
    """One stored trial event (the columns of the ``events`` table that metrics read)."""

    tick: int
    """Simulation tick."""
    t_s: float
    """Simulation time [s]."""
    kind: str
    """Event kind (``tgld.episode.EVENT_KINDS`` and the runtime's own)."""
    vid: str
    """Vehicle concerned ("" when none)."""


@dataclass(frozen=True, slots=True)
class StoredDecision:
    """One stored SV decision: its tick, the p_j used, and its raw p_j when recorded."""

    tick: int
    """Simulation tick of the decision."""
    p_j: float
    """Trust estimate used [-] (paper eq. 1)."""
    p_j_raw: float | None
    """Estimator output before calibration [-] (paper eq. 15); None when the record has none."""
    trust_evidence: TrustEvidence = NO_TRUST_EVIDENCE
    """The parts of ``p_j_raw`` (m, u, n); NaN parts when the record has none."""


@dataclass(frozen=True, slots=True)
class SampleMetrics:
    """What ``metrics_from_samples`` returns: the metrics and the trial's final trust estimate."""

    metrics: TrialMetrics
    """The paper's metrics (``tgld.metrics``)."""
    final_p_j: float
    """p_j at the merge (the last decision at or before it), else at the end; NaN without decisions."""
    final_p_j_raw: float
    """The raw p_j of that decision; NaN when not recorded."""
    end_tick: int
    """Last tick counted (the drive's end; a pull-over after it is not part of the trial)."""
    final_trust_evidence: TrustEvidence = NO_TRUST_EVIDENCE
    """The parts of ``final_p_j_raw`` (m, u, n) from the same decision; NaN parts when not recorded."""


def _occupancy(
    ticks: npt.NDArray[np.int64],
    lane: npt.NDArray[np.int64],
    target: npt.NDArray[np.int64],
    y_m: npt.NDArray[np.float64],
    lane_center_y_m: Callable[[int], float],
) -> list[frozenset[int]]:
    """The lanes one vehicle occupies at each of its samples (``tgld.sim.occupies``), from the samples alone."""
    out: list[frozenset[int]] = []
    pair: frozenset[int] | None = None
    prev_lane = int(lane[0]) if lane.size else 0
    for k in range(ticks.size):
        ln, tg = int(lane[k]), int(target[k])
        plan_free = ln == tg and float(y_m[k]) == lane_center_y_m(ln)
        if plan_free:
            pair = None
            out.append(frozenset((ln,)))
        else:
            if pair is None:
                pair = frozenset((prev_lane, tg))
            out.append(pair | {ln})
        prev_lane = ln
    return out


def metrics_from_samples(
    samples: Mapping[str, Sequence[object]],
    events: Sequence[StoredEvent],
    decisions: Sequence[StoredDecision],
    *,
    lengths_m: Mapping[str, float],
    lane_center_y_m: Callable[[int], float],
    merge_start_m: float,
    end_tick: int | None = None,
) -> SampleMetrics:
    """The ``TrialMetrics`` of one trial from its stored samples (columns of ``sample_rows``, every tick).

    ``samples`` maps each column name to its values, rows in stored order
    (every vehicle of a tick, ticks ascending). ``end_tick`` cuts the
    samples after the drive's end (the live pull-over); None keeps them all.
    ``ValueError`` when the SV or the HV has no sample.
    """
    tick_all = np.asarray(samples["tick"], dtype=np.int64)
    keep = tick_all <= end_tick if end_tick is not None else np.ones(tick_all.size, dtype=bool)
    role = np.asarray(samples["role"], dtype=object)[keep]
    vid = np.asarray(samples["vid"], dtype=object)[keep]
    tick = tick_all[keep]
    cols = {name: np.asarray(samples[name])[keep] for name in samples}
    sv_rows = role == ROLE_SV
    hv_rows = role == ROLE_HV
    if not sv_rows.any() or not hv_rows.any():
        raise ValueError("the samples hold no SV or no HV")
    sv_vid = str(vid[sv_rows][0])
    hv_vid = str(vid[hv_rows][0])
    last_tick = int(tick.max())

    for v in (sv_vid, hv_vid):
        if v not in lengths_m:
            raise ValueError(f"no body length for vehicle {v!r}: it is not a vehicle of the scenario")

    def track(rows: npt.NDArray[np.bool_], v: str) -> Track:
        # Generic over Track's fields: every array field is a sample column of the same name.
        arrays = {f.name: cols[f.name][rows].astype(np.float64) for f in fields(Track) if f.name != "length_m"}
        return Track(**arrays, length_m=float(lengths_m[v]))

    sv, hv = track(sv_rows, sv_vid), track(hv_rows, hv_vid)
    t_s = cols["t_s"][sv_rows].astype(np.float64)
    if not np.array_equal(tick[sv_rows], tick[hv_rows]):
        raise ValueError("the SV and the HV samples are not at the same ticks")

    # Lane occupancy of every vehicle at every tick, for THW (shared lane) and the gap taken.
    occ: dict[str, dict[int, frozenset[int]]] = {}
    x_at: dict[str, dict[int, float]] = {}
    order: list[str] = []
    for v in dict.fromkeys(str(x) for x in vid):
        rows = vid == v
        t_v = tick[rows]
        occ[v] = dict(
            zip(
                t_v.tolist(),
                _occupancy(
                    t_v,
                    cols["lane"][rows].astype(np.int64),
                    cols["target_lane"][rows].astype(np.int64),
                    cols["y_m"][rows].astype(np.float64),
                    lane_center_y_m,
                ),
                strict=True,
            )
        )
        x_at[v] = dict(zip(t_v.tolist(), cols["x_m"][rows].astype(np.float64).tolist(), strict=True))
        order.append(v)
    sv_ticks = tick[sv_rows].tolist()
    shared = np.asarray([bool(occ[sv_vid][k] & occ[hv_vid][k]) for k in sv_ticks], dtype=bool)

    in_trial = [e for e in events if e.tick <= last_tick]
    blinker_on = next((e.t_s for e in in_trial if e.kind == "blinker_on" and e.vid == sv_vid), None)
    merge = next((e for e in in_trial if e.kind == "merge_done" and e.vid == sv_vid), None)
    collision = any(e.kind == "collision" for e in in_trial)
    gap_taken = ""
    merge_x: float | None = None
    if merge is not None:
        k = merge.tick
        merge_x = x_at[sv_vid][k]
        # tgld.sim.leader_in_lane / follower_in_lane at the merge tick, in the world's vehicle order.
        lead_vid, lead_x, lag_vid, lag_x = "-", math.inf, "-", -math.inf
        for v in order:
            if v == sv_vid or k not in x_at[v] or MAIN_RIGHT_LANE not in occ[v][k]:
                continue
            vx = x_at[v][k]
            if merge_x < vx < lead_x:
                lead_vid, lead_x = v, vx
            if lag_x < vx <= merge_x:
                lag_vid, lag_x = v, vx
        gap_taken = f"{lead_vid}|{lag_vid}"

    m = trial_metrics(
        t_s,
        sv,
        hv,
        shared_lane=shared,
        blinker_on_t_s=blinker_on,
        lane_change_t_s=first_lane_change_t_s(in_trial, sv_vid),
        merge_t_s=merge.t_s if merge is not None else None,
        merge_x_m=merge_x,
        merge_start_m=merge_start_m,
        gap_taken=gap_taken,
        collision=collision,
    )
    # p_j at the merge, as tgld.study.run_trial reports it; the last decision before the end otherwise.
    until = merge.tick if merge is not None else last_tick
    before = [d for d in decisions if d.tick <= until]
    final = before[-1] if before else None
    return SampleMetrics(
        m,
        final.p_j if final is not None else math.nan,
        final.p_j_raw if final is not None and final.p_j_raw is not None else math.nan,
        last_tick,
        final.trust_evidence if final is not None else NO_TRUST_EVIDENCE,
    )
