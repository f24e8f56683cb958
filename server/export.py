"""The study dataset: tidy tables (one row per observation, SI units in the column names) as CSV and Parquet.

The same tables come from ``tgld export --out DIR`` (``--zip`` for one file)
and from ``GET /api/admin/export/{table}.csv`` and ``/api/admin/export.zip``.
Each table is a SELECT joined to the session, participant and study so that
every row stands alone. ``dictionary`` describes every column (type, unit in
the name, meaning).

One trials schema: ``trials`` uses the names and codes of ``tgld simulate``'s
``trials.csv`` (``participant`` code, ``style`` D/N/A, ``trust_group`` H/L,
``group`` D-H, the ``tgld.metrics`` columns, ``final_p_j``) and adds the
live study's own columns; it never renames one (docs/export.md).

Cells: text cells are guarded against spreadsheet formulas
(``server.tidy.guard_text``), times are ISO 8601 UTC with ``Z``, ids and
seeds that are not small integers are strings, and decisions are tidy
(``decisions``: one row per decision; ``decision_values``: one row per
quantity, the action and response labels split into their own columns).

Selection: ``ExportFilter`` keeps one study (``study``) and leaves out demo
studies (``studies.is_demo``) unless ``include_demo``. Every table streams:
rows are fetched ``CHUNK_ROWS`` at a time and written as they come.
"""

from __future__ import annotations

import ast
import csv
import datetime as dt
import inspect
import io
import json
import logging
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, TypeAlias

from sqlalchemy import Connection, Engine, Select, bindparam, select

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
    TrialMetricsRow,
)
from server.tidy import guard_text, iso_utc, split_action, split_quantity
from server.trial_metrics import METRIC_FIELDS, decode_value
from tgld.metrics import TrialMetrics

logger = logging.getLogger(__name__)

AnySelect: TypeAlias = Select[*tuple[Any, ...]]
"""A select of any row shape (SQLAlchemy 2.1 types a select's columns as a TypeVarTuple)."""

DICTIONARY_NAME = "dictionary"
"""Name of the data dictionary table."""
CHUNK_ROWS = 5000
"""Rows fetched per round trip."""
PARQUET_BATCH_ROWS = 16_384
"""Rows per Parquet row group."""
TYPES = ("string", "int", "float", "bool", "timestamp")
"""Column types of the dictionary: the Parquet type; in CSV a bool is 1/0 and a timestamp ISO 8601 UTC ``Z``."""
STYLE_CODES = {"defensive": "D", "normal": "N", "aggressive": "A"}
"""``style`` code of each style label (simulate's codes)."""
TRUST_GROUP_CODES = {"high": "H", "low": "L"}
"""``trust_group`` code of each stored trust group (simulate's codes)."""


@dataclass(frozen=True, slots=True)
class Column:
    """One export column: its name (with unit), meaning and type."""

    name: str
    description: str
    type: str = "string"
    """One of ``TYPES``."""


@dataclass(frozen=True, slots=True)
class ExportFilter:
    """Which sessions an export holds."""

    study: str | None = None
    """Only this study (all studies when None)."""
    include_demo: bool = False
    """Keep demo studies (``studies.is_demo``)."""


@dataclass(slots=True)
class _Lookups:
    """Per-session facts some tables need besides their own row (loaded once per table)."""

    style_score: dict[int, float] = field(default_factory=dict)
    condition_code: dict[int, str] = field(default_factory=dict)


RowFn = Callable[[Any, _Lookups], Iterable[tuple[Any, ...]]]


@dataclass(frozen=True, slots=True)
class Table:
    """One export table."""

    name: str
    description: str
    columns: tuple[Column, ...]
    query: Callable[[], AnySelect]
    rows: RowFn | None = None
    """Turns one result row into output rows (default: the row itself)."""
    keyed: bool = False
    """The query selects the trial id and the table's own columns only: the six ``_TRIAL_KEY`` columns come
    from one lookup of the trials (a join per sample row would cost more than the rest of the export)."""


def _field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string under each field), by field name."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    out: dict[str, str] = {}
    for a, b in zip(body, body[1:], strict=False):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(a.target, ast.Name)
            and isinstance(b, ast.Expr)
            and isinstance(b.value, ast.Constant)
            and isinstance(b.value.value, str)
        ):
            out[a.target.id] = " ".join(b.value.value.split())
    return out


def _metric_columns() -> tuple[Column, ...]:
    docs = _field_docs(TrialMetrics)
    kinds = {f: TrialMetrics.__dataclass_fields__[f].type for f in METRIC_FIELDS}
    types = {"float": "float", "bool": "bool", "str": "string", "int": "int"}
    return tuple(
        Column(
            f,
            f"{docs.get(f, f)} (tgld.metrics, computed from the stored samples and events)",
            types.get(str(kinds[f]), "float"),
        )
        for f in METRIC_FIELDS
    )


_KEY = (
    Column("study", "study name"),
    Column("participant", "participant code given by the lab"),
    Column("session_id", "session id", "int"),
)
_TRIAL_KEY = (
    *_KEY,
    Column("trial_id", "trial id (UUID hex)"),
    Column("trial_index", "position of the drive among the session's drives, practice included (0-based)", "int"),
    Column("condition", "condition of the trial (SV controller: tgld, baseline, gap_acceptance)"),
)


def _join_session(q: AnySelect, session_col: Any) -> AnySelect:
    if session_col is SessionRow.id:  # the sessions themselves
        q = q.select_from(SessionRow)
    else:
        q = q.join(SessionRow, SessionRow.id == session_col)
    return q.join(Participant, Participant.id == SessionRow.participant_id).join(Study, Study.id == SessionRow.study_id)


