"""The live monitor of a study: one record per session, from its row and its runtime's snapshot, and alerts.

Pure functions of what they are given (the row's values, a snapshot, the time now): the route
(``server.api.studies``) reads the database and the runtimes, these make the records, so the
alert rules are tested without a server. The database writers' alert is ``server.persistence.writer_alert``.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from questionnaires import Step
from server.models import as_utc
from server.study_steps import drive_label

LATE_ALERT_FRACTION = 0.25
"""A drive's average tick lateness above this fraction of the tick period raises an alert: the loop is
falling behind (we chose a quarter period: a late start up to 5 ms at 50 Hz is normal jitter here)."""
QUIET_INPUT_ALERT_S = 5.0
"""A running drive whose page has sent no input for this long raises an alert (its heartbeat is 10 Hz)."""


@dataclass(frozen=True, slots=True)
class SessionFacts:
    """What the monitor knows of a session from its database row."""

    session_id: int
    participant_code: str
    is_test: bool
    phase: str
    step_index: int
    steps: list[Step]
    condition_order: list[str]
    step_started_at: dt.datetime | None


@dataclass(frozen=True, slots=True)
class MonitorRecord:
    """One session's line in the live monitor."""

    session_id: int
    participant_code: str
    is_test: bool
    active: bool
    phase: str
    step_index: int
    n_steps: int
    step_kind: str
    step_key: str
    drive_label: str | None
    """"Drive k of n" or "Practice drive" on a drive step; None elsewhere."""
    condition_order: list[str]
    time_on_step_s: float | None
    connections: int
    since_last_input_s: float | None
    speed_mps: float | None
    p_j: float | None
    missed_deadlines: int | None
    lateness_ms: float | None
    alerts: list[str]


def session_alerts(
    *,
    phase: str,
    dead: str | None,
    snapshot: Mapping[str, Any] | None,
    tick_period_ms: float,
    since_input_s: float | None,
) -> list[str]:
    """The alerts of one session: a paused drive, a dead worker, rising lateness, a silent page, a held drive."""
    alerts = []
    if dead is not None:
        alerts.append(f"session worker died: {dead}")
    if phase == "paused":
        alerts.append("drive paused: the participant's page lost its connection")
    if phase == "held":
        alerts.append("drive interrupted: repeat it or skip it")
    if snapshot is not None and phase in ("driving", "pull_over"):
        late = snapshot.get("lateness_ms")
        if isinstance(late, int | float) and late > LATE_ALERT_FRACTION * tick_period_ms:
            alerts.append(f"ticks running late: {late:.1f} ms on average (period {tick_period_ms:.0f} ms)")
        missed = snapshot.get("missed_deadlines")
        if isinstance(missed, int) and missed > 0:
            alerts.append(f"{missed} missed tick deadline{'s' if missed != 1 else ''} in this drive")
        if phase == "driving" and since_input_s is not None and since_input_s > QUIET_INPUT_ALERT_S:
            alerts.append(f"no input from the page for {since_input_s:.0f} s")
    return alerts


def record(
    facts: SessionFacts,
    *,
    snapshot: Mapping[str, Any] | None,
    dead: str | None,
    now: dt.datetime,
    tick_period_ms: float,
) -> MonitorRecord:
    """The monitor line of a session: from its live snapshot when active, else from its row."""
    phase = str(snapshot["phase"]) if snapshot is not None else facts.phase
    index = int(snapshot["step_index"]) if snapshot is not None else facts.step_index
    steps = facts.steps
    cur = steps[index] if index < len(steps) else None
    since_input_s = None
    if snapshot is not None and isinstance(snapshot.get("last_input_unix_ms"), int | float):
        since_input_s = max(0.0, now.timestamp() - float(snapshot["last_input_unix_ms"]) / 1e3)
    on_step = None
    if facts.step_started_at is not None:
        on_step = max(0.0, (now - as_utc(facts.step_started_at)).total_seconds())

    def live(key: str) -> Any:
        return snapshot.get(key) if snapshot is not None else None

    return MonitorRecord(
        session_id=facts.session_id,
        participant_code=facts.participant_code,
        is_test=facts.is_test,
        active=snapshot is not None,
        phase=phase,
        step_index=index,
        n_steps=len(steps),
        step_kind=cur.kind if cur is not None else "end",
        step_key=cur.key if cur is not None else "end",
        drive_label=drive_label(steps, index),
        condition_order=list(facts.condition_order),
        time_on_step_s=on_step,
        connections=int(live("connections") or 0),
        since_last_input_s=since_input_s,
        speed_mps=live("speed_mps"),
        p_j=live("p_j"),
        missed_deadlines=live("missed_deadlines"),
        lateness_ms=live("lateness_ms"),
        alerts=session_alerts(
            phase=phase, dead=dead, snapshot=snapshot, tick_period_ms=tick_period_ms, since_input_s=since_input_s
        ),
    )
