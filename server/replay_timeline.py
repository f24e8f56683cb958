"""One stored trial as a timeline for the replay page (``web_ui/static/replay.*``): columns over trial time.

``trial_timeline`` reads the trial's samples, SV decisions, applied inputs and
events and returns them as columns (one list per field), with times relative
to the trial's first stored tick [s]. The page draws its own top-down view
from the vehicle columns and plots the rest beside it, so seeking is exact and
needs no viser port (``server.replay``'s 3D replay stays available).

Size: samples are thinned to every ``frame_stride``-th tick, the largest
stride that still gives at least ``TIMELINE_HZ`` frames per second of trial
time (every tick at or below that rate); decisions, inputs and
events are all kept (they are sparse: 10 Hz decisions, inputs on change).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.models import Decision, EventRow, InputMessage, Sample, Trial
from tgld.hv_input import BRAKE_KEYS, LEFT_KEYS, RIGHT_KEYS, THROTTLE_KEYS

TIMELINE_HZ = 30.0
"""Most vehicle frames per second of trial time kept in a timeline [Hz]."""


class NoTimelineError(LookupError):
    """No trial has this id, or it has no stored samples."""


@dataclass(slots=True)
class VehicleTrack:
    """One vehicle's states at the timeline's frame times (``Timeline.t_s``)."""

    vid: str
    role: str
    length_m: float
    width_m: float
    x_m: list[float] = field(default_factory=list)
    y_m: list[float] = field(default_factory=list)
    speed_mps: list[float] = field(default_factory=list)
    heading_rad: list[float] = field(default_factory=list)
    lane: list[int] = field(default_factory=list)
    blinker: list[int] = field(default_factory=list)

    def add(self, x_m: float, y_m: float, speed_mps: float, heading_rad: float, lane: int, blinker: int) -> None:
        self.x_m.append(x_m)
        self.y_m.append(y_m)
        self.speed_mps.append(speed_mps)
        self.heading_rad.append(heading_rad)
        self.lane.append(lane)
        self.blinker.append(blinker)


@dataclass(slots=True)
class DecisionColumns:
    """The SV's decisions (``decisions`` table) in time order."""

    t_s: list[float] = field(default_factory=list)
    p_j: list[float] = field(default_factory=list)
    action: list[str] = field(default_factory=list)
    gap: list[str] = field(default_factory=list)
    accel_mps2: list[float] = field(default_factory=list)
    lane_change: list[bool] = field(default_factory=list)


@dataclass(slots=True)
class InputColumns:
    """The HV's inputs at the tick that applied them (inputs never applied are counted, not placed): the pedal
    targets the page asked for [0, 1], before ``tgld.hv_input``'s ramps."""

    t_s: list[float] = field(default_factory=list)
    throttle: list[float] = field(default_factory=list)
    brake: list[float] = field(default_factory=list)
    steer: list[int] = field(default_factory=list)
    """-1 left, +1 right, 0 none (from the held keys)."""
    not_applied: int = 0


@dataclass(slots=True)
class EventMark:
    t_s: float
    kind: str
    vid: str | None


@dataclass(slots=True)
class Timeline:
    trial: dict[str, Any]
    """Trial facts the page shows: id, label, condition, status, end reason, questionnaire score and group."""
    t_s: list[float]
    vehicles: list[VehicleTrack]
    decisions: DecisionColumns
    inputs: InputColumns
    events: list[EventMark]
    duration_s: float
    frame_stride: int
    """Every ``frame_stride``-th stored tick is a frame."""


def _steer(keys: frozenset[str]) -> int:
    return (1 if keys & RIGHT_KEYS else 0) - (1 if keys & LEFT_KEYS else 0)


def _pedal(value: float | None, keys: frozenset[str], pedal_keys: frozenset[str]) -> float:
    """The analogue pedal when the page sent one, else 1 while a key of that pedal is held (the key's target;
    ``tgld.hv_input`` ramps towards it)."""
    return float(value) if value is not None else (1.0 if keys & pedal_keys else 0.0)