TRIAL_PARAM = "export_trial_id"
"""Bound parameter of the per-trial queries."""


def _per_trial(model: Any, *cols: Any, order: tuple[Any, ...] = ()) -> AnySelect:
    """The rows of one trial (``TRIAL_PARAM``), in an order its ``trial_id`` index gives without a sort."""
    return (
        select(model.trial_id, *cols).where(model.trial_id == bindparam(TRIAL_PARAM)).order_by(*(order or (model.id,)))
    )


def _trial_join(*cols: Any) -> AnySelect:
    q = select(Study.name, Participant.code, SessionRow.id, Trial.id, Trial.index, Trial.condition, *cols)
    return _join_session(q, Trial.session_id)


def _sessions_q() -> AnySelect:
    q = select(
        Study.name,
        Participant.code,
        SessionRow.id,
        SessionRow.participant_index,
        Study.is_demo,
        SessionRow.protocol_id,
        SessionRow.protocol_version,
        SessionRow.phase,
        SessionRow.current_step,
        SessionRow.gamma,
        SessionRow.gamma_scale,
        SessionRow.gamma_refined,
        SessionRow.gamma_source,
        SessionRow.style_label,
        SessionRow.condition_order,
        SessionRow.created_at,
        SessionRow.updated_at,
    )
    return _join_session(q, SessionRow.id).order_by(SessionRow.id)


def _sessions_rows(r: Any, lk: _Lookups) -> Iterable[tuple[Any, ...]]:
    *head, label, order, created, updated = r
    sid = head[2]
    yield (
        *head,
        STYLE_CODES.get(label or "", ""),
        label,
        lk.style_score.get(sid),
        lk.condition_code.get(sid, ""),
        "|".join(order or ()),
        created,
        updated,
    )


def _trials_q() -> AnySelect:
    q = _trial_join(
        SessionRow.participant_index,
        Study.is_demo,
        Trial.kind,
        Trial.block,
        Trial.trial_in_block,
        Trial.attempt,
        Trial.controller,
        Trial.gamma,
        Trial.gamma_source,
        Trial.style_label,
        Trial.trust_model,
        Trial.seed,
        Trial.status,
        Trial.end_reason,
        Trial.started_at,
        Trial.ended_at,
        Trial.sim_hz,
        Trial.ticks,
        Trial.missed_deadlines,
        Trial.step_index,
        Trial.step_key,
        Trial.trust_score_normalised,
        Trial.trust_group,
        TrialMetricsRow.metrics,
        TrialMetricsRow.final_p_j,
        TrialMetricsRow.final_p_j_raw,
    ).outerjoin(TrialMetricsRow, TrialMetricsRow.trial_id == Trial.id)
    return q.order_by(SessionRow.id, Trial.index, Trial.started_at)


def _trials_rows(r: Any, lk: _Lookups) -> Iterable[tuple[Any, ...]]:
    study, code, sid, trial_id, trial_index, condition = r[:6]
    m = r._mapping
    style = STYLE_CODES.get(m["style_label"] or "", "")
    tg = TRUST_GROUP_CODES.get(m["trust_group"] or "", "")
    group = f"{style}-{tg}" if style and tg else ""
    metrics = m["metrics"]
    values = {k: decode_value(metrics[k]) if metrics and k in metrics else None for k in METRIC_FIELDS}
    trial = m["trial_in_block"] - 1 if m["kind"] == "trial" and m["trial_in_block"] is not None else None
    yield (
        trial_id,
        code,
        trial,
        m["controller"],
        m["seed"],
        style,
        m["gamma"],
        lk.style_score.get(sid),
        m["trust_score_normalised"],
        tg,
        group,
        *values.values(),
        m["end_reason"],
        m["final_p_j"],
        m["final_p_j_raw"],
        metrics is not None,
        study,
        sid,
        m["participant_index"],
        m["is_demo"],
        condition,
        lk.condition_code.get(sid, ""),
        m["kind"],
        m["block"],
        m["trial_in_block"],
        m["attempt"],
        m["status"],
        m["step_index"],
        m["step_key"],
        trial_index,
        m["gamma_source"],
        m["style_label"],
        m["trust_model"],
        m["started_at"],
        m["ended_at"],
        m["sim_hz"],
        m["ticks"],
        m["missed_deadlines"],
    )


def _samples_q() -> AnySelect:
    return _per_trial(
        Sample,
        Sample.tick,
        Sample.t_s,
        Sample.vid,
        Sample.role,
        Sample.x_m,
        Sample.y_m,
        Sample.speed_mps,
        Sample.accel_mps2,
        Sample.jerk_mps3,
        Sample.heading_rad,
        Sample.lane,
        Sample.target_lane,
        Sample.blinker,
        order=(Sample.tick, Sample.id),
    )


def _decisions_q() -> AnySelect:
    return _per_trial(
        Decision,
        Decision.id,
        Decision.tick,
        Decision.t_s,
        Decision.controller,
        Decision.p_j,
        Decision.gamma,
        Decision.chosen_action,
        Decision.chosen_gap,
        Decision.accel_mps2,
        Decision.lane_change,
        Decision.blinker,
        Decision.override,
    )


def _decisions_rows(r: Any, lk: _Lookups) -> Iterable[tuple[Any, ...]]:
    *head, chosen, gap, accel, lane_change, blinker, override = r
    yield (*head, *split_action(chosen), gap, accel, int(lane_change), blinker, override)


def _decision_values_q() -> AnySelect:
    return _per_trial(Decision, Decision.id, Decision.tick, Decision.rows)


