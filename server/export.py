"""Tidy CSV export: one row per observation, long format, SI units in the column names.

The same tables come from ``tgld export --out DIR`` and from
``GET /api/admin/export/{table}.csv``. Each table is a SELECT joined to the
session and participant so that every row stands alone; decisions are
unnested into their long-format record rows. ``dictionary.csv`` describes
every column of every table.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, Select, select

from server.models import (
    Decision,
    EventRow,
    InputMessage,
    Participant,
    Response,
    Sample,
    SessionRow,
    Study,
    TickTiming,
    Trial,
)
from server.study import analysis_group

logger = logging.getLogger(__name__)

DICTIONARY_NAME = "dictionary"
"""Name of the data dictionary table."""
CHUNK_ROWS = 5000
"""Rows fetched per round trip."""


@dataclass(frozen=True, slots=True)
class Column:
    """One export column: its name (with unit), its meaning."""

    name: str
    description: str


@dataclass(frozen=True, slots=True)
class Table:
    """One export table."""

    name: str
    description: str
    columns: tuple[Column, ...]
    query: Callable[[], Select]
    rows: Callable[[Any], Iterable[tuple]] | None = None
    """Turns one result row into output rows (default: the row itself)."""


_TRIAL_KEY = (
    Column("study", "study name"),
    Column("participant_code", "participant code given by the lab"),
    Column("session_id", "session id"),
    Column("trial_id", "trial id (UUID hex)"),
    Column("trial_index", "position of the drive among the session's drives, practice included (0-based)"),
    Column("condition", "condition of the trial (SV controller: tgld, baseline, gap_acceptance)"),
)


def _trial_join(*cols: Any) -> Select:
    return (
        select(Study.name, Participant.code, SessionRow.id, Trial.id, Trial.index, Trial.condition, *cols)
        .join(SessionRow, SessionRow.id == Trial.session_id)
        .join(Participant, Participant.id == SessionRow.participant_id)
        .join(Study, Study.id == SessionRow.study_id)
    )


def _sessions_q() -> Select:
    return (
        select(Study.name, Participant.code, SessionRow.id, SessionRow.participant_index, SessionRow.protocol_id,
               SessionRow.protocol_version, SessionRow.phase, SessionRow.current_step, SessionRow.gamma,
               SessionRow.gamma_scale, SessionRow.gamma_refined, SessionRow.gamma_source, SessionRow.style_label,
               SessionRow.condition_order, SessionRow.created_at, SessionRow.updated_at)
        .join(Participant, Participant.id == SessionRow.participant_id)
        .join(Study, Study.id == SessionRow.study_id)
        .order_by(SessionRow.id)
    )


def _sessions_rows(r: Any) -> Iterable[tuple]:
    *head, order, created, updated = r
    yield (*head, json.dumps(order), created.isoformat(), updated.isoformat())


def _trials_q() -> Select:
    return _trial_join(Trial.step_index, Trial.step_key, Trial.kind, Trial.block, Trial.trial_in_block,
                       Trial.attempt, Trial.controller, Trial.gamma, Trial.gamma_source, Trial.style_label,
                       Trial.trust_model, Trial.seed, Trial.status, Trial.end_reason, Trial.started_at,
                       Trial.ended_at, Trial.sim_hz, Trial.ticks, Trial.missed_deadlines,
                       Trial.trust_score_normalised, Trial.trust_group,
                       ).order_by(SessionRow.id, Trial.index, Trial.started_at)


def _trials_rows(r: Any) -> Iterable[tuple]:
    m = r._mapping
    out = list(r)
    out[r._fields.index("started_at")] = m["started_at"].isoformat()
    ended = m["ended_at"]
    out[r._fields.index("ended_at")] = ended.isoformat() if ended is not None else ""
    # The paper's analysis groups: style (defensive D / aggressive A) x trust (high H / low L), trials only.
    group = analysis_group(m["style_label"], m["trust_group"]) if m["kind"] == "trial" else ""
    yield (*out, group)


def _samples_q() -> Select:
    return _trial_join(Sample.tick, Sample.t_s, Sample.vid, Sample.role, Sample.x_m, Sample.y_m, Sample.speed_mps,
                       Sample.accel_mps2, Sample.jerk_mps3, Sample.heading_rad, Sample.lane, Sample.target_lane,
                       Sample.blinker).join(Sample, Sample.trial_id == Trial.id).order_by(Sample.id)


def _decisions_q() -> Select:
    return _trial_join(
        Decision.id, Decision.tick, Decision.t_s, Decision.controller, Decision.p_j, Decision.gamma,
        Decision.chosen_action, Decision.chosen_gap, Decision.accel_mps2, Decision.lane_change, Decision.blinker,
        Decision.override, Decision.rows,
    ).join(Decision, Decision.trial_id == Trial.id).order_by(Decision.id)


def _decisions_rows(r: Any) -> Iterable[tuple]:
    *head, lane_change, blinker, override, rows = r
    head = (*head, int(lane_change), blinker, override)
    for candidate_action, candidate_gap, quantity, value in rows:
        yield (*head, candidate_action, candidate_gap, quantity, value)


def _events_q() -> Select:
    return _trial_join(EventRow.tick, EventRow.t_s, EventRow.kind, EventRow.vid, EventRow.detail, EventRow.unix_ms
                       ).join(EventRow, EventRow.trial_id == Trial.id).order_by(EventRow.id)


def _inputs_q() -> Select:
    return (
        select(Study.name, Participant.code, SessionRow.id, InputMessage.trial_id, InputMessage.seq,
               InputMessage.client_ts_ms, InputMessage.recv_unix_ms, InputMessage.applied_tick,
               InputMessage.applied_unix_ms, InputMessage.held, InputMessage.throttle, InputMessage.brake)
        .join(SessionRow, SessionRow.id == InputMessage.session_id)
        .join(Participant, Participant.id == SessionRow.participant_id)
        .join(Study, Study.id == SessionRow.study_id)
        .order_by(InputMessage.id)
    )


def _inputs_rows(r: Any) -> Iterable[tuple]:
    *head, held, throttle, brake = r
    client, applied = head[5], head[8]
    latency = applied - client if client is not None and applied is not None else None
    yield (*head, " ".join(held), throttle, brake, latency)


def _timing_q() -> Select:
    return _trial_join(TickTiming.tick, TickTiming.lateness_ms, TickTiming.work_ms, TickTiming.missed_deadlines
                       ).join(TickTiming, TickTiming.trial_id == Trial.id).order_by(TickTiming.id)


def _responses_q() -> Select:
    return (
        select(Study.name, Participant.code, SessionRow.id, Response.trial_id, Response.step_index,
               Response.instrument, Response.submitted_at, Response.answers, Response.scores)
        .join(SessionRow, SessionRow.id == Response.session_id)
        .join(Participant, Participant.id == SessionRow.participant_id)
        .join(Study, Study.id == SessionRow.study_id)
        .order_by(Response.id)
    )


def _responses_rows(r: Any) -> Iterable[tuple]:
    *head, submitted, answers, scores = r
    head = (*head, submitted.isoformat())
    for item, value in (answers or {}).items():
        yield (*head, "answer", item, json.dumps(value) if not isinstance(value, int | float | str) else value)
    for name, value in _flat_scores(scores or {}):
        yield (*head, "score", name, value)


def _flat_scores(scores: dict[str, Any]) -> Iterator[tuple[str, Any]]:
    """total, normalised, n_items, then ``subscale:ID`` and ``subscale_normalised:ID``."""
    for name in ("total", "normalised", "n_items"):
        if name in scores:
            yield name, scores[name]
    for sub, value in (scores.get("subscales") or {}).items():
        yield f"subscale:{sub}", value
    for sub, value in (scores.get("subscales_normalised") or {}).items():
        yield f"subscale_normalised:{sub}", value


_SESSION_KEY = (
    Column("study", "study name"),
    Column("participant_code", "participant code given by the lab"),
    Column("session_id", "session id"),
)

TABLES: dict[str, Table] = {t.name: t for t in (
    Table("sessions", "one row per session", (
        *_SESSION_KEY,
        Column("participant_index", "0-based position of the session in its study (creation order); "
                                    "the AB/BA order alternates on it"),
        Column("protocol_id", "id of the protocol snapshot the session follows"),
        Column("protocol_version", "version of that protocol"),
        Column("phase", "where the session is: questionnaire, ready, driving, paused, pull_over, trial_end, done"),
        Column("current_step", "index of the current protocol step"),
        Column("gamma", "HV driving-style factor in use for the next drives [-] (paper eq. 4)"),
        Column("gamma_scale", "gamma from the aggressive-driving scale [-]"),
        Column("gamma_refined", "gamma the style classifier read from the practice drive [-]"),
        Column("gamma_source", "where gamma comes from: default, scale or practice"),
        Column("style_label", "style label of gamma: defensive, normal or aggressive"),
        Column("condition_order", "JSON list of the blocks' conditions in order (counterbalanced)"),
        Column("created_at_utc", "creation time, ISO 8601 UTC"),
        Column("updated_at_utc", "last change, ISO 8601 UTC"),
    ), _sessions_q, _sessions_rows),
    Table("trials", "one row per drive (practice and trials; an interrupted drive and its repeat are two rows)", (
        *_TRIAL_KEY,
        Column("step_index", "protocol step of the drive"),
        Column("step_key", "stable name of the step (practice:1, trial:b1:t2, ...)"),
        Column("kind", "practice or trial"),
        Column("block", "1-based block (trials only)"),
        Column("trial_in_block", "1-based trial number within the block"),
        Column("attempt", "1-based attempt at this step (an interrupted drive may be repeated)"),
        Column("controller", "SV controller name"),
        Column("gamma", "HV style factor given to the controller and the trust model [-]"),
        Column("gamma_source", "where that gamma came from: default, scale or practice"),
        Column("style_label", "style label of that gamma: defensive, normal or aggressive"),
        Column("trust_model", "online trust estimator (mc_lstm or constant)"),
        Column("seed", "seed of the trial's random generator"),
        Column("status", "running, paused, interrupted, completed, timeout or collision"),
        Column("end_reason", "library end reason (merged, timeout, collision) or why it was interrupted"),
        Column("started_at_utc", "start, ISO 8601 UTC"),
        Column("ended_at_utc", "end of the drive (before the pull-over), ISO 8601 UTC"),
        Column("sim_hz", "simulation rate [Hz]"),
        Column("ticks", "simulation ticks run, pull-over included"),
        Column("missed_deadlines", "tick deadlines dropped by the catch-up policy"),
        Column("trust_score_normalised", "normalised score [0, 1] of the trust questionnaire rating this drive"),
        Column("trust_group", "high or low: trust_score_normalised >= the protocol's threshold"),
        Column("analysis_group", "D-H, D-L, A-H or A-L (style x trust group); empty for normal drivers, "
                                 "practice and unrated drives"),
    ), _trials_q, _trials_rows),
    Table("samples", "one row per vehicle per tick", (
        *_TRIAL_KEY,
        Column("tick", "simulation tick"),
        Column("t_s", "simulation time [s]"),
        Column("vid", "vehicle id"),
        Column("role", "sv, hv, av or lv"),
        Column("x_m", "longitudinal position of the centre [m]"),
        Column("y_m", "lateral position of the centre, positive to the left [m]"),
        Column("speed_mps", "speed [m/s]"),
        Column("accel_mps2", "longitudinal acceleration [m/s^2]"),
        Column("jerk_mps3", "longitudinal jerk [m/s^3]"),
        Column("heading_rad", "heading relative to the road [rad]"),
        Column("lane", "lane (0 ramp, 1 right, 2 left)"),
        Column("target_lane", "lane being driven to"),
        Column("blinker", "-1 right, 0 off, +1 left"),
    ), _samples_q),
    Table("decisions", "one row per quantity of each SV decision (long format)", (
        *_TRIAL_KEY,
        Column("decision_id", "decision id; rows of one decision share it"),
        Column("tick", "simulation tick of the decision"),
        Column("t_s", "simulation time of the decision [s]"),
        Column("controller", "SV controller"),
        Column("p_j", "trust estimate used [-] (paper eq. 1)"),
        Column("gamma", "HV style factor used [-]"),
        Column("chosen_action", "action executed"),
        Column("chosen_gap", "gap aimed for (leader|follower)"),
        Column("accel_mps2", "SV acceleration commanded [m/s^2]"),
        Column("lane_change", "1 when this decision starts the lane change"),
        Column("blinker", "SV blinker after the decision"),
        Column("override", "why the safety layer overrode the game (empty when it did not)"),
        Column("candidate_action", "evaluated option (empty for decision-level quantities)"),
        Column("candidate_gap", "gap of the evaluated option"),
        Column("quantity", "name of the quantity, with its unit"),
        Column("value", "value of the quantity"),
    ), _decisions_q, _decisions_rows),
    Table("events", "one row per trial event", (
        *_TRIAL_KEY,
        Column("tick", "simulation tick"),
        Column("t_s", "simulation time [s]"),
        Column("kind", "start, blinker_on, lane_change_start, lane_change_abort, merge_done, collision, end, "
                       "pull_over, stopped, pause, resume, deadman_release, interrupt"),
        Column("vid", "vehicle concerned (empty when none)"),
        Column("detail", "free text"),
        Column("unix_ms", "wall-clock time when recorded [ms since 1970-01-01 UTC]"),
    ), _events_q),
    Table("inputs", "one row per input message from the participant's browser", (
        *_SESSION_KEY,
        Column("trial_id", "trial running when it arrived (empty between trials)"),
        Column("seq", "the page's sequence number"),
        Column("client_ts_ms", "the page's timestamp [ms since 1970-01-01 UTC, browser clock]"),
        Column("recv_unix_ms", "server receive time [ms since 1970-01-01 UTC]"),
        Column("applied_tick", "first simulation tick that applied it (empty when no trial was stepping)"),
        Column("applied_unix_ms", "wall-clock start of that tick [ms since 1970-01-01 UTC]"),
        Column("held", "key codes held, space separated"),
        Column("throttle", "analog throttle [0..1], empty for keyboard"),
        Column("brake", "analog brake [0..1], empty for keyboard"),
        Column("key_to_state_ms", "applied_unix_ms - client_ts_ms [ms] (clock offset included)"),
    ), _inputs_q, _inputs_rows),
    Table("tick_timing", "one row per tick: how late it ran", (
        *_TRIAL_KEY,
        Column("tick", "simulation tick"),
        Column("lateness_ms", "start minus deadline [ms]"),
        Column("work_ms", "time spent in the tick [ms]"),
        Column("missed_deadlines", "deadlines dropped just before this tick"),
    ), _timing_q),
    Table("responses", "one row per questionnaire answer or score", (
        *_SESSION_KEY,
        Column("trial_id", "trial the questionnaire follows (empty when none)"),
        Column("step_index", "protocol step"),
        Column("instrument", "instrument id"),
        Column("submitted_at_utc", "submission time, ISO 8601 UTC"),
        Column("kind", "answer or score"),
        Column("name", "item id, or score name: total, normalised, n_items, subscale:ID, subscale_normalised:ID"),
        Column("value", "answer or score value"),
    ), _responses_q, _responses_rows),
)}


def dictionary_rows() -> Iterator[tuple[str, str, str, str]]:
    """(table, table_description, column, column_description) for every export column."""
    for t in TABLES.values():
        for c in t.columns:
            yield t.name, t.description, c.name, c.description


def iter_rows(engine: Engine, name: str) -> Iterator[tuple]:
    """Header, then every row of table ``name`` (or of the dictionary)."""
    if name == DICTIONARY_NAME:
        yield ("table", "table_description", "column", "column_description")
        yield from dictionary_rows()
        return
    t = TABLES[name]
    yield tuple(c.name for c in t.columns)
    with engine.connect() as conn:
        result = conn.execution_options(stream_results=True, yield_per=CHUNK_ROWS).execute(t.query())
        for r in result:
            if t.rows is None:
                yield tuple(r)
            else:
                yield from t.rows(r)


def iter_csv(engine: Engine, name: str) -> Iterator[str]:
    """Table ``name`` as CSV text chunks."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for i, row in enumerate(iter_rows(engine, name)):
        w.writerow(["" if v is None else v for v in row])
        if i % 1000 == 999:
            yield buf.getvalue()
            buf.seek(0)
            buf.truncate()
    yield buf.getvalue()


def write_all(engine: Engine, out_dir: Path) -> dict[str, int]:
    """Write every table and ``dictionary.csv`` into ``out_dir``; returns data rows per file."""
    out_dir.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    for name in (*TABLES, DICTIONARY_NAME):
        n = -1  # the header is not a data row
        with (out_dir / f"{name}.csv").open("w", encoding="utf-8", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            for row in iter_rows(engine, name):
                w.writerow(["" if v is None else v for v in row])
                n += 1
        counts[name] = n
        logger.info("exported %s.csv: %d rows", name, n)
    return counts
