"""Request and response bodies of the study routes (``server.api.studies``)."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from server.monitor import MonitorRecord
from server.schemas import NAME_PATTERN


class StudyCreate(BaseModel):
    """A new study; it snapshots the protocol the server runs now."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=120, pattern=NAME_PATTERN)
    description: str = Field(default="", max_length=4000)
    target_n: int | None = Field(default=None, ge=1, le=100000)
    is_demo: bool = False
    """A demo or test study: left out of the export by default; its sessions can be deleted."""


class ConditionTallyPublic(BaseModel):
    """Sessions and completed participants of one condition order."""

    condition_order: list[str]
    sessions: int
    completed: int


class StudyPublic(BaseModel):
    """A study as the study list shows it."""

    study_id: int
    name: str
    description: str
    target_n: int | None
    is_demo: bool
    protocol_id: str | None
    protocol_version: int | None
    counterbalancing: str | None
    sessions: int
    completed: int
    created_at: dt.datetime


class StudyDetail(StudyPublic):
    """A study with its tally per condition order."""

    conditions: list[str]
    """The protocol's conditions (SV controllers) in their listed order."""
    tallies: list[ConditionTallyPublic]


class BulkCreate(BaseModel):
    """Sessions in bulk: ``count`` codes from ``pattern`` (``P{n:03d}``) from ``start``, or a pasted ``codes`` list."""

    model_config = ConfigDict(extra="forbid")
    pattern: str | None = Field(default=None, min_length=1, max_length=64)
    count: int | None = Field(default=None, ge=1, le=500)
    start: int = Field(default=1, ge=0, le=10**9)
    codes: str | None = Field(default=None, max_length=100_000)
    """One code per line (or separated by commas, semicolons or spaces)."""
    is_test: bool = False
    """Test sessions: marked as such, and deletable."""


class SessionLink(BaseModel):
    """A session's participant link."""

    session_id: int
    participant_code: str
    participant_index: int
    condition_order: list[str]
    is_test: bool
    link: str
    url: str


class BulkCreated(BaseModel):
    """The sessions a bulk request made, in code order."""

    study_id: int
    sessions: list[SessionLink]


class SteerRequest(BaseModel):
    """A steering action on a session's current drive, or closing the session."""

    model_config = ConfigDict(extra="forbid")
    action: Literal["interrupt", "repeat", "skip", "close"]


class SteerResult(BaseModel):
    """The session's phase after a steering action."""

    session_id: int
    action: str
    phase: str


class Deleted(BaseModel):
    """A deleted test session."""

    session_id: int
    participant_code: str


@dataclass(frozen=True, slots=True)
class MonitorSession(MonitorRecord):
    """One session's line of the live monitor: ``server.monitor.MonitorRecord`` and where to open it.

    A dataclass extending the record rather than a model repeating its fields: pydantic validates and
    serialises it as a field of ``Monitor`` like a model."""

    link: str
    preview: str
    """The participant page in read-only preview (it never connects as the participant)."""
    viser_port: int | None


class Monitor(BaseModel):
    """A study's live monitor."""

    study_id: int
    at: dt.datetime
    sessions: list[MonitorSession]
    alerts: list[str]
    """Alerts that concern every session (the web process's database writer)."""
    tallies: list[ConditionTallyPublic]
    target_n: int | None
    completed: int


class AuditPublic(BaseModel):
    """One audit-log entry."""

    at: dt.datetime
    actor: str
    action: str
    session_id: int | None
    participant_code: str | None
    trial_id: str | None
    detail: str