def _decision_values_rows(r: Any, lk: _Lookups) -> Iterable[tuple[Any, ...]]:
    *head, rows = r
    for candidate_action, candidate_gap, quantity, value in rows or ():
        if not quantity:  # the placeholder row of a record without quantities: the decision has its own row
            continue
        cand = split_action(candidate_action) if candidate_action else ("", None, None)
        yield (*head, *cand, candidate_gap, *split_quantity(quantity), decode_value(value))


def _events_q() -> AnySelect:
    return _per_trial(
        EventRow, EventRow.tick, EventRow.t_s, EventRow.kind, EventRow.vid, EventRow.detail, EventRow.unix_ms
    )


def _inputs_q() -> AnySelect:
    q = select(
        Study.name,
        Participant.code,
        SessionRow.id,
        InputMessage.trial_id,
        InputMessage.seq,
        InputMessage.client_ts_ms,
        InputMessage.recv_unix_ms,
        InputMessage.applied_tick,
        InputMessage.applied_unix_ms,
        InputMessage.held,
        InputMessage.throttle,
        InputMessage.brake,
    )
    return _join_session(q, InputMessage.session_id).order_by(InputMessage.id)


def _inputs_rows(r: Any, lk: _Lookups) -> Iterable[tuple[Any, ...]]:
    *head, held, throttle, brake = r
    client, applied = head[5], head[8]
    latency = applied - client if client is not None and applied is not None else None
    yield (*head, " ".join(held), throttle, brake, latency)


def _timing_q() -> AnySelect:
    return _per_trial(
        TickTiming, TickTiming.tick, TickTiming.lateness_ms, TickTiming.work_ms, TickTiming.missed_deadlines
    )


def _responses_q() -> AnySelect:
    q = select(
        Study.name,
        Participant.code,
        SessionRow.id,
        Response.trial_id,
        Response.step_index,
        Response.instrument,
        Response.submitted_at,
        Response.answers,
        Response.scores,
    )
    return _join_session(q, Response.session_id).order_by(Response.id)


def _responses_rows(r: Any, lk: _Lookups) -> Iterable[tuple[Any, ...]]:
    *head, answers, scores = r
    for item, value in (answers or {}).items():
        yield (*head, "answer", item, value if isinstance(value, int | float | str) else json.dumps(value))
    for name, value in _flat_scores(scores or {}):
        yield (*head, "score", name, value)


def _flat_scores(scores: Mapping[str, Any]) -> Iterator[tuple[str, Any]]:
    """total, normalised, n_items, then ``subscale:ID`` and ``subscale_normalised:ID``."""
    for name in ("total", "normalised", "n_items"):
        if name in scores:
            yield name, scores[name]
    for sub, value in (scores.get("subscales") or {}).items():
        yield f"subscale:{sub}", value
    for sub, value in (scores.get("subscales_normalised") or {}).items():
        yield f"subscale_normalised:{sub}", value


_STYLE_SCORE = Column(
    "style_score",
    "normalised score [0, 1] of the session's aggressive-driving scale "
    "(the protocol's style instrument); empty before it is answered",
    "float",
)
_CONDITION_ORDER = Column(
    "condition_order",
    "block order as a code: the letters A, B, ... name the protocol's "
    "block conditions in the protocol's order (AB: the first condition "
    "first); counterbalanced on participant_index",
)

TRIAL_COLUMNS: tuple[Column, ...] = (
    Column("trial_id", "trial id (UUID hex)"),
    Column("participant", "participant code given by the lab"),
    Column("trial", "index of the trial within its controller block, from 0 (empty for practice)", "int"),
    Column("controller", "SV controller (tgld, baseline, gap_acceptance, ...)"),
    Column("seed", "seed of the trial's random generator (a string: 63-bit seeds do not fit a double)"),
    Column("style", "D, N or A: the style of the gamma the drive used (defensive, normal, aggressive)"),
    Column("gamma", "HV style factor given to the controller and the trust model [-] (paper eq. 4)", "float"),
    _STYLE_SCORE,
    Column(
        "trust_score",
        "normalised Jian trust score [0, 1] of the questionnaire rating this trial; empty when none",
        "float",
    ),
    Column("trust_group", "H or L: trust_score >= the protocol's trust.threshold_normalised; empty when unrated"),
    Column("group", "{style}-{trust_group}, e.g. D-H; empty when either is empty"),
    *_metric_columns(),
    Column("end_reason", "library end reason (merged, timeout, collision) or why it was interrupted"),
    Column(
        "final_p_j",
        "p_j of the last SV decision at or before the merge (else before the end) [-] "
        "(the calibrated p_j the controller used, paper eq. 1)",
        "float",
    ),
    Column(
        "final_p_j_raw",
        "raw p_j (paper eq. 15, before calibration) of that decision [-]; empty when the controller does not record it",
        "float",
    ),
    Column("metrics_computed", "1 when the tgld.metrics columns were computed for this trial", "bool"),
    Column("study", "study name"),
    Column("session_id", "session id", "int"),
    Column("participant_index", "0-based position of the session in its study (creation order)", "int"),
    Column("demo", "1 for a demo or test study", "bool"),
    Column("condition", "condition of the drive's protocol step (the SV controller it names)"),
    _CONDITION_ORDER,
    Column("kind", "practice or trial"),
    Column("block", "1-based block (trials only)", "int"),
    Column("trial_in_block", "1-based trial number within the block", "int"),
    Column("attempt", "1-based attempt at this step (an interrupted drive may be repeated)", "int"),
    Column("status", "running, paused, interrupted, completed, timeout or collision"),
    Column("step_index", "protocol step of the drive", "int"),
    Column("step_key", "stable name of the step (practice:1, trial:b1:t2, ...)"),
    Column("trial_index", "position of the drive among the session's drives, practice included (0-based)", "int"),
    Column("gamma_source", "where gamma came from: default, scale or practice"),
    Column("style_label", "style label of gamma: defensive, normal or aggressive"),
    Column("trust_model", "online trust estimator (mc_lstm or constant)"),
    Column("started_at", "start, ISO 8601 UTC", "timestamp"),
    Column("ended_at", "end of the drive (before the pull-over), ISO 8601 UTC", "timestamp"),
    Column("sim_hz", "simulation rate [Hz]", "float"),
    Column("ticks", "simulation ticks run, pull-over included", "int"),
    Column("missed_deadlines", "tick deadlines dropped by the catch-up policy", "int"),
)
"""Columns of ``trials``: simulate's names first, then the live study's own."""

