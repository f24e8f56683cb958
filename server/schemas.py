"""Request and response bodies of the API."""

from __future__ import annotations

import datetime as dt

from pydantic import BaseModel, ConfigDict, Field


class SessionCreate(BaseModel):
    """A new session for a participant."""

    model_config = ConfigDict(extra="forbid")
    participant_code: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    study: str = Field(default="default", min_length=1, max_length=120)


class SessionCreated(BaseModel):
    """The created session and its participant link."""

    session_id: int
    token: str
    link: str
    url: str


class SessionPublic(BaseModel):
    """A session as the admin list shows it."""

    session_id: int
    participant_code: str
    study: str
    link: str
    phase: str
    current_step: int
    condition_order: list[str]
    gamma: float
    created_at: dt.datetime
    updated_at: dt.datetime
    active: bool


class ParticipantState(BaseModel):
    """What the participant page needs: where the session is and how to reach its view."""

    phase: str
    step_index: int
    n_trials: int
    trial_index: int | None
    trial_id: str | None
    condition: str | None
    t_s: float | None
    speed_mps: float | None
    viser_port: int | None
    connections: int
    version: int
    sim_hz: float


class InputMessage(BaseModel):
    """One input message from the page: the whole held-key set plus analog pedals."""

    model_config = ConfigDict(extra="ignore")
    type: str = Field(pattern="^input$")
    held: list[str] = Field(default_factory=list, max_length=32)
    throttle: float | None = Field(default=None, ge=0.0, le=1.0)
    brake: float | None = Field(default=None, ge=0.0, le=1.0)
    client_ts_ms: float | None = None
    seq: int | None = None


class NextResult(BaseModel):
    """The session after a continue action."""

    accepted: bool
    state: ParticipantState


class Health(BaseModel):
    """Liveness of the app."""

    status: str
    db_ok: bool
    active_sessions: int
    writer_pending_rows: int
    writer_rows_written: int
    writer_max_flush_ms: float
