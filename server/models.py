"""SQLAlchemy 2.0 models of a study's database.

Types are kept portable (SQLite and PostgreSQL): JSON columns use the generic
``JSON`` type, times are stored as UTC ``DateTime`` for bookkeeping plus
float seconds or milliseconds where latency is measured. Sample-like tables
use 64-bit integer keys on PostgreSQL and SQLite's ``INTEGER PRIMARY KEY``.

Trial ids are UUID hex strings made by the session runtime, so that every
runtime write (the trial row, its samples, its status updates) can go
through the batched writer in order without a round trip for an id.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

BigId = BigInteger().with_variant(Integer(), "sqlite")
"""64-bit key on PostgreSQL; SQLite needs exactly INTEGER for its rowid alias."""

TRIAL_STATUSES = ("running", "paused", "interrupted", "completed", "timeout", "collision")
"""Every value of ``trials.status``."""


def utcnow() -> dt.datetime:
    """Timezone-aware now in UTC."""
    return dt.datetime.now(dt.UTC)


def as_utc(when: dt.datetime) -> dt.datetime:
    """A stored time with its UTC zone: SQLite hands a stored UTC time back without it."""
    return when if when.tzinfo is not None else when.replace(tzinfo=dt.UTC)


class Base(DeclarativeBase):
    """Declarative base of every table."""


COUNTERBALANCING_SCHEMES = ("ab_ba", "fixed")
"""Every value of ``studies.counterbalancing`` (``questionnaires.OrderSpec.scheme``)."""


class Study(Base):
    """A study: its sessions, the protocol they follow (a snapshot), its target N and counterbalancing."""

    __tablename__ = "studies"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(120), unique=True)
    is_demo: Mapped[bool] = mapped_column(Boolean, default=False)
    """A demo or test study (``tgld serve``'s ``demo``): flagged in the export and left out by default."""
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    description: Mapped[str] = mapped_column(Text, default="")
    target_n: Mapped[int | None] = mapped_column(Integer, nullable=True)
    """Participants the study means to complete; None when not set."""
    protocol_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    protocol_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    protocol_snapshot: Mapped[str | None] = mapped_column(Text, nullable=True)
    """``Protocol.model_dump_json()`` when the study was made; its new sessions follow it."""
    counterbalancing: Mapped[str | None] = mapped_column(String(16), nullable=True)
    """The snapshot's condition-order scheme (``COUNTERBALANCING_SCHEMES``)."""


class Participant(Base):
    """A participant, known only by the lab's code (no personal data here)."""

    __tablename__ = "participants"
    __table_args__ = (UniqueConstraint("study_id", "code"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"))
    code: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class SessionRow(Base):
    """One participant's visit: the link token, the protocol snapshot and its steps, and where they are.

    ``participant_index`` is the 0-based position of the session in its study
    (creation order); the counterbalanced ``condition_order`` (the block order,
    for example ``["tgld", "baseline"]``) follows from it. ``steps`` is the
    expanded page sequence of ``protocol_snapshot``; ``current_step`` indexes it.
    """

    __tablename__ = "sessions"
    __table_args__ = (
        UniqueConstraint("study_id", "participant_index", name="uq_sessions_study_participant_index"),
        UniqueConstraint("participant_id", name="uq_sessions_participant"),
    )
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token: Mapped[str] = mapped_column(String(64), unique=True, index=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"))
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"))
    condition_order: Mapped[list[str]] = mapped_column(JSON)
    gamma: Mapped[float] = mapped_column(Float)
    """The HV style factor in use now (for the next drive) [-]."""
    phase: Mapped[str] = mapped_column(String(32), default="created")
    current_step: Mapped[int] = mapped_column(Integer, default=0)
    participant_index: Mapped[int] = mapped_column(Integer)
    protocol_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    protocol_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    protocol_snapshot: Mapped[str | None] = mapped_column(Text, nullable=True)
    """``Protocol.model_dump_json()`` at creation; the session follows it even if the file changes."""
    steps: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON, nullable=True)
    """The expanded steps (``questionnaires.Step`` fields) of the snapshot for this participant index."""
    gamma_scale: Mapped[float | None] = mapped_column(Float, nullable=True)
    """gamma from the aggressive-driving scale [-]."""
    gamma_refined: Mapped[float | None] = mapped_column(Float, nullable=True)
    """gamma the style classifier read from the practice drive [-]."""
    gamma_source: Mapped[str] = mapped_column(String(16), default="default")
    """Where ``gamma`` comes from: default (before the scale), scale or practice."""
    style_label: Mapped[str | None] = mapped_column(String(32), nullable=True)
    """Style label of ``gamma`` (defensive, normal, aggressive)."""
    is_test: Mapped[bool] = mapped_column(Boolean, default=False)
    """A researcher's test session: marked in lists, and the only kind (with demo studies') that can be deleted."""
    step_started_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    """When the session arrived at ``current_step`` (the monitor's time on the step); None before 0004."""
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)


class Trial(Base):
    """One drive of one condition."""

    __tablename__ = "trials"
    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    index: Mapped[int] = mapped_column(Integer)
    condition: Mapped[str] = mapped_column(String(32))
    controller: Mapped[str] = mapped_column(String(32))
    gamma: Mapped[float] = mapped_column(Float)
    trust_model: Mapped[str] = mapped_column(String(32))
    seed: Mapped[int] = mapped_column(BigInteger)
    status: Mapped[str] = mapped_column(String(16))
    end_reason: Mapped[str | None] = mapped_column(String(64), nullable=True)
    started_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True))
    ended_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    sim_hz: Mapped[float] = mapped_column(Float)
    ticks: Mapped[int] = mapped_column(Integer, default=0)
    missed_deadlines: Mapped[int] = mapped_column(Integer, default=0)
    step_index: Mapped[int | None] = mapped_column(Integer, nullable=True)
    """Protocol step of this drive."""
    step_key: Mapped[str | None] = mapped_column(String(64), nullable=True)
    kind: Mapped[str | None] = mapped_column(String(16), nullable=True)
    """practice or trial."""
    block: Mapped[int | None] = mapped_column(Integer, nullable=True)
    trial_in_block: Mapped[int | None] = mapped_column(Integer, nullable=True)
    attempt: Mapped[int] = mapped_column(Integer, default=1)
    """1-based attempt at this step (an interrupted drive may be repeated)."""
    gamma_source: Mapped[str | None] = mapped_column(String(16), nullable=True)
    style_label: Mapped[str | None] = mapped_column(String(32), nullable=True)
    trust_score_normalised: Mapped[float | None] = mapped_column(Float, nullable=True)
    """Normalised score of the trust questionnaire that rates this drive [0, 1]."""
    trust_group: Mapped[str | None] = mapped_column(String(8), nullable=True)
    """high or low (the protocol's threshold on ``trust_score_normalised``)."""