_DECISION_KEY = (
    *_TRIAL_KEY,
    Column("decision_id", "decision id (a string: a 64-bit key)"),
    Column("tick", "simulation tick of the decision", "int"),
)

TABLES: dict[str, Table] = {
    t.name: t
    for t in (
        Table(
            "sessions",
            "one row per session",
            (
                *_KEY,
                Column(
                    "participant_index",
                    "0-based position of the session in its study (creation order); the AB/BA order alternates on it",
                    "int",
                ),
                Column("demo", "1 for a demo or test study", "bool"),
                Column("protocol_id", "id of the protocol snapshot the session follows"),
                Column("protocol_version", "version of that protocol", "int"),
                Column(
                    "phase", "where the session is: questionnaire, ready, driving, paused, pull_over, trial_end, done"
                ),
                Column("current_step", "index of the current protocol step", "int"),
                Column("gamma", "HV driving-style factor in use for the next drives [-] (paper eq. 4)", "float"),
                Column("gamma_scale", "gamma from the aggressive-driving scale [-]", "float"),
                Column("gamma_refined", "gamma the style classifier read from the practice drive [-]", "float"),
                Column("gamma_source", "where gamma comes from: default, scale or practice"),
                Column("style", "D, N or A: the style of gamma"),
                Column("style_label", "style label of gamma: defensive, normal or aggressive"),
                _STYLE_SCORE,
                _CONDITION_ORDER,
                Column("conditions", "the blocks' conditions in order, separated by |"),
                Column("created_at", "creation time, ISO 8601 UTC", "timestamp"),
                Column("updated_at", "last change, ISO 8601 UTC", "timestamp"),
            ),
            _sessions_q,
            _sessions_rows,
        ),
        Table(
            "trials",
            "one row per drive (practice and trials; an interrupted drive and its repeat are two rows)",
            TRIAL_COLUMNS,
            _trials_q,
            _trials_rows,
        ),
        Table(
            "samples",
            "one row per vehicle per tick",
            (
                *_TRIAL_KEY,
                Column("tick", "simulation tick", "int"),
                Column("t_s", "simulation time [s]", "float"),
                Column("vid", "vehicle id"),
                Column("role", "sv, hv, av or lv"),
                Column("x_m", "longitudinal position of the centre [m]", "float"),
                Column("y_m", "lateral position of the centre, positive to the left [m]", "float"),
                Column("speed_mps", "speed [m/s]", "float"),
                Column("accel_mps2", "longitudinal acceleration [m/s^2]", "float"),
                Column("jerk_mps3", "longitudinal jerk [m/s^3]", "float"),
                Column("heading_rad", "heading relative to the road [rad]", "float"),
                Column("lane", "lane (0 ramp, 1 right, 2 left)", "int"),
                Column("target_lane", "lane being driven to", "int"),
                Column("blinker", "-1 right, 0 off, +1 left", "int"),
            ),
            _samples_q,
            keyed=True,
        ),
        Table(
            "decisions",
            "one row per SV decision",
            (
                *_DECISION_KEY,
                Column("t_s", "simulation time of the decision [s]", "float"),
                Column("controller", "SV controller"),
                Column("p_j", "trust estimate used [-] (paper eq. 1)", "float"),
                Column("gamma", "HV style factor used [-]", "float"),
                Column(
                    "chosen_action",
                    "kind of the action executed: game (an option of the game: see the next two "
                    "columns), or follow, approach, wait, merge, changing, abort",
                ),
                Column("chosen_option_accel_mps2", "acceleration of the chosen game option [m/s^2]", "float"),
                Column("chosen_option_lane", "lane choice of the chosen game option: keep or left"),
                Column("chosen_gap", "gap aimed for (leader|follower)"),
                Column("accel_mps2", "SV acceleration commanded [m/s^2]", "float"),
                Column("lane_change", "1 when this decision starts the lane change", "int"),
                Column("blinker", "SV blinker after the decision", "int"),
                Column("override", "why the safety layer overrode the game (empty when it did not)"),
            ),
            _decisions_q,
            _decisions_rows,
            keyed=True,
        ),
        Table(
            "decision_values",
            "one row per quantity of a decision (long format; join decisions on decision_id)",
            (
                *_DECISION_KEY,
                Column(
                    "candidate_action", "kind of the evaluated option (game, ...); empty for decision-level quantities"
                ),
                Column("candidate_option_accel_mps2", "acceleration of the evaluated game option [m/s^2]", "float"),
                Column("candidate_option_lane", "lane choice of the evaluated game option: keep or left"),
                Column("candidate_gap", "gap of the evaluated option"),
                Column(
                    "quantity",
                    "name of the quantity (p_fv: the predicted probability of the FV response in response_accel_mps2)",
                ),
                Column(
                    "response_accel_mps2",
                    "the FV response a response-distribution quantity is about [m/s^2]; empty for other quantities",
                    "float",
                ),
                Column("value", "value of the quantity", "float"),
            ),
            _decision_values_q,
            _decision_values_rows,
            keyed=True,
        ),
        Table(
            "events",
            "one row per trial event",
            (
                *_TRIAL_KEY,
                Column("tick", "simulation tick", "int"),
                Column("t_s", "simulation time [s]", "float"),
                Column(
                    "kind",
                    "start, blinker_on, lane_change_start, lane_change_abort, merge_done, collision, end, "
                    "pull_over, stopped, pause, resume, deadman_release, interrupt",
                ),
                Column("vid", "vehicle concerned (empty when none)"),
                Column("detail", "free text"),
                Column("unix_ms", "wall-clock time when recorded [ms since 1970-01-01 UTC]", "float"),
            ),
            _events_q,
            keyed=True,
        ),
        Table(
            "inputs",
            "one row per input message from the participant's browser",
            (
                *_KEY,
                Column("trial_id", "trial running when it arrived (empty between trials)"),
                Column("seq", "the page's sequence number", "int"),
                Column("client_ts_ms", "the page's timestamp [ms since 1970-01-01 UTC, browser clock]", "float"),
                Column("recv_unix_ms", "server receive time [ms since 1970-01-01 UTC]", "float"),
                Column(
                    "applied_tick", "first simulation tick that applied it (empty when no trial was stepping)", "int"
                ),
                Column("applied_unix_ms", "wall-clock start of that tick [ms since 1970-01-01 UTC]", "float"),
                Column("held", "key codes held, space separated"),
                Column("throttle", "analog throttle [0..1], empty for keyboard", "float"),
                Column("brake", "analog brake [0..1], empty for keyboard", "float"),
                Column("key_to_state_ms", "applied_unix_ms - client_ts_ms [ms] (clock offset included)", "float"),
            ),
            _inputs_q,
            _inputs_rows,
        ),
        Table(
            "tick_timing",
            "one row per tick: how late it ran",
            (
                *_TRIAL_KEY,
                Column("tick", "simulation tick", "int"),
                Column("lateness_ms", "start minus deadline [ms]", "float"),
                Column("work_ms", "time spent in the tick [ms]", "float"),
                Column("missed_deadlines", "deadlines dropped just before this tick", "int"),
            ),
            _timing_q,
            keyed=True,
        ),
        Table(
            "responses",
            "one row per questionnaire answer or score",
            (
                *_KEY,
                Column("trial_id", "trial the questionnaire follows (empty when none)"),
                Column("step_index", "protocol step", "int"),
                Column("instrument", "instrument id"),
                Column("submitted_at", "submission time, ISO 8601 UTC", "timestamp"),
                Column("kind", "answer or score"),
                Column(
                    "name", "item id, or score name: total, normalised, n_items, subscale:ID, subscale_normalised:ID"
                ),
                Column("value", "answer or score value (text: answers may be text)"),
            ),
            _responses_q,
            _responses_rows,
        ),
    )
}

