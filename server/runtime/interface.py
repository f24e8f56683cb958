"""The runtime ``Protocol``: what the routes and the manager use of a session runtime.

Two classes implement it: ``server.runtime.session.SessionRuntime`` (the loop
is a thread of this process) and ``server.workers.ProcessRuntime`` (the web
process's handle on a loop in a worker process).
"""

from __future__ import annotations

from typing import Any, Protocol, TypedDict

from questionnaires import Protocol as StudyProtocolModel
from questionnaires import Step
from server.runtime.input_path import InputMsg
from tgld.scenario import Scenario


class SessionSpec(TypedDict):
    """The ``SessionRuntime`` arguments that come from a session's database row (``RuntimeManager``)."""

    session_id: int
    token: str
    steps: list[Step]
    protocol: StudyProtocolModel
    gamma: float
    gamma_source: str
    gamma_scale: float | None
    gamma_refined: float | None
    attempts: dict[int, int]
    """Trials started so far at each drive step."""
    start_step: int
    phase: str | None
    """``trial_end`` to resume on the break screen; None for the step's own phase."""


class Runtime(Protocol):
    """A live session, wherever its loop runs. Every method is safe to call from any thread."""

    @property
    def session_id(self) -> int:
        """The session's database id."""

    @property
    def token(self) -> str:
        """The participant link's token."""

    @property
    def scenario(self) -> Scenario:
        """The scenario the session drives."""

    @property
    def phase(self) -> str:
        """The session's phase (``server.runtime.phases.PHASES``)."""

    @property
    def step_index(self) -> int:
        """The protocol step the session is at."""

    @property
    def version(self) -> int:
        """Bumped on every phase change."""

    @property
    def connections(self) -> int:
        """Participant connections open."""

    @property
    def dead(self) -> str | None:
        """Why the loop is gone when it ended without being stopped (a worker process crashed); else None."""

    def snapshot(self) -> dict[str, Any]:
        """What the participant page needs to know, as JSON-ready values; never waits for a tick."""

    def submit_input(self, msg: InputMsg) -> None:
        """Stamp an input message with its receive time and queue it for the next tick; never blocks."""

    def start(self) -> None:
        """Start the loop."""

    def connect(self) -> None:
        """A participant connection opened: start or resume the current trial (``RuntimeStoppedError`` if stopped)."""

    def disconnect(self) -> None:
        """A participant connection closed; returns without waiting for the loop."""

    def page_ready(self) -> None:
        """The participant's page has loaded its driving view."""

    def request_next(self) -> bool:
        """Continue from the break screen; False when not there."""

    def advance_to(self, index: int, *, gamma: float, gamma_source: str) -> None:
        """The API completed the questionnaire before step ``index``."""

    def steer(self, action: str, notice: str | None = None) -> str:
        """A researcher's steering (``SessionRuntime.steer``); the phase it leaves."""

    def flush(self) -> int:
        """Write the session's buffered rows now; the rows written."""

    def request_stop(self) -> None:
        """Ask the loop to stop without waiting (``stop`` waits); lets many runtimes stop side by side."""

    def stop(self, reason: str = "server shutdown") -> None:
        """Stop the loop (a running trial is marked interrupted with ``reason``), flush, release the view."""
