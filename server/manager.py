"""The registry of active session runtimes: loads a session on its first connection, stops all at shutdown."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from server import crud
from server.clock import Clock
from server.errors import RuntimeStoppedError, SessionClosedError
from server.logs import session_logger
from server.models import Trial
from server.persistence import BatchWriter
from server.recovery import recover_interrupted
from server.runtime.interface import Runtime, SessionSpec
from server.runtime.params import RuntimeParams, StyleRefiner, TrustFactory
from server.runtime.phases import PHASES
from server.runtime.render_pump import ViewFactory
from server.runtime.session import SessionRuntime
from server.settings import GammaPolicy
from server.study import StudyProtocol, ensure_snapshot, session_protocol
from tgld.scenario import Scenario

logger = logging.getLogger(__name__)

RuntimeFactory = Callable[[Callable[[], SessionSpec], Callable[[Runtime], None]], Runtime]
"""Makes a session's runtime from a reader of its database arguments (``RuntimeManager._read_spec``), which
it calls as late as it can, and a callback for the death of its loop (``RuntimeManager._on_dead``): a
``SessionRuntime`` thread here, or a ``server.workers.ProcessRuntime``."""
CLOSED_PHASES = frozenset({"done"})
"""Phases of a session that never needs a runtime again: ``load`` refuses them before any worker is touched."""
DEATH_ALERT_S = 60.0
"""``/healthz`` reports a worker death for this long after it, though the session is recovered at once [s]."""
WORLD_PHASES = frozenset({"driving", "pull_over", "paused"})
"""Phases in which a runtime holds a world that the database does not."""
RESUMED_PHASES = frozenset({"trial_end", "held", "closed"})
"""Stored phases a loaded session resumes in (any other follows from its step): the break screen, and a
researcher's interrupted drive or closed session (``server.steering``)."""
LOAD_WAIT_S = 1.0
"""How often a thread waiting for another thread's load of the same session looks again [s]."""

PHASE_MESSAGES = {
    "questionnaire": "Please answer the questions on this page.",
    "ready": "Getting your car ready…",
    "driving": "Drive as you normally would. The drive ends by itself after the orange car has merged.",
    "paused": "Paused: the connection was lost. The drive resumes when you reconnect.",
    "pull_over": "This drive is over. Your car pulls over and stops.",
    "trial_end": "This drive is over. Take a short break if you like, then continue to the next drive.",
    "done": "The study is complete. Thank you for taking part!",
    "held": "The researcher has stopped this drive. Please wait: they will tell you what happens next.",
    "closed": "The researcher has closed this session. Thank you for your time; you can close this page.",
}
"""Short instruction shown for each phase."""
assert set(PHASE_MESSAGES) == set(PHASES)