DICTIONARY_COLUMNS = ("table", "table_description", "column", "type", "column_description")
"""Columns of the data dictionary (the same for the export and for ``tgld simulate``)."""


def dictionary_rows() -> Iterator[tuple[str, str, str, str, str]]:
    """(table, table_description, column, type, column_description) for every export column."""
    for t in TABLES.values():
        for c in t.columns:
            yield t.name, t.description, c.name, c.type, c.description


# -- reading ---------------------------------------------------------------------------------


def _apply_filter(q: AnySelect, f: ExportFilter) -> AnySelect:
    if f.study is not None:
        q = q.where(Study.name == f.study)
    if not f.include_demo:
        q = q.where(Study.is_demo.is_(False))
    return q


def _lookups(conn: Connection, f: ExportFilter) -> _Lookups:
    """The style score and the condition-order code of every session (small: one row per session)."""
    from server.study import _parse_snapshot

    lk = _Lookups()
    q = _apply_filter(
        _join_session(select(SessionRow.id, SessionRow.protocol_snapshot, SessionRow.condition_order), SessionRow.id), f
    )
    style_instrument: dict[int, str] = {}
    for sid, snapshot, order in conn.execute(q):
        if snapshot is None:
            continue
        protocol = _parse_snapshot(snapshot)
        style_instrument[sid] = protocol.style.instrument
        letters = {c: chr(ord("A") + i) for i, c in enumerate(dict.fromkeys(protocol.blocks.conditions))}
        lk.condition_code[sid] = "".join(letters.get(c, "?") for c in order or ())
    rq = _apply_filter(
        _join_session(select(Response.session_id, Response.instrument, Response.scores), Response.session_id), f
    ).where(Response.trial_id.is_(None))
    for sid, instrument, scores in conn.execute(rq):
        if instrument == style_instrument.get(sid) and scores and "normalised" in scores:
            lk.style_score[sid] = float(scores["normalised"])
    return lk


_CACHE_MAX = 100_000
"""Distinct values a text column's guard remembers (codes, ids and labels repeat on every row)."""


class _TextGuard(dict[Any, Any]):
    """Guarded text of each value seen (codes, ids and labels repeat on every row): a lookup per cell."""

    def __missing__(self, v: Any) -> Any:
        g = None if v is None else (guard_text(v) if isinstance(v, str) else str(v))
        if len(self) >= _CACHE_MAX:  # free text (event details, answers): do not remember everything
            self.clear()
        self[v] = g
        return g


def _text_column(values: Iterable[Any], cache: _TextGuard) -> list[Any]:
    """Guarded text cells; ids and seeds that are not strings become strings."""
    return list(map(cache.__getitem__, values))


