"""The SELECTs of the export tables, their row builders, and the selection (``ExportFilter``)."""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeAlias

from sqlalchemy import Connection, Select, bindparam, select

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
from server.tidy import split_action, split_quantity
from server.trial_metrics import decode_value, metric_values

AnySelect: TypeAlias = Select[*tuple[Any, ...]]
"""A select of any row shape (SQLAlchemy 2.1 types a select's columns as a TypeVarTuple)."""

STYLE_CODES = {"defensive": "D", "normal": "N", "aggressive": "A"}
"""``style`` code of each style label (simulate's codes)."""
TRUST_GROUP_CODES = {"high": "H", "low": "L"}
"""``trust_group`` code of each stored trust group (simulate's codes)."""


@dataclass(frozen=True, slots=True)
class ExportFilter:
    """Which sessions an export holds."""

    study: str | None = None
    """Only this study (all studies when None)."""
    include_demo: bool = False
    """Keep demo studies (``studies.is_demo``) and test sessions (``sessions.is_test``)."""


@dataclass(slots=True)
class _Lookups:
    """Per-session facts some tables need besides their own row (loaded once per table)."""

    style_score: dict[int, float] = field(default_factory=dict)
    condition_code: dict[int, str] = field(default_factory=dict)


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
        TrialMetricsRow.final_trust_evidence_mean,
        TrialMetricsRow.final_trust_steadiness,
        TrialMetricsRow.final_trust_updates,
    ).outerjoin(TrialMetricsRow, TrialMetricsRow.trial_id == Trial.id)
    return q.order_by(SessionRow.id, Trial.index, Trial.started_at)


def _trials_rows(r: Any, lk: _Lookups) -> Iterable[tuple[Any, ...]]:
    study, code, sid, trial_id, trial_index, condition = r[:6]
    m = r._mapping
    style = STYLE_CODES.get(m["style_label"] or "", "")
    tg = TRUST_GROUP_CODES.get(m["trust_group"] or "", "")
    group = f"{style}-{tg}" if style and tg else ""
    metrics = m["metrics"]
    values = metric_values(metrics)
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
        m["final_trust_evidence_mean"],
        m["final_trust_steadiness"],
        m["final_trust_updates"],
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
        InputMessage.connection_id,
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
    client, applied = head[6], head[9]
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


def _apply_filter(q: AnySelect, f: ExportFilter) -> AnySelect:
    if f.study is not None:
        q = q.where(Study.name == f.study)
    if not f.include_demo:
        # Researchers' test sessions (issue 13) are left out with the demo studies.
        q = q.where(Study.is_demo.is_(False), SessionRow.is_test.is_(False))
    return q


def _lookups(conn: Connection, f: ExportFilter) -> _Lookups:
    """The style score and the condition-order code of every session (small: one row per session)."""
    from server.study import parse_protocol_snapshot

    lk = _Lookups()
    q = _apply_filter(
        _join_session(select(SessionRow.id, SessionRow.protocol_snapshot, SessionRow.condition_order), SessionRow.id), f
    )
    style_instrument: dict[int, str] = {}
    for sid, snapshot, order in conn.execute(q):
        if snapshot is None:
            continue
        protocol = parse_protocol_snapshot(snapshot)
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