def trial_timeline(db: Session, trial_id: str, sizes_m: dict[str, tuple[float, float]]) -> Timeline:
    """The timeline of ``trial_id``; ``sizes_m`` maps vehicle ids to (length, width) [m] (the samples lack them)."""
    trial = db.get(Trial, trial_id)
    if trial is None:
        raise NoTimelineError(f"no trial {trial_id!r}")
    ticks = db.execute(
        select(Sample.tick, Sample.t_s)
        .where(Sample.trial_id == trial_id)
        .group_by(Sample.tick, Sample.t_s)
        .order_by(Sample.tick)
    ).all()
    if not ticks:
        raise NoTimelineError(f"trial {trial_id!r} has no samples yet")
    t0_s = ticks[0].t_s
    span_s = ticks[-1].t_s - t0_s
    # Stored ticks per frame: the largest stride whose frames still come at TIMELINE_HZ or more often.
    stride = max(1, math.floor((len(ticks) - 1) / (span_s * TIMELINE_HZ) + 1e-9)) if span_s > 0 else 1
    kept = [tk.tick for tk in ticks[::stride]]
    if kept[-1] != ticks[-1].tick:
        kept.append(ticks[-1].tick)
    frame_of = {tick: i for i, tick in enumerate(kept)}
    t_of_tick = {tk.tick: tk.t_s - t0_s for tk in ticks}
    tracks: dict[str, VehicleTrack] = {}
    rows = db.execute(
        select(
            Sample.tick,
            Sample.vid,
            Sample.role,
            Sample.x_m,
            Sample.y_m,
            Sample.speed_mps,
            Sample.heading_rad,
            Sample.lane,
            Sample.blinker,
        )
        .where(Sample.trial_id == trial_id)
        .order_by(Sample.tick, Sample.vid)
    ).all()
    for r in rows:
        if r.tick not in frame_of:
            continue
        tr = tracks.get(r.vid)
        if tr is None:
            length_m, width_m = sizes_m.get(r.vid, (4.8, 1.9))
            tr = tracks[r.vid] = VehicleTrack(r.vid, r.role, length_m, width_m)
        # A vehicle missing from earlier frames (none is, in our scenarios) repeats its state: the columns of
        # every vehicle stay aligned with the frame times.
        while len(tr.x_m) <= frame_of[r.tick]:
            tr.add(r.x_m, r.y_m, r.speed_mps, r.heading_rad, r.lane, r.blinker)

    dec = DecisionColumns()
    for d in db.execute(
        select(
            Decision.t_s,
            Decision.p_j,
            Decision.chosen_action,
            Decision.chosen_gap,
            Decision.accel_mps2,
            Decision.lane_change,
        )
        .where(Decision.trial_id == trial_id)
        .order_by(Decision.tick)
    ).all():
        dec.t_s.append(d.t_s - t0_s)
        dec.p_j.append(d.p_j)
        dec.action.append(d.chosen_action)
        dec.gap.append(d.chosen_gap)
        dec.accel_mps2.append(d.accel_mps2)
        dec.lane_change.append(bool(d.lane_change))

    inp = InputColumns()
    for m in db.execute(
        select(InputMessage.applied_tick, InputMessage.throttle, InputMessage.brake, InputMessage.held)
        .where(InputMessage.trial_id == trial_id)
        .order_by(InputMessage.id)
    ).all():
        if m.applied_tick is None or m.applied_tick not in t_of_tick:
            inp.not_applied += 1
            continue
        inp.t_s.append(t_of_tick[m.applied_tick])
        keys = frozenset(m.held or ())
        inp.throttle.append(_pedal(m.throttle, keys, THROTTLE_KEYS))
        inp.brake.append(_pedal(m.brake, keys, BRAKE_KEYS))
        inp.steer.append(_steer(keys))

    events = [
        EventMark(e.t_s - t0_s, e.kind, e.vid)
        for e in db.execute(
            select(EventRow.t_s, EventRow.kind, EventRow.vid)
            .where(EventRow.trial_id == trial_id)
            .order_by(EventRow.tick, EventRow.id)
        ).all()
    ]
    facts = {
        "trial_id": trial.id,
        "label": f"{trial.kind or 'trial'} {trial.index} ({trial.condition}, attempt {trial.attempt})",
        "condition": trial.condition,
        "controller": trial.controller,
        "gamma": trial.gamma,
        "status": trial.status,
        "end_reason": trial.end_reason,
        "trust_score_normalised": trial.trust_score_normalised,
        "trust_group": trial.trust_group,
        "missed_deadlines": trial.missed_deadlines,
    }
    return Timeline(
        trial=facts,
        t_s=[t_of_tick[t] for t in kept],
        vehicles=sorted(tracks.values(), key=lambda v: v.vid),
        decisions=dec,
        inputs=inp,
        events=events,
        duration_s=span_s,
        frame_stride=stride,
    )