def _column_cleaner(columns: tuple[Column, ...], fmt: str) -> Callable[[list[Any]], list[Any]]:
    """Cleans one batch given as columns: guard text, stringify ids and seeds, times, bools as 1/0 in CSV."""
    caches: dict[int, _TextGuard] = {i: _TextGuard() for i, c in enumerate(columns) if c.type == "string"}

    def stamp(v: Any) -> Any:
        if fmt == "csv":
            return iso_utc(v)
        return None if v is None else (v if v.tzinfo is not None else v.replace(tzinfo=dt.UTC))

    def flag(v: Any) -> Any:
        return None if v is None else (int(bool(v)) if fmt == "csv" else bool(v))

    per_cell: dict[int, Callable[[Any], Any]] = {}
    for i, c in enumerate(columns):
        if c.type == "timestamp":
            per_cell[i] = stamp
        elif c.type == "bool":
            per_cell[i] = flag

    def clean(cols: list[Any]) -> list[Any]:
        out = list(cols)
        for i, cache in caches.items():
            out[i] = _text_column(out[i], cache)
        for i, fn in per_cell.items():
            out[i] = [fn(v) for v in out[i]]
        return out

    return clean


def header(name: str) -> tuple[str, ...]:
    """Column names of table ``name`` (or of the dictionary)."""
    return DICTIONARY_COLUMNS if name == DICTIONARY_NAME else tuple(c.name for c in TABLES[name].columns)


def iter_batches(
    engine: Engine, name: str, f: ExportFilter = ExportFilter(), *, fmt: str = "csv"
) -> Iterator[list[Any]]:
    """Table ``name`` in batches of about ``CHUNK_ROWS`` rows, each as a list of columns, cleaned for ``fmt``
    (csv or parquet)."""
    if name == DICTIONARY_NAME:
        clean_d = _column_cleaner(tuple(Column(c, c) for c in DICTIONARY_COLUMNS), fmt)
        yield clean_d([list(c) for c in zip(*dictionary_rows(), strict=True)])
        return
    t = TABLES[name]
    n_key = len(_TRIAL_KEY) if t.keyed else 0
    # Keyed tables get their key columns cleaned once, in the lookup.
    clean = _column_cleaner(
        tuple(Column(c.name, c.description, "int") for c in t.columns[:n_key]) + t.columns[n_key:]
        if t.keyed and t.rows is None
        else t.columns,
        fmt,
    )
    with engine.connect() as conn:
        lk = _lookups(conn, f) if t.rows is not None else _Lookups()
        keys: dict[str, tuple[Any, ...]] = {}
        if t.keyed:
            # One query per trial, in the trials table's order: the trial_id index gives the rows in order,
            # where one query over every trial would sort the whole table first (time, and memory).
            keys = _trial_keys(conn, f, guarded=t.rows is None)
            parts: Iterator[Any] = (p for tid in keys for p in _trial_parts(conn, t.query(), tid, raw=t.rows is None))
        else:
            parts = (
                conn.execution_options(stream_results=True, yield_per=CHUNK_ROWS)
                .execute(_apply_filter(t.query(), f))
                .partitions()
            )
        for part in parts:
            if t.rows is None:
                cols = [list(c) for c in zip(*part, strict=True)]
                if t.keyed and cols:
                    cols = [list(c) for c in zip(*(keys[tid] for tid in cols[0]), strict=True)] + cols[1:]
            else:
                rows: Iterable[Any] = [(*keys[r[0]], *r[1:]) for r in part] if t.keyed else part
                cols = [list(c) for c in zip(*(o for r in rows for o in t.rows(r, lk)), strict=True)]
            if cols:
                yield clean(cols)


def _trial_parts(conn: Connection, q: AnySelect, trial_id: str, *, raw: bool) -> Iterator[Any]:
    """The rows of ``q`` for one trial in lists of ``CHUNK_ROWS``.

    ``raw``: straight from a DBAPI cursor (server-side on PostgreSQL), for
    queries of plain numbers and strings only (no type needs SQLAlchemy's
    result processing): building a ``Row`` per sample costs more than the
    database does. The statement is compiled by SQLAlchemy and its
    parameters are bound by the driver, as for any other query.
    """
    if not raw:
        yield from (
            conn.execution_options(stream_results=True, yield_per=CHUNK_ROWS)
            .execute(q, {TRIAL_PARAM: trial_id})
            .partitions()
        )
        return
    compiled = q.compile(dialect=conn.dialect)
    params = compiled.construct_params({TRIAL_PARAM: trial_id})
    bound: Any = [params[k] for k in compiled.positiontup or ()] if compiled.positional else params
    driver = conn.connection.driver_connection
    assert driver is not None
    cur = driver.cursor(name="tgld_export") if conn.dialect.name == "postgresql" else driver.cursor()
    try:
        cur.execute(compiled.string, bound)
        while part := cur.fetchmany(CHUNK_ROWS):
            yield part
    finally:
        cur.close()


def _trial_keys(conn: Connection, f: ExportFilter, *, guarded: bool) -> dict[str, tuple[Any, ...]]:
    """The ``_TRIAL_KEY`` values of every selected trial, by trial id (``guarded``: cleaned as text cells)."""
    out: dict[str, tuple[Any, ...]] = {}
    for r in conn.execute(_apply_filter(_trial_join(), f).order_by(SessionRow.id, Trial.index, Trial.started_at)):
        vals = tuple(r)
        if guarded:
            vals = tuple(
                v if c.type != "string" or v is None else guard_text(str(v))
                for c, v in zip(_TRIAL_KEY, vals, strict=True)
            )
        out[r[3]] = vals
    return out