class Sample(Base):
    """One vehicle's state at one tick."""

    __tablename__ = "samples"
    __table_args__ = (Index("ix_samples_trial_tick", "trial_id", "tick"),)
    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    trial_id: Mapped[str] = mapped_column(ForeignKey("trials.id"))
    tick: Mapped[int] = mapped_column(Integer)
    t_s: Mapped[float] = mapped_column(Float)
    vid: Mapped[str] = mapped_column(String(16))
    role: Mapped[str] = mapped_column(String(8))
    x_m: Mapped[float] = mapped_column(Float)
    y_m: Mapped[float] = mapped_column(Float)
    speed_mps: Mapped[float] = mapped_column(Float)
    accel_mps2: Mapped[float] = mapped_column(Float)
    jerk_mps3: Mapped[float] = mapped_column(Float)
    heading_rad: Mapped[float] = mapped_column(Float)
    lane: Mapped[int] = mapped_column(Integer)
    target_lane: Mapped[int] = mapped_column(Integer)
    blinker: Mapped[int] = mapped_column(Integer)


class Decision(Base):
    """One SV decision: the summary columns plus the long-format record rows."""

    __tablename__ = "decisions"
    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    trial_id: Mapped[str] = mapped_column(ForeignKey("trials.id"), index=True)
    tick: Mapped[int] = mapped_column(Integer)
    t_s: Mapped[float] = mapped_column(Float)
    p_j: Mapped[float] = mapped_column(Float)
    gamma: Mapped[float] = mapped_column(Float)
    controller: Mapped[str] = mapped_column(String(32))
    chosen_action: Mapped[str] = mapped_column(String(64))
    chosen_gap: Mapped[str] = mapped_column(String(64))
    accel_mps2: Mapped[float] = mapped_column(Float)
    lane_change: Mapped[bool] = mapped_column(Boolean)
    blinker: Mapped[int] = mapped_column(Integer)
    override: Mapped[str] = mapped_column(String(128))
    rows: Mapped[list[list[Any]]] = mapped_column(JSON)
    """Long-format rows of the record as [candidate_action, candidate_gap, quantity, value]."""


