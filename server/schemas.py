"""Request and response bodies of the API."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from tgld.hv_input import DRIVING_KEYS

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
"""Participant codes and study names: ASCII letters, digits, ``_``, ``.`` and ``-``, starting with a letter or
a digit, so that no code or name can start a spreadsheet formula (``=``, ``+``, ``-``, ``@``) in an export."""


class SessionCreate(BaseModel):
    """A new session for a participant."""

    model_config = ConfigDict(extra="forbid")
    participant_code: str = Field(min_length=1, max_length=64, pattern=NAME_PATTERN)
    study: str = Field(default="default", min_length=1, max_length=120, pattern=NAME_PATTERN)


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
    """Block order of the conditions (counterbalanced on ``participant_index``)."""
    gamma: float
    participant_index: int
    protocol_id: str | None
    protocol_version: int | None
    gamma_scale: float | None
    gamma_refined: float | None
    gamma_source: str
    style_label: str | None
    created_at: dt.datetime
    updated_at: dt.datetime
    active: bool
    viser_port: int | None = None
    """The live session's viser view, to watch it (``/viser-client/?websocket=ws://HOST:PORT``)."""


class TrialPublic(BaseModel):
    """A trial as the admin page lists it (researchers see the condition; participants never do)."""

    trial_id: str
    index: int
    kind: str | None
    step_key: str | None
    attempt: int
    condition: str
    gamma: float
    status: str
    end_reason: str | None
    started_at: dt.datetime
    ended_at: dt.datetime | None
    ticks: int
    missed_deadlines: int
    trust_score_normalised: float | None
    trust_group: str | None


class ReplayStarted(BaseModel):
    """A replay of a stored trial, in the viser view at ``viser_port``."""

    trial_id: str
    viser_port: int
    frames: int
    duration_s: float
    label: str


class ExportTables(BaseModel):
    """The export tables, each at ``/api/admin/export/{name}.csv``."""

    tables: dict[str, str]
    """Name -> what one row is."""


class ParticipantState(BaseModel):
    """What the participant page needs: where the session is and how to reach its view.

    Blinded: nothing here names the condition (SV controller) of a drive.
    """

    phase: str
    step_index: int
    n_steps: int
    step_kind: str
    drive_label: str | None
    n_trials: int
    trial_index: int | None
    trial_id: str | None
    attempt: int | None
    t_s: float | None
    speed_mps: float | None
    viser_port: int | None
    connections: int
    version: int
    sim_hz: float
    message: str = ""
    collision: bool = False
    """The drive has just ended in a collision (the cars come to rest)."""
    ended_label: str | None = None
    """On the break screen: the drive that has just ended ("Practice drive", "Drive 2 of 6")."""
    ended_outcome: str | None = None
    """How it ended: ``completed``, ``timeout``, ``collision`` or ``interrupted``."""
    repeat: bool = False
    """The next drive runs the drive that just ended again (the protocol's policy)."""


class StepPublic(BaseModel):
    """One page of the session as the participant page renders it (no condition: blinded)."""

    index: int
    n_steps: int
    kind: str
    key: str
    instrument: dict | None
    """The instrument definition (items, scale and anchors, types) for consent and questionnaire pages."""
    message: str | None
    """The end page's text."""
    drive_label: str | None
    """"Practice drive" or "Drive k of N" on drive pages."""


class AnswersSubmitted(BaseModel):
    """A stored questionnaire response (the same body for a repeated submission)."""

    response_id: int
    step_index: int
    instrument: str
    submitted_at: str
    next_step_index: int


KeyCode = Literal["ArrowUp", "KeyW", "ArrowDown", "KeyS", "ArrowLeft", "KeyA", "ArrowRight", "KeyD"]
"""The ``KeyboardEvent.code`` values an input message may hold: the driving keys of ``tgld.hv_input``."""
assert frozenset(get_args(KeyCode)) == DRIVING_KEYS, "the allow-list must be the library's driving keys"
MAX_SEQ = 2**53
"""Largest sequence number (a JavaScript number's exact integers)."""
MAX_EPOCH_MS = 2.0**53
"""Largest client timestamp (epoch ms; a JavaScript number's exact integers)."""
MAX_HELD_KEYS = len(get_args(KeyCode))
"""An input message holds each allowed key at most once."""
MAX_PING_DATA_CHARS = 64
"""Longest ping payload echoed back."""


class InputMessage(BaseModel):
    """``input``: the whole held-key set plus analog pedals, sent on every change and as a 10 Hz heartbeat."""

    model_config = ConfigDict(extra="ignore")
    type: Literal["input"]
    held: list[KeyCode] = Field(default_factory=list, max_length=MAX_HELD_KEYS)
    throttle: float | None = Field(default=None, ge=0.0, le=1.0)
    brake: float | None = Field(default=None, ge=0.0, le=1.0)
    client_ts_ms: float | None = Field(default=None, ge=0.0, le=MAX_EPOCH_MS, allow_inf_nan=False)
    seq: int | None = Field(default=None, ge=0, le=MAX_SEQ)


class ReadyMessage(BaseModel):
    """``ready``: the page's driving view has loaded."""

    model_config = ConfigDict(extra="ignore")
    type: Literal["ready"]


class NextMessage(BaseModel):
    """``next``: continue from the break screen between two drives."""

    model_config = ConfigDict(extra="ignore")
    type: Literal["next"]


class PingMessage(BaseModel):
    """``ping``: answered with a ``pong`` carrying ``data``, after every earlier message is handled."""

    model_config = ConfigDict(extra="ignore")
    type: Literal["ping"]
    data: str | None = Field(default=None, max_length=MAX_PING_DATA_CHARS)


ClientMessage = Annotated[InputMessage | ReadyMessage | NextMessage | PingMessage, Field(discriminator="type")]
"""Every message a participant page sends over its websocket."""
CLIENT_MESSAGE: TypeAdapter[InputMessage | ReadyMessage | NextMessage | PingMessage] = TypeAdapter(ClientMessage)
"""Parses one websocket text frame (``validate_json``) into its message."""
MESSAGE_TYPES: tuple[str, ...] = tuple(
    get_args(m.model_fields["type"].annotation)[0] for m in (InputMessage, ReadyMessage, NextMessage, PingMessage)
)
"""The ``type`` of each message of ``ClientMessage``."""


class Health(BaseModel):
    """Liveness of the app."""

    status: str
    db_ok: bool
    active_sessions: int
    writer_pending_rows: int
    writer_rows_written: int
    writer_max_flush_ms: float
    refused_messages: int
    """Participant websocket messages refused since the start (malformed, unknown type, a key not allowed)."""