def iter_rows(
    engine: Engine, name: str, f: ExportFilter = ExportFilter(), *, fmt: str = "csv"
) -> Iterator[tuple[Any, ...]]:
    """Header, then every row of table ``name`` (or of the dictionary), cleaned for ``fmt``."""
    yield header(name)
    for cols in iter_batches(engine, name, f, fmt=fmt):
        yield from zip(*cols, strict=True)


def _arrow_schema(name: str, fmt: str = "parquet") -> Any:
    """The Arrow schema of table ``name``; for CSV, bools are 1/0 integers and times ISO strings."""
    import pyarrow as pa

    types = {
        "string": pa.string(),
        "int": pa.int64(),
        "float": pa.float64(),
        "bool": pa.bool_(),
        "timestamp": pa.timestamp("us", tz="UTC"),
    }
    if fmt == "csv":
        types |= {"bool": pa.int64(), "timestamp": pa.string()}
    cols = (Column(c, c) for c in DICTIONARY_COLUMNS) if name == DICTIONARY_NAME else TABLES[name].columns
    return pa.schema([pa.field(c.name, types[c.type]) for c in cols])


def _record_batch(cols: list[Any], schema: Any) -> Any:
    import pyarrow as pa

    return pa.RecordBatch.from_arrays(
        [pa.array(c, type=fld.type) for c, fld in zip(cols, schema, strict=True)], schema=schema
    )


def iter_csv_bytes(engine: Engine, name: str, f: ExportFilter = ExportFilter()) -> Iterator[bytes]:
    """Table ``name`` as UTF-8 CSV chunks, one per batch (``_csv_chunks`` without the row counts)."""
    for chunk, _n in _csv_chunks(engine, name, f):
        yield chunk


def _csv_chunks(engine: Engine, name: str, f: ExportFilter) -> Iterator[tuple[bytes, int]]:
    """Table ``name`` as (UTF-8 CSV chunk, data rows in it), one per batch, the header first.

    Arrow's C++ CSV writer formats the cells (shortest round-trip floats,
    ``inf``/``nan``, an empty cell for a missing value, text in quotes): a
    fifth less CPU than ``csv.writer`` on a million samples. The header is
    written by ``csv``, unquoted.
    """
    import pyarrow.csv as pacsv

    head = io.StringIO()
    csv.writer(head, lineterminator="\n").writerow(header(name))
    yield head.getvalue().encode("utf-8"), 0
    schema = _arrow_schema(name, "csv")
    pipe = _Pipe()
    with pacsv.CSVWriter(pipe, schema, write_options=pacsv.WriteOptions(include_header=False)) as w:
        for cols in iter_batches(engine, name, f):
            w.write_batch(_record_batch(cols, schema))
            yield pipe.drain(), len(cols[0])
    yield pipe.drain(), 0


def iter_csv(engine: Engine, name: str, f: ExportFilter = ExportFilter()) -> Iterator[str]:
    """Table ``name`` as CSV text chunks (``iter_csv_bytes`` decoded)."""
    for chunk in iter_csv_bytes(engine, name, f):
        yield chunk.decode("utf-8")


def write_parquet(engine: Engine, name: str, sink: IO[bytes] | io.RawIOBase, f: ExportFilter = ExportFilter()) -> int:
    """Table ``name`` as Parquet into ``sink`` (row groups of about ``PARQUET_BATCH_ROWS``); returns the rows."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = _arrow_schema(name)
    n = 0
    pending: list[Any] = []
    pending_rows = 0
    with pq.ParquetWriter(sink, schema) as w:
        for cols in iter_batches(engine, name, f, fmt="parquet"):
            batch = _record_batch(cols, schema)
            pending.append(batch)
            pending_rows += batch.num_rows
            if pending_rows >= PARQUET_BATCH_ROWS:
                w.write_table(pa.Table.from_batches(pending, schema=schema))
                n += pending_rows
                pending, pending_rows = [], 0
        if pending or n == 0:
            w.write_table(pa.Table.from_batches(pending, schema=schema))
            n += pending_rows
    return n


# -- writing ---------------------------------------------------------------------------------


def table_names() -> tuple[str, ...]:
    """Every table of an export, the dictionary last."""
    return (*TABLES, DICTIONARY_NAME)


def write_all(
    engine: Engine, out_dir: Path, f: ExportFilter = ExportFilter(), *, parquet: bool = True
) -> dict[str, int]:
    """Write every table as CSV (and Parquet) into ``out_dir``; returns data rows per table."""
    out_dir.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    for name in table_names():
        n = 0
        with (out_dir / f"{name}.csv").open("wb") as fh:
            for chunk, rows in _csv_chunks(engine, name, f):
                fh.write(chunk)
                n += rows
        if parquet:
            with (out_dir / f"{name}.parquet").open("wb") as fh:
                write_parquet(engine, name, fh, f)
        counts[name] = n
        logger.info("exported %s: %d rows", name, n)
    return counts


class _Pipe(io.RawIOBase):
    """An unseekable sink that hands out what was written so far (``zipfile`` streams into it)."""

    def __init__(self) -> None:
        self._chunks: list[bytes] = []
        self._pos = 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        data = bytes(b)
        self._chunks.append(data)
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def drain(self) -> bytes:
        out = b"".join(self._chunks)
        self._chunks = []
        return out


README_NAME = "README.txt"


def _readme(f: ExportFilter) -> str:
    scope = f"study {f.study}" if f.study is not None else "every study"
    demo = "demo studies included" if f.include_demo else "demo studies left out"
    return (
        f"TGLD Lab export of {scope} ({demo}), made {iso_utc(dt.datetime.now(dt.UTC))}.\n"
        "Every table is here as CSV and as Parquet; dictionary.csv describes every column.\n"
        "pandas:  pd.read_parquet('trials.parquet')   or   pd.read_csv('trials.csv', dtype={'seed': str})\n"
        "R:       arrow::read_parquet('trials.parquet')   or   read.csv('trials.csv', colClasses=c(seed='character'))\n"
    )


def iter_zip(engine: Engine, f: ExportFilter = ExportFilter(), *, parquet: bool = True) -> Iterator[bytes]:
    """The whole export as one zip (every table as CSV and Parquet, the dictionary, a README), streamed."""
    pipe = _Pipe()
    with zipfile.ZipFile(pipe, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(README_NAME, _readme(f))
        yield pipe.drain()
        for name in table_names():
            with zf.open(f"{name}.csv", "w", force_zip64=True) as member:
                for chunk in iter_csv_bytes(engine, name, f):
                    member.write(chunk)
                    out = pipe.drain()
                    if out:
                        yield out
            if parquet:
                with zf.open(f"{name}.parquet", "w", force_zip64=True) as member:
                    write_parquet(engine, name, _Tell(member), f)
                yield pipe.drain()
    yield pipe.drain()


class _Tell(io.RawIOBase):
    """A zip member that counts what was written (pyarrow asks where it is) and passes it on."""

    def __init__(self, member: IO[bytes]) -> None:
        self._member = member
        self._n = 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        n = self._member.write(bytes(b))
        self._n += n
        return n

    def tell(self) -> int:
        return self._n


def write_zip(engine: Engine, path: Path, f: ExportFilter = ExportFilter(), *, parquet: bool = True) -> int:
    """Write ``iter_zip`` to ``path``; returns its size in bytes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with path.open("wb") as fh:
        for chunk in iter_zip(engine, f, parquet=parquet):
            fh.write(chunk)
            n += len(chunk)
    return n


