"""Request and response bodies of the API."""

from __future__ import annotations

import dataclasses
import datetime as dt
from dataclasses import asdict
from typing import Annotated, Any, Literal, Self, get_args, get_type_hints

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, TypeAdapter, create_model

from server.models import as_utc
from server.persistence import WriterHealth
from tgld.hv_input import DRIVING_KEYS

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
"""Participant codes and study names: ASCII letters, digits, ``_``, ``.`` and ``-``, starting with a letter or
a digit, so that no code or name can start a spreadsheet formula (``=``, ``+``, ``-``, ``@``) in an export."""


UtcDateTime = Annotated[dt.datetime, AfterValidator(as_utc)]
"""A time with its zone: SQLite hands stored UTC times back naive; they are sent as ISO 8601 with ``Z``."""

MAX_SQL_INT = 2**63 - 1
"""Largest value a 64-bit SQL integer column holds (SQLite's INTEGER, PostgreSQL's BIGINT)."""
MAX_STEP_INDEX = 10_000
"""Largest protocol step index a route accepts (a protocol has tens of steps)."""


class ErrorBody(BaseModel):
    """The body of every refusal (``HTTPException``): what went wrong, in words."""

    detail: str


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entries for the refusals ``codes`` (a router's or a route's)."""
    return {code: {"model": ErrorBody, "description": ERROR_DESCRIPTIONS[code]} for code in codes}


ERROR_DESCRIPTIONS: dict[int, str] = {
    401: "admin login required: the session cookie of /login, or Authorization: Bearer <API token>",
    403: "the admin session's CSRF token (X-CSRF-Token) is missing or wrong, or the request is cross-site",
    404: "no session has this token, or no such object",
    409: "the request does not fit the session's current phase",
    413: "the request body is larger than the route accepts",
    429: "too many failed logins from this address or for this user name; wait for Retry-After seconds",
    503: "the database did not store the change (read-only, full or unreachable); nothing was saved",
}
"""What each refusal of the API means."""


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
    created_at: UtcDateTime
    updated_at: UtcDateTime
    active: bool
    is_test: bool = False
    """A researcher's test session (issue 13): left out of the export and the tallies, and deletable."""
    study_id: int | None = None
    """The study's id: its page is ``/admin/studies/{study_id}``."""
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
    started_at: UtcDateTime
    ended_at: UtcDateTime | None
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


MAX_ANSWER_ITEMS = 200
"""Most answers one page may send (an instrument has tens of items)."""
MAX_ITEM_ID_CHARS = 128
"""Longest item id."""
MAX_ANSWER_CHARS = 4000
"""Longest text answer."""
MAX_ANSWER_NUMBER = 1e15
"""Largest magnitude of a numeric answer (the instruments' own ranges are far smaller; this keeps any number
the page sends exact in a float and storable in SQL)."""

AnswerValue = (
    bool
    | Annotated[int, Field(ge=-int(MAX_ANSWER_NUMBER), le=int(MAX_ANSWER_NUMBER))]
    | Annotated[float, Field(ge=-MAX_ANSWER_NUMBER, le=MAX_ANSWER_NUMBER, allow_inf_nan=False)]
    | Annotated[str, Field(max_length=MAX_ANSWER_CHARS)]
    | None
)
"""One answer as the page sends it; the instrument then checks it against the item (``questionnaires``)."""


class AnswersBody(BaseModel):
    """``POST /api/p/{token}/steps/{index}/answers``: the answers of one page, by item id."""

    model_config = ConfigDict(extra="ignore")
    answers: dict[Annotated[str, Field(max_length=MAX_ITEM_ID_CHARS)], AnswerValue] = Field(max_length=MAX_ANSWER_ITEMS)


ANSWERS_BODY: TypeAdapter[AnswersBody] = TypeAdapter(AnswersBody)
"""Parses the raw body (``validate_json``: bounded depth, no recursion error) into ``AnswersBody``."""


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
    throttle: float | None = Field(default=None, ge=0.0, le=1.0, allow_inf_nan=False)
    brake: float | None = Field(default=None, ge=0.0, le=1.0, allow_inf_nan=False)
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


HealthStatus = Literal[
    "ok", "db_unreachable", "worker_dead", "writer_dead", "writer_failing", "rows_quarantined", "worker_unresponsive"
]
"""``/healthz``'s ``status``: ``ok``, or the most serious problem (in this order; ``problems`` lists them all)."""


def record_fields(record: type) -> dict[str, Any]:
    """A dataclass record's fields as ``pydantic.create_model`` definitions: its types and defaults, in its order."""
    hints = get_type_hints(record)
    return {
        f.name: (hints[f.name], ... if f.default is dataclasses.MISSING else f.default)
        for f in dataclasses.fields(record)
    }


_WriterHealthFields = create_model("_WriterHealthFields", **record_fields(WriterHealth))
"""The fields of ``WriterHealth``, read off the record: a field added to it reaches ``/healthz`` and its schema."""


class WriterHealthPublic(_WriterHealthFields):
    """One batched writer's health (``server.persistence.WriterHealth``), as ``/healthz`` lists it per process:
    every field of the record (``_WriterHealthFields``) and ``ok``."""

    ok: bool
    """Alive, its last flush passed, nothing quarantined."""

    @classmethod
    def of(cls, h: WriterHealth, **extra: Any) -> Self:
        """The public form of ``h`` (with the fields a subclass adds, ``extra``)."""
        return cls(ok=h.ok, **asdict(h), **extra)


class WriterHealthOut(WriterHealthPublic):
    """One batched writer and whose it is: the web process's or a session worker's."""

    source: Literal["web", "worker"]
    session_id: int | None
    """The session whose worker owns this writer; None for the web process's."""
    pid: int | None


class WorkerOut(BaseModel):
    """One session worker process."""

    session_id: int
    pid: int | None
    alive: bool
    responsive: bool
    """Its last health report is recent (``server.workers.HEALTH_STALE_S``)."""
    health_age_s: float | None


class WorkerDeathOut(BaseModel):
    """A session worker that died lately (its trial was marked interrupted)."""

    session_id: int
    reason: str
    unix_s: float


class Health(BaseModel):
    """Liveness of the app: the database, every writer (web process and session workers) and every worker."""

    status: HealthStatus
    problems: list[str]
    """One sentence per problem; empty when ``status`` is ``ok``."""
    db_ok: bool
    active_sessions: int
    writers: list[WriterHealthOut]
    workers: list[WorkerOut]
    worker_deaths: list[WorkerDeathOut]
    """Workers that died in the last minute (``server.manager.DEATH_ALERT_S``)."""
    writer_pending_rows: int
    """Summed over every writer."""
    writer_rows_written: int
    """Summed over every writer (a stopped worker's rows are no longer counted)."""
    writer_max_flush_ms: float
    """The web process's writer."""
    refused_messages: int
    """Participant websocket messages refused since the start (malformed, unknown type, a key not allowed)."""