class InputMessage(Base):
    """One input message from the browser, as received, and the tick that applied it."""

    __tablename__ = "inputs"
    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    trial_id: Mapped[str | None] = mapped_column(ForeignKey("trials.id"), nullable=True, index=True)
    recv_unix_ms: Mapped[float] = mapped_column(Float)
    client_ts_ms: Mapped[float | None] = mapped_column(Float, nullable=True)
    connection_id: Mapped[str | None] = mapped_column(String(64), nullable=True, index=True)
    """The page load that sent it (migration 0006); ``seq`` is unique within it."""
    seq: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    held: Mapped[list[str]] = mapped_column(JSON)
    throttle: Mapped[float | None] = mapped_column(Float, nullable=True)
    brake: Mapped[float | None] = mapped_column(Float, nullable=True)
    applied_tick: Mapped[int | None] = mapped_column(Integer, nullable=True)
    applied_unix_ms: Mapped[float | None] = mapped_column(Float, nullable=True)
    raw: Mapped[str] = mapped_column(Text)


class EventRow(Base):
    """A trial event: the library's (start, blinker_on, merge_done, ...) and the runtime's (pause, resume, ...)."""

    __tablename__ = "events"
    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    trial_id: Mapped[str] = mapped_column(ForeignKey("trials.id"), index=True)
    tick: Mapped[int] = mapped_column(Integer)
    t_s: Mapped[float] = mapped_column(Float)
    kind: Mapped[str] = mapped_column(String(32))
    vid: Mapped[str | None] = mapped_column(String(16), nullable=True)
    detail: Mapped[str | None] = mapped_column(Text, nullable=True)
    unix_ms: Mapped[float] = mapped_column(Float)


class TickTiming(Base):
    """How late each tick started against its deadline."""

    __tablename__ = "tick_timing"
    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    trial_id: Mapped[str] = mapped_column(ForeignKey("trials.id"), index=True)
    tick: Mapped[int] = mapped_column(Integer)
    lateness_ms: Mapped[float] = mapped_column(Float)
    work_ms: Mapped[float] = mapped_column(Float)
    missed_deadlines: Mapped[int] = mapped_column(Integer)


