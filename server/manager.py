"""The registry of active session runtimes: loads a session on its first connection, stops all at shutdown."""

from __future__ import annotations

import inspect
import logging
import threading
from collections.abc import Callable

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from server import crud
from server.clock import Clock
from server.models import EventRow, SessionRow, Trial, utcnow
from server.persistence import BatchWriter
from server.runtime import PHASES, RuntimeParams, SessionRuntime, TrustFactory, View, ViewFactory
from tgld.scenario import Scenario

logger = logging.getLogger(__name__)

PHASE_MESSAGES = {
    "ready": "Connecting to your car…",
    "driving": "Drive as you normally would. Up/W: throttle, Down/S: brake, Left/Right or A/D: change lane.",
    "paused": "Paused: the connection was lost. The drive resumes when you reconnect.",
    "pull_over": "This drive is over. Your car pulls over and stops.",
    "trial_end": "Thank you. Take a short break if you like, then continue.",
    "done": "All drives are done. Thank you for taking part!",
}
"""Short instruction shown for each phase."""
assert set(PHASE_MESSAGES) == set(PHASES)


def make_view_factory(host: str, port_base: int) -> ViewFactory | None:
    """A factory of ``web_ui.view.SessionView`` on ``host``, or None when ``web_ui`` has none."""
    try:
        from web_ui.view import SessionView
    except ImportError as err:
        logger.warning("no driving view available (%s); sessions run headless", err)
        return None
    takes_port = "port" in inspect.signature(SessionView).parameters
    lock = threading.Lock()
    counter = [0]

    def factory(scenario: Scenario) -> View:
        with lock:
            offset = counter[0]
            counter[0] += 1
        if takes_port:
            # A busy port moves on to the next free one inside viser; the view reports the real one.
            return SessionView(road=scenario.road, host=host, port=port_base + offset)
        return SessionView(road=scenario.road, host=host)

    return factory


def recover_interrupted(*, db: Session) -> int:
    """After a crash: trials left running or paused become interrupted, their sessions ready again.

    Returns the number of trials marked. A clean shutdown has already done this.
    """
    stale = db.scalars(select(Trial).where(Trial.status.in_(("running", "paused")))).all()
    for tr in stale:
        tr.status = "interrupted"
        tr.end_reason = "server stopped without shutdown"
        tr.ended_at = utcnow()
        db.add(EventRow(trial_id=tr.id, tick=tr.ticks, t_s=0.0, kind="interrupt",
                        detail="server stopped without shutdown", unix_ms=utcnow().timestamp() * 1e3))
    db.execute(
        update(SessionRow).where(SessionRow.phase.in_(("driving", "paused"))).values(phase="ready")
    )
    db.execute(update(SessionRow).where(SessionRow.phase == "pull_over").values(phase="trial_end"))
    return len(stale)


class RuntimeManager:
    """Active session runtimes, by token. Thread-safe."""

    def __init__(
        self,
        *,
        sessions: sessionmaker[Session],
        writer: BatchWriter,
        scenario: Scenario,
        params: RuntimeParams,
        clock_factory: Callable[[], Clock],
        view_factory: ViewFactory | None,
        trust_factory: TrustFactory | None = None,
        autostart: bool = True,
    ) -> None:
        self._sessions = sessions
        self.writer = writer
        self.scenario = scenario
        self.params = params
        self._clock_factory = clock_factory
        self._view_factory = view_factory
        self._trust_factory = trust_factory
        self._autostart = autostart
        self._runtimes: dict[str, SessionRuntime] = {}
        self._lock = threading.Lock()
        self._closed = False

    def get(self, token: str) -> SessionRuntime | None:
        """The runtime of ``token`` if it is active."""
        with self._lock:
            return self._runtimes.get(token)

    def active(self) -> list[SessionRuntime]:
        """Every active runtime."""
        with self._lock:
            return list(self._runtimes.values())

    def load(self, token: str) -> SessionRuntime:
        """The runtime of ``token``, loaded from the database and started when not active yet.

        Raises ``UnknownSessionError`` for a token no session has.
        """
        with self._lock:
            rt = self._runtimes.get(token)
            if rt is not None:
                return rt
            if self._closed:
                raise RuntimeError("the server is shutting down")
            with self._sessions() as db:
                row = crud.get_session_by_token(db=db, token=token)
            rt = SessionRuntime(
                session_id=row.id,
                token=row.token,
                scenario=self.scenario,
                condition_order=list(row.condition_order),
                gamma=row.gamma,
                writer=self.writer,
                clock=self._clock_factory(),
                params=self.params,
                start_step=row.current_step,
                done=row.phase == "done",
                view_factory=self._view_factory,
                trust_factory=self._trust_factory,
            )
            if row.phase == "trial_end":
                rt.phase = "trial_end"
            self._runtimes[token] = rt
        if self._autostart:
            rt.start()
        logger.info("session %d active (phase %s, step %d)", rt.session_id, rt.phase, rt.step_index)
        return rt

    def stop_all(self) -> None:
        """Stop every runtime (their trials are marked interrupted where running)."""
        with self._lock:
            self._closed = True
            runtimes = list(self._runtimes.values())
            self._runtimes.clear()
        for rt in runtimes:
            rt.stop()