@dataclass(frozen=True, slots=True)
class WorkerDeath:
    """A session loop that died (its worker process exited without being stopped)."""

    session_id: int
    reason: str
    unix_s: float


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
        study: StudyProtocol,
        trust_factory: TrustFactory | None = None,
        style_refiner: StyleRefiner | None = None,
        gamma_policy: GammaPolicy = "practice",
        interrupt_after_s: float = 10.0,
        autostart: bool = True,
        runtime_factory: RuntimeFactory | None = None,
    ) -> None:
        self._sessions = sessions
        self.writer = writer
        self.scenario = scenario
        self.params = params
        self._clock_factory = clock_factory
        self._view_factory = view_factory
        self._trust_factory = trust_factory
        self.study = study
        self._style_refiner = style_refiner
        self._gamma_policy = gamma_policy
        self._interrupt_after_s = interrupt_after_s
        self._autostart = autostart
        self._runtime_factory = runtime_factory or self._thread_runtime
        self._runtimes: dict[str, Runtime] = {}
        self._loading: dict[str, threading.Event] = {}
        self._idle_since: dict[str, float] = {}
        self._paused_since: dict[str, float] = {}
        self._deaths: list[WorkerDeath] = []
        self._lock = threading.Lock()
        self._closed = False

    def get(self, token: str, *, wait: bool = True) -> Runtime | None:
        """The runtime of ``token`` if it is active; waits for a load of it in progress (a worker starting).

        Waiting keeps an answer submitted during the load from being lost to the runtime: either the load
        read the answer's step from the database, or the runtime is registered before the caller tells it.
        """
        while True:
            with self._lock:
                rt = self._runtimes.get(token)
                loading = self._loading.get(token)
            if rt is not None or loading is None or not wait:
                return rt
            loading.wait(LOAD_WAIT_S)

    def active(self) -> list[Runtime]:
        """Every active runtime."""
        with self._lock:
            return list(self._runtimes.values())

    def load(self, token: str) -> Runtime:
        """The runtime of ``token``, loaded from the database and started when not active yet.

        Raises ``UnknownSessionError`` for a token no session has and ``SessionClosedError`` for a session
        that is over, both before any worker process is asked for: a made-up token costs one query.
        """
        rt = self.get(token, wait=False)
        if rt is not None and rt.dead is None:
            return rt
        self._check_loadable(token)
        while True:
            with self._lock:
                rt = self._runtimes.get(token)
                dead: Runtime | None = None
                if rt is not None and rt.dead is None:
                    return rt
                if rt is not None:  # its worker process died: recover the session, then load it afresh
                    del self._runtimes[token]
                    self._idle_since.pop(token, None)
                    dead = rt
                if self._closed:
                    raise RuntimeError("the server is shutting down")
                loading = self._loading.get(token)
                if loading is None:  # a registered runtime (dead or not) means no load is in progress
                    self._loading[token] = loading = threading.Event()
                    break
            # Another thread is loading this session (a worker process may take seconds to start):
            # wait for it without holding the registry lock, then take its runtime (or retry after its error).
            loading.wait(LOAD_WAIT_S)
        try:
            if dead is not None:  # under our loading mark, so nobody reads the session before it is recovered
                self._recover_dead(dead)
            rt = self._runtime_factory(partial(self._read_spec, token), self._on_dead)
            with self._lock:
                closed = self._closed
                if not closed:
                    self._runtimes[token] = rt
            if closed:  # stop_all ran while this session was loading: it must not outlive the server
                rt.stop()
                raise RuntimeError("the server is shutting down")
        finally:
            with self._lock:
                self._loading.pop(token, None)
            loading.set()
        if self._autostart:
            rt.start()
        session_logger(logger, rt.session_id).info("active (phase %s, step %d)", rt.phase, rt.step_index)
        return rt

    def _check_loadable(self, token: str) -> None:
        """``UnknownSessionError`` when no session has ``token``; ``SessionClosedError`` when it is over."""
        with self._sessions() as db:
            row = crud.get_session_by_token(db=db, token=token)
            if row.phase in CLOSED_PHASES:
                raise SessionClosedError(f"this session is {row.phase}; there is nothing more to do")

    def _on_dead(self, rt: Runtime) -> None:
        """The loop of ``rt`` died (its worker's pipe reached EOF): recover the session now, not at the next load.

        Called on the runtime's reader thread, which ``rt.stop()`` joins, so the recovery runs on a thread of
        its own. The session stays marked as loading meanwhile: a request for it waits for the recovery.
        """
        token = rt.token
        with self._lock:
            if self._closed or self._runtimes.get(token) is not rt:
                return  # stopped meanwhile, or a load has already taken it over
            del self._runtimes[token]
            self._idle_since.pop(token, None)
            self._paused_since.pop(token, None)
            self._loading[token] = loading = threading.Event()
            self._deaths.append(WorkerDeath(rt.session_id, rt.dead or "its loop died", time.time()))

        def recover() -> None:
            try:
                self._recover_dead(rt)
            except Exception:  # noqa: BLE001 - the trial stays running in the database; a restart recovers it
                session_logger(logger, rt.session_id).exception("recovering the session failed")
            finally:
                with self._lock:
                    self._loading.pop(token, None)
                loading.set()

        threading.Thread(target=recover, name=f"tgld-recover-{rt.session_id}", daemon=True).start()

    def recent_deaths(self, now_unix_s: float, within_s: float = DEATH_ALERT_S) -> list[WorkerDeath]:
        """The session loops that died in the last ``within_s`` seconds."""
        with self._lock:
            self._deaths = [d for d in self._deaths if now_unix_s - d.unix_s <= max(within_s, DEATH_ALERT_S)]
            return [d for d in self._deaths if now_unix_s - d.unix_s <= within_s]

    def _recover_dead(self, rt: Runtime) -> None:
        """A session whose worker died: its running trial becomes interrupted and the protocol's policy
        says what runs next, as after a crash of the whole server; the other sessions run on."""
        session_logger(logger, rt.session_id).error("%s; its trial is marked interrupted", rt.dead)
        rt.stop()  # reaps the process and frees its view port
        with self._sessions() as db:
            recover_interrupted(db=db, study=self.study, session_id=rt.session_id, reason="session worker process died")
            db.commit()

    def _read_spec(self, token: str) -> SessionSpec:
        """The ``SessionRuntime`` arguments of the session ``token`` that come from its database row."""
        with self._sessions() as db:
            row = crud.get_session_by_token(db=db, token=token)
            ensure_snapshot(db=db, row=row, protocol=self.study.protocol)
            db.commit()
            protocol, steps = session_protocol(row)
            attempts = {
                index: attempt
                for index, attempt in db.execute(
                    select(Trial.step_index, func.max(Trial.attempt))
                    .where(Trial.session_id == row.id, Trial.step_index.is_not(None))
                    .group_by(Trial.step_index)
                )
                if index is not None and attempt is not None
            }
        return SessionSpec(
            session_id=row.id,
            token=row.token,
            steps=steps,
            protocol=protocol,
            gamma=row.gamma,
            gamma_source=row.gamma_source,
            gamma_scale=row.gamma_scale,
            gamma_refined=row.gamma_refined,
            attempts=attempts,
            start_step=row.current_step,
            phase=row.phase if row.phase in RESUMED_PHASES else None,
        )

    def _thread_runtime(
        self, read_spec: Callable[[], SessionSpec], _on_dead: Callable[[Runtime], None]
    ) -> SessionRuntime:
        """A runtime whose loop is a thread of this process, sharing its writer (it dies only with the process)."""
        return SessionRuntime(
            **read_spec(),
            scenario=self.scenario,
            writer=self.writer,
            clock=self._clock_factory(),
            params=self.params,
            view_factory=self._view_factory,
            trust_factory=self._trust_factory,
            style_refiner=self._style_refiner,
            gamma_policy=self._gamma_policy,
            interrupt_after_s=self._interrupt_after_s,
        )

    def flush_all(self, session_id: int | None = None) -> None:
        """Write every buffered row now: the shared writer's, and each worker process's own (only the
        worker of ``session_id`` when given)."""
        self.writer.flush()
        for rt in self.active():
            if session_id in (None, rt.session_id):
                try:
                    rt.flush()  # a worker's own writer; a thread runtime's is the shared one, flushed above
                except RuntimeStoppedError:
                    pass  # stopped meanwhile, and flushed as it stopped

    def retire_idle(self, now_s: float, idle_after_s: float, abandon_after_s: float | None = None) -> list[int]:
        """Stop the runtimes no page has used for ``idle_after_s`` (at once when the study is done), and the
        drives paused without a page for ``abandon_after_s``; their ids.

        Idle means no connection in a phase without a world: a questionnaire page, a drive waiting for
        its page, the break screen, the end. Everything such a runtime knows is in the database already
        (each step change is flushed before it is published), so the next connection loads it again. This
        frees a worker process per finished or idle session.

        A drive paused by a disconnect is left alone for ``abandon_after_s``: the reconnection resumes it
        or, after ``interrupt_after_s``, interrupts it. Past ``abandon_after_s`` (the participant closed
        the tab and is not coming back) the reaper stops it: its trial is interrupted with the reason
        ``abandoned``, the protocol's policy moves the session on, its rows are flushed and its worker
        exits. ``now_s`` is the caller's clock (the reaper's monotonic clock, or a test's fake one).
        """
        retired: list[tuple[Runtime, str, bool]] = []
        with self._lock:
            for token, rt in list(self._runtimes.items()):
                if rt.connections > 0 or rt.phase in WORLD_PHASES:
                    self._idle_since.pop(token, None)
                    if abandon_after_s is None or rt.connections > 0 or rt.phase != "paused":
                        self._paused_since.pop(token, None)
                        continue
                    since = self._paused_since.setdefault(token, now_s)
                    if now_s - since >= abandon_after_s:
                        why = f"abandoned: no page for {abandon_after_s:g} s"
                        retired.append((self._runtimes.pop(token), why, True))
                        del self._paused_since[token]
                    continue
                self._paused_since.pop(token, None)
                since = self._idle_since.setdefault(token, now_s)
                if rt.phase == "done" or now_s - since >= idle_after_s:
                    why = "the end of its study" if rt.phase == "done" else f"{idle_after_s:g} s idle"
                    retired.append((self._runtimes.pop(token), why, False))
                    del self._idle_since[token]
        for rt, why, abandoned in retired:
            if abandoned:
                rt.stop(why)  # interrupts the paused trial with this reason and flushes its rows
                session_logger(logger, rt.session_id).warning("drive %s; interrupted", why)
            else:
                rt.stop()
                session_logger(logger, rt.session_id).info("retired after %s", why)
        return [rt.session_id for rt, _, _ in retired]

    def retire(self, token: str) -> Runtime | None:
        """Stop the runtime of ``token`` now, whatever its phase (its link was reissued, or the session
        deleted); the stopped runtime, or None when none was active."""
        with self._lock:
            rt = self._runtimes.pop(token, None)
            self._idle_since.pop(token, None)
        if rt is not None:
            rt.stop()
            session_logger(logger, rt.session_id).info("retired by the researcher")
        return rt

    def stop_all(self) -> None:
        """Stop every runtime (their trials are marked interrupted where running)."""
        with self._lock:
            self._closed = True
            runtimes = list(self._runtimes.values())
            self._runtimes.clear()
        for rt in runtimes:  # worker processes stop (and flush) side by side
            rt.request_stop()
        for rt in runtimes:
            rt.stop()