class Response(Base):
    """A questionnaire submission for one step of a session (one per session and step)."""

    __tablename__ = "responses"
    __table_args__ = (UniqueConstraint("session_id", "step_index"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    trial_id: Mapped[str | None] = mapped_column(ForeignKey("trials.id"), nullable=True)
    step_index: Mapped[int] = mapped_column(Integer)
    instrument: Mapped[str] = mapped_column(String(64))
    answers: Mapped[dict[str, Any]] = mapped_column(JSON)
    scores: Mapped[dict[str, Any]] = mapped_column(JSON)
    """``questionnaires.Score.as_dict()`` (total, normalised, subscales); empty for unscored instruments."""
    instrument_version: Mapped[int | None] = mapped_column(Integer, nullable=True)
    step_key: Mapped[str | None] = mapped_column(String(64), nullable=True)
    submitted_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class TrialMetricsRow(Base):
    """The ``tgld.metrics.TrialMetrics`` of one trial, computed from its stored samples and events.

    ``metrics`` maps every ``TrialMetrics`` field to its value (JSON, so a new
    metric field needs no migration); non-finite floats are stored as the
    strings ``"nan"``, ``"inf"`` and ``"-inf"`` (PostgreSQL's JSON refuses them).
    """

    __tablename__ = "trial_metrics"
    trial_id: Mapped[str] = mapped_column(ForeignKey("trials.id"), primary_key=True)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON)
    final_p_j: Mapped[float | None] = mapped_column(Float, nullable=True)
    """p_j of the last SV decision at or before the merge (else before the end) [-]; None without decisions."""
    final_p_j_raw: Mapped[float | None] = mapped_column(Float, nullable=True)
    """The evidence e before calibration of that decision [-] (since trust round 6 e = (m + lambda u) / (1 + lambda),
    m in rounds 4-5); None when not recorded."""
    final_trust_evidence_mean: Mapped[float | None] = mapped_column(Float, nullable=True)
    """m of that raw p_j: the mean of eq. (15) over the interaction so far [-]; None when not recorded."""
    final_trust_steadiness: Mapped[float | None] = mapped_column(Float, nullable=True)
    """u of that raw p_j: the steadiness W0 / (W0 + W) of the HV's noise variance [-]; None when not recorded."""
    final_trust_updates: Mapped[int | None] = mapped_column(Integer, nullable=True)
    """n behind m: the interaction updates of the trust estimator so far; None when not recorded."""
    end_tick: Mapped[int] = mapped_column(Integer)
    """Last tick counted (the drive's end; the pull-over is not part of the trial)."""
    computed_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class AdminCredential(Base):
    """An admin login; only the scrypt hash of the password is kept."""

    __tablename__ = "admin_credentials"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(255))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class AdminSessionRow(Base):
    """A logged-in admin browser (``server.auth``): only the SHA-256 of its cookie value is kept."""

    __tablename__ = "admin_sessions"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    csrf_token: Mapped[str] = mapped_column(String(64))
    """Sent back by the page in ``X-CSRF-Token`` on every state-changing request."""
    username: Mapped[str] = mapped_column(String(64))
    client: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True))
    revoked_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    """Set by logout."""


class AdminApiToken(Base):
    """A bearer token an admin made for scripts (``server.auth``): only its SHA-256 is kept."""

    __tablename__ = "admin_api_tokens"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64))
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    """The token's first characters, shown in lists so a token can be recognised."""
    created_by: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    expires_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    last_used_at: Mapped[dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class WriterQuarantineRow(Base):
    """A queued write the batched writer could never store (``server.persistence``): kept here, not lost.

    The writer bisects a batch that keeps failing on a non-transient error (an integrity error, a value
    the driver cannot bind) and moves each row that fails on its own here, with its error, so the rest
    of the batch is written. ``row_json`` is the row (or an update's values) as JSON text; a value JSON
    has no form for (a time, a non-finite float) is kept as its ``repr``.
    """

    __tablename__ = "writer_quarantine"
    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    created_at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    table_name: Mapped[str] = mapped_column(String(64))
    operation: Mapped[str] = mapped_column(String(16))
    """``insert`` or ``update``."""
    row_pk: Mapped[str | None] = mapped_column(String(64), nullable=True)
    """The primary key an update targeted (None for an insert)."""
    row_json: Mapped[str] = mapped_column(Text)
    error: Mapped[str] = mapped_column(Text)


class AuditEntry(Base):
    """One researcher action on a study or a session: who, what, when (steering, links, deletions)."""

    __tablename__ = "audit_log"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(DateTime(timezone=True), default=utcnow, index=True)
    actor: Mapped[str] = mapped_column(String(64))
    """The admin's user name."""
    action: Mapped[str] = mapped_column(String(32))
    study_id: Mapped[int | None] = mapped_column(Integer, nullable=True, index=True)
    """Plain integers, not foreign keys: an entry outlives the session it names (a deleted test session)."""
    session_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    participant_code: Mapped[str | None] = mapped_column(String(64), nullable=True)
    trial_id: Mapped[str | None] = mapped_column(String(32), nullable=True)
    detail: Mapped[str] = mapped_column(Text, default="")