# -- the data dictionary of ``tgld simulate`` ---------------------------------------------------

SIMULATE_TABLES = {
    "trials": "one row per simulated trial",
    "samples": "one row per vehicle per sampled tick (every --sample-every-th tick)",
    "decisions": "one row per quantity of each SV decision (long format)",
    "events": "one row per trial event",
}
"""The CSV tables ``tgld simulate`` writes, and what one of their rows is."""
SIMULATE_ONLY = frozenset({"participant_index", "trust_latent", "ticks"})
"""``trials`` columns of ``tgld simulate`` that the live export need not have (contracts: simulate only)."""

_SIM_COLUMNS: dict[tuple[str, str], Column] = {
    (t, c.name): c
    for t, cs in {
        "trials": (
            Column("trial_id", "trial number in the run, from 0 (design order)"),
            Column("participant_index", "0-based index of the synthetic participant", "int"),
            Column(
                "trust_latent",
                "latent trust of the synthetic participant in this trial (ground truth; a live "
                "study has only the questionnaire) [-]",
                "float",
            ),
            Column("trust_group", "H or L: high or low trust of this trial against the threshold (tgld.study)"),
            Column(
                "seed",
                "study seed (--seed); each trial's generators are seeded from (seed, participant_index, "
                "trial) only, so the controllers are paired",
            ),
            Column("ticks", "simulation ticks of the trial", "int"),
            Column("final_p_j", "trust estimate at the merge (else at the end) [-] (paper eq. 1)", "float"),
        ),
        "samples": (Column("trial_id", "trial number (trials.trial_id)"),),
        "events": (Column("trial_id", "trial number (trials.trial_id)"),),
        "decisions": (
            Column("trial_id", "trial number (trials.trial_id)"),
            Column(
                "chosen_action",
                "action executed: a game option a=<acceleration m/s^2>,c=<keep|left>, or follow, "
                "approach, wait, merge, changing, abort (server.tidy.split_action splits it)",
            ),
            Column(
                "candidate_action",
                "evaluated option, labelled like chosen_action (empty for decision-level quantities)",
            ),
            Column(
                "quantity",
                "name of the quantity; p_fv_a=<r> is the predicted probability of the FV response r "
                "[m/s^2] (server.tidy.split_quantity splits it)",
            ),
        ),
    }.items()
    for c in cs
}


def simulate_column(table: str, column: str) -> Column | None:
    """The dictionary entry of a ``tgld simulate`` column: its own, else the export's of the same name."""
    if (table, column) in _SIM_COLUMNS:
        return _SIM_COLUMNS[(table, column)]
    sources = {
        "trials": ("trials",),
        "samples": ("samples",),
        "events": ("events",),
        "decisions": ("decisions", "decision_values"),
    }.get(table, ())
    for src in sources:
        for c in TABLES[src].columns:
            if c.name == column:
                return c
    return None


def write_simulate_dictionary(out_dir: Path) -> list[tuple[str, str]]:
    """Write ``dictionary.csv`` (the export's format) for the ``tgld simulate`` tables found in ``out_dir``.

    Reads each table's header, so it describes the columns as written.
    Returns the (table, column) pairs it has no description for (each is
    logged; the test suite keeps this empty).
    """
    missing: list[tuple[str, str]] = []
    with (out_dir / f"{DICTIONARY_NAME}.csv").open("w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(DICTIONARY_COLUMNS)
        for table, desc in SIMULATE_TABLES.items():
            path = out_dir / f"{table}.csv"
            if not path.exists():
                continue
            with path.open(encoding="utf-8", newline="") as t:
                cols = next(csv.reader(t), [])
            for name in cols:
                c = simulate_column(table, name)
                if c is None:
                    logger.warning("dictionary: no description of %s.%s (add it to server.export)", table, name)
                    missing.append((table, name))
                    c = Column(name, "", "string")
                w.writerow([guard_text(v) for v in (table, desc, name, c.type, c.description)])
    return missing
