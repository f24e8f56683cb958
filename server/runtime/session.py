"""The session lifecycle: one session's state, the calls of the web side, and its fixed-step loop.

Concurrency: each session runs in its own **thread**, not an asyncio task
(that thread lives in a worker process of its own with
``session_workers="process"``, see ``server.workers``, or in the web process).
A tick is CPU work in pure Python (the controller, the physics); on the
event loop it would delay every websocket of every session, and asyncio's
timers are coarser than ``time.sleep``. The thread paces itself to an
injected ``Clock`` (``server.runtime.pacer``); the asyncio side talks to it
only through thread-safe calls (``submit_input`` appends to a deque,
``server.runtime.input_path``; ``connect``, ``disconnect`` and
``request_next`` take the session lock for a state change).

The phases a session goes through are in ``server.runtime.phases``.

Start of a drive: a drive step's trial starts only when the participant's
page has reported ``ready`` (``page_ready``: its driving view has loaded) and,
when the session has a view, the participant's own main view has a client
(``main_client_count``: spectators and mirrors do not count, and the view's
port is reachable only through the app's token-checked proxy). Before, the
world does not exist and no clock runs, so a page still loading (viser's
software rendering delayed its first heartbeats by seconds) cannot lose
keys to the dead-man or miss the start of the drive.

Resume like a start (issue 14.3): a reconnect to a paused trial does not
resume it. The world stays frozen until the new page has sent ``ready``
after its connect and its main view has a client, the same condition as a
start. A new connection while the drive steps (a reload whose new page
arrived before the old one closed) pauses it the same way, so the world
never runs on under a page that cannot show it. The page closes its
websocket on ``pagehide`` (``web_ui/static/participant.js``), so a reload
pauses the old world at once.

Disconnects: when the last connection of a session closes during
``driving`` or ``pull_over``, the phase becomes ``paused`` and the loop stops
stepping: the world is frozen, no ticks and no samples are made, and the
trial's status is ``paused``. Reconnecting within ``interrupt_after_s``
resumes the same trial from the frozen world (a network blip or a reload)
once the new page is ready (above); the schedule is re-based so the pause is not "caught up". A longer
disconnect, a server shutdown or a crash marks the trial ``interrupted``,
and the protocol's ``interrupted_trial`` policy
(``questionnaires.step_after_interruption``) says what runs next: the same
step again (a new attempt) or the next step (the trial's questionnaire).

Every trial ends in ``_end_trial``, whatever the reason.

This module is over 400 lines: it is one class whose lock guards every
state change, and splitting the transitions from the calls that make them
would spread that invariant over two files.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from questionnaires import Protocol as StudyProtocolModel
from questionnaires import Step, step_after_collision, step_after_interruption
from server import trial_metrics
from server.clock import Clock
from server.errors import RuntimeStoppedError, SessionStateError
from server.logs import session_logger
from server.participant_text import EndedDrive, break_message
from server.persistence import BatchWriter
from server.runtime.input_path import InputMsg, InputState
from server.runtime.pacer import TickPacer, TickTiming
from server.runtime.params import RuntimeParams, StyleRefiner, TrustFactory
from server.runtime.phases import (
    END_REASON_STATUS,
    MAX_PULL_OVER_S,
    MIN_STYLE_FEATURE_ROWS,
    STEPPING_PHASES,
    STOPPED_SPEED_MPS,
    TrialState,
    arrival_phase,
    hv_of,
)
from server.runtime.render_pump import RenderPump, View, ViewFactory
from server.runtime.session_rows import SessionRows
from server.settings import GammaPolicy
from server.study import DRIVE_KINDS, drive_label, label_for_gamma, phase_for_step, trial_number
from tgld.episode import EpisodeConfig, advance, start_episode, start_events
from tgld.errors import TgldError
from tgld.hv_input import hv_command, update_pedals
from tgld.scenario import Scenario
from tgld.sim import step
from tgld.trust.features import world_features
from tgld.vehicle import Command

logger = logging.getLogger(__name__)

HUD_LEGEND = "Blue car: yours · orange car: the automated car that merges"
"""The HUD's line under the speed, in place of viser's key list (the page's footer or practice card lists
the keys, and its notice box the task and the end of a drive: each shows once)."""

IDLE_WAKE_S = 0.05
"""How often an idle (not stepping) loop looks for work [s]."""
LATENESS_EWMA_ALPHA = 0.05
"""Weight of a tick's lateness in the monitor's average (about the last 20 ticks, 0.4 s at 50 Hz)."""
STEER_ACTIONS = ("interrupt", "repeat", "skip", "close", "detach")
"""What ``SessionRuntime.steer`` does."""


def _wall_ms() -> float:
    return time.time() * 1e3


class SessionRuntime:
    """One session's mutable state and its loop thread (implements ``server.runtime.interface.Runtime``)."""

    def __init__(
        self,
        *,
        session_id: int,
        token: str,
        scenario: Scenario,
        steps: list[Step],
        protocol: StudyProtocolModel,
        gamma: float,
        writer: BatchWriter,
        clock: Clock,
        params: RuntimeParams,
        start_step: int = 0,
        phase: str | None = None,
        gamma_source: str = "default",
        gamma_scale: float | None = None,
        attempts: dict[int, int] | None = None,
        view_factory: ViewFactory | None = None,
        trust_factory: TrustFactory | None = None,
        style_refiner: StyleRefiner | None = None,
        gamma_policy: GammaPolicy = "practice",
        interrupt_after_s: float = 10.0,
        wall_ms: Callable[[], float] = _wall_ms,
        gamma_refined: float | None = None,
        on_publish: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self.session_id = session_id
        self.log = session_logger(logger, session_id, self._trial_id)
        """Records carry the session's id and the current trial's (``server.logs``)."""
        self.token = token
        self.scenario = scenario
        self.steps = list(steps)
        self.protocol = protocol
        self.gamma = gamma
        """gamma the next drive uses (controller and trust model) [-]."""
        self.gamma_source = gamma_source
        self.gamma_scale = gamma_scale
        self.gamma_refined = gamma_refined
        self._on_publish = on_publish
        """Called with every newly published snapshot (a worker process forwards it to the web side)."""
        self.attempts = dict(attempts or {})
        """Trials started so far at each drive step (interrupted ones included)."""
        self._style_refiner = style_refiner
        self.gamma_policy = gamma_policy
        self.interrupt_after_s = interrupt_after_s
        self._page_ready = False
        self._paused_at_s: float | None = None
        self._paused_from = "driving"
        """The phase a pause interrupted (``driving`` or ``pull_over``)."""
        self.writer = writer
        self.rows = SessionRows(writer, session_id, wall_ms)
        self.clock = clock
        self.params = params
        self._wall_ms = wall_ms
        self._view_factory = view_factory
        self._trust_factory = trust_factory
        self.view: View | None = None
        self._pump: RenderPump | None = None
        self.dt_s = scenario.rates.dt_s
        self.pacer = TickPacer(clock, scenario.rates.sim_hz, params.max_catchup_ticks)

        self._lock = threading.RLock()
        self._inputs: deque[InputMsg] = deque()
        self.input = InputState()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._resync = True

        self.phase = phase if phase is not None else phase_for_step(self.steps, start_step)
        self.step_index = start_step
        self.connections = 0
        self.trial: TrialState | None = None
        self._ended: EndedDrive | None = None
        """The drive that ended last, for the break screen (None once the next one starts)."""
        self.version = 0
        """Bumped on every phase change, so pushers know when to send a new state."""
        self._notice: str | None = None
        """A researcher's message for the page (a closed session, a replaced link); None for the phase's own."""
        self._last_input_unix_ms: float | None = None
        self._lateness_ms = 0.0
        """Exponentially weighted tick lateness (``LATENESS_EWMA_ALPHA``), for the monitor [ms]."""
        self._p_j: float | None = None
        """p_j of the running drive's last SV decision [-] (monitor only; the page never gets it)."""
        self._published: dict[str, Any] = {}
        self._publish()

    # -- calls from the web side (any thread) ----------------------------------------

    def _trial_id(self) -> str | None:
        tr = self.trial
        return tr.trial_id if tr is not None else None

    @property
    def dead(self) -> str | None:
        """Always None: a loop in this process cannot die without the process."""
        return None

    def submit_input(self, msg: InputMsg) -> None:
        """Stamp an input message with its receive time and queue it for the next tick; never blocks on the loop."""
        self.queue_input(replace(msg, recv_clock_s=self.clock.now(), recv_unix_ms=self._wall_ms()))

    def queue_input(self, msg: InputMsg) -> None:
        """Queue a message already stamped where it was received (a worker process gets them stamped)."""
        self._last_input_unix_ms = msg.recv_unix_ms
        self._inputs.append(msg)

    def steer(self, action: str, notice: str | None = None) -> str:
        """A researcher's steering (``STEER_ACTIONS``); returns the phase it leaves; ``SessionStateError`` when
        the session is not where the action applies. The audit log is the caller's (``server.steering``).

        ``interrupt`` ends the running (or paused) drive as interrupted and holds the session at that step
        (phase ``held``) until ``repeat`` (a new attempt) or ``skip`` (the next step). ``close`` ends the
        session for good (``closed``, stored). ``detach`` shows ``notice`` to the page before the web side
        stops this runtime (its link was reissued, or the test session deleted): a running drive is
        interrupted as at a shutdown and the stored phase is left as that makes it.
        """
        with self._lock:
            tr = self.trial
            live = tr is not None and self.phase in (*STEPPING_PHASES, "paused")
            if action == "interrupt":
                if not live or tr is None or tr.status not in ("running", "paused"):
                    raise SessionStateError(f"no drive is running to interrupt (the session is {self.phase})")
                self._event("interrupt", detail="interrupted by the researcher")
                self._end_trial("interrupted", "interrupted by the researcher")
                self.trial = None
                self._set_phase("held")
                self.writer.flush()
            elif action in ("repeat", "skip"):
                if self.phase != "held":
                    raise SessionStateError(f"{action} needs an interrupted drive (the session is {self.phase})")
                if action == "repeat":
                    self._set_phase("ready")
                    self.writer.flush()
                    self._maybe_start()
                else:
                    self._move_to(self.step_index + 1, arrival_phase(self.steps, self.step_index + 1))
            elif action in ("close", "detach"):
                if self.phase == "closed":
                    raise SessionStateError("the session is closed already")
                if live and tr is not None:
                    if tr.status in ("running", "paused"):
                        why = "closed by the researcher" if action == "close" else "link replaced by the researcher"
                        self._event("interrupt", detail=why)
                        self._end_trial("interrupted", why)
                        if action == "detach":  # the session goes on under its new link: the protocol's policy
                            nxt = step_after_interruption(self.protocol, tr.step, self.attempts.get(tr.step.index, 1))
                            self.trial = None
                            self._move_to(nxt, "ready" if nxt == tr.step.index else arrival_phase(self.steps, nxt))
                    else:  # ended, pulling over: the drive step is complete
                        self._event("stopped", detail=f"{action} during pull-over")
                        self.rows.trial_counts(tr)
                        if action == "detach":
                            self._complete_drive_step()
                    self.trial = None
                self._notice = notice
                if action == "close":
                    self._set_phase("closed")
                else:  # shown to the old page only; the database keeps the session's real phase
                    self.phase = "closed"
                    self.version += 1
                    self._publish()
                self.writer.flush()
            else:
                raise ValueError(f"unknown steering action {action!r}; one of {STEER_ACTIONS}")
            return self.phase

    def connect(self) -> None:
        """A participant connection opened: start, or resume, the current trial.

        ``RuntimeStoppedError`` when this runtime has been stopped (retired): the caller loads a new one.
        """
        with self._lock:
            if self._stop.is_set():
                raise RuntimeStoppedError(f"session {self.session_id}: this runtime has been stopped")
            self.connections += 1
            try:
                if self.view is None and self._view_factory is not None:
                    self.view = self._view_factory(self.scenario)
                    self._pump = RenderPump(self.view, f"tgld-render-{self.session_id}")
                # Only a ready sent by this connection's page counts from here on (resume like a start).
                self._page_ready = False
                if self.phase in STEPPING_PHASES:
                    self._pause(f"a new page connected during {self.phase}")
                elif self.phase == "paused":
                    assert self._paused_at_s is not None
                    away_s = self.clock.now() - self._paused_at_s
                    if away_s > self.interrupt_after_s and self.trial is not None and self.trial.status == "paused":
                        self._interrupt(f"participant away {away_s:.1f} s (> {self.interrupt_after_s:g} s)")
                self._maybe_start()
            except BaseException:
                self.connections -= 1  # the caller refuses this connection
                raise
            self._publish()
        self._wake.set()

    def disconnect(self) -> None:
        """A participant connection closed: pause a running trial when it was the last one."""
        with self._lock:
            self.connections = max(0, self.connections - 1)
            if self.connections == 0:
                self._page_ready = False
                if self.phase in STEPPING_PHASES:
                    self._pause()
            self._publish()

    def page_ready(self) -> None:
        """The participant's page has loaded its driving view: a waiting drive may start, a paused one resume."""
        with self._lock:
            self._page_ready = True
            self._maybe_start()
        self._wake.set()

    def request_next(self) -> bool:
        """The participant continues from the break screen between drives; False when not at that screen."""
        with self._lock:
            if self.phase != "trial_end":
                return False
            self._set_phase(phase_for_step(self.steps, self.step_index))
            self._maybe_start()
        self._wake.set()
        return True

    def advance_to(self, index: int, *, gamma: float, gamma_source: str) -> None:
        """The API completed the questionnaire before step ``index`` (already stored); follow it."""
        with self._lock:
            self.gamma, self.gamma_source = gamma, gamma_source
            if gamma_source == "scale":
                self.gamma_scale = gamma
            if index > self.step_index and self.phase in ("questionnaire", "done"):
                self.step_index = index
                self.phase = phase_for_step(self.steps, index)
                self.version += 1
                self._publish()
                self._maybe_start()
        self._wake.set()

    def flush(self) -> int:
        """Write the buffered rows of the writer this runtime shares; the rows written."""
        return self.writer.flush()

    @property
    def current_step(self) -> Step | None:
        """The step the session is at (None past the last)."""
        return self.steps[self.step_index] if self.step_index < len(self.steps) else None

    def snapshot(self) -> dict[str, Any]:
        """What the participant page needs to know, as JSON-ready values.

        Lock-free: the loop publishes a fresh dict after every tick and phase
        change, so the event loop never waits for a tick in progress.
        """
        return dict(self._published)

    # -- the loop ----------------------------------------------------------------

    def start(self) -> None:
        """Start the loop thread."""
        if self._thread is not None:
            raise RuntimeError("runtime already started")
        self._thread = threading.Thread(target=self.run, name=f"tgld-session-{self.session_id}", daemon=True)
        self._thread.start()

    def request_stop(self) -> None:
        """Tell the loop to stop at its next look; ``stop`` waits for it and winds the session down."""
        self._stop.set()
        self._wake.set()

    def stop(self, reason: str = "server shutdown") -> None:
        """Stop the loop, mark a running or paused trial interrupted (with ``reason``), close the view."""
        self.request_stop()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            self._store_idle_inputs()
            if self.trial is not None and self.phase in (*STEPPING_PHASES, "paused"):
                if self.trial.status in ("running", "paused"):
                    self._interrupt(reason)
                else:  # ended, stopped during the pull-over: the drive step is complete
                    self._event("stopped", detail=f"{reason} during pull-over")
                    self.rows.trial_counts(self.trial)  # its ticks include the pull-over's
                    self._complete_drive_step()
            if self._pump is not None:
                self._pump.close()
                self._pump = None
                self.view = None

    def run(self, until_s: float | None = None) -> None:
        """The loop: tick while stepping, idle otherwise, until stopped or until the clock reaches ``until_s``.

        With ``until_s`` (tests, fake clock) an idle session returns instead of waiting.
        """
        while not self._stop.is_set():
            with self._lock:
                if self.phase in ("ready", "paused"):
                    self._maybe_start()  # the view's client may have connected since the page said ready
                stepping = self.phase in STEPPING_PHASES
                if not stepping:
                    self._store_idle_inputs()
            if not stepping:
                if until_s is not None:
                    return
                self._resync = True
                self._wake.wait(IDLE_WAKE_S)
                self._wake.clear()
                continue
            if self._resync:
                self.pacer.reset()
                self._resync = False
            if until_s is not None and self.pacer.next_deadline_s >= until_s:
                return
            timing = self.pacer.wait()
            with self._lock:
                if self.phase in STEPPING_PHASES:
                    try:
                        self._tick(timing)
                    except TgldError as err:
                        self._fail_trial(err)

    # -- phase changes (inside the lock) ----------------------------------------------

    def _publish(self) -> None:
        tr = self.trial
        hv = hv_of(tr.world) if tr is not None else None
        cur = self.current_step
        collided = tr is not None and tr.status == "collision"
        ended = self._ended
        # Blinding: nothing here names the condition (tgld/baseline) of a drive.
        self._published = {
            "phase": self.phase,
            "step_index": self.step_index,
            "n_steps": len(self.steps),
            "step_kind": cur.kind if cur is not None else "end",
            "drive_label": drive_label(self.steps, self.step_index),
            "n_trials": sum(1 for s in self.steps if s.kind == "trial"),
            "trial_index": trial_number(self.steps, self.step_index),
            "trial_id": tr.trial_id if tr is not None else None,
            "attempt": tr.attempt if tr is not None else None,
            "t_s": tr.world.t_s if tr is not None else None,
            "speed_mps": hv.speed_mps if hv is not None else None,
            "viser_port": self.view.port if self.view is not None else None,
            "connections": self.connections,
            "version": self.version,
            # For the researcher's monitor (server.monitor); the participant routes leave p_j out.
            "notice": self._notice,
            "missed_deadlines": tr.missed if tr is not None else None,
            "lateness_ms": self._lateness_ms if tr is not None else None,
            "p_j": self._p_j if tr is not None else None,
            "last_input_unix_ms": self._last_input_unix_ms,
            "collision": collided,
            "ended_label": ended.label if ended is not None else None,
            "ended_outcome": ended.outcome if ended is not None else None,
            "repeat": ended.repeat if ended is not None else False,
            "break_message": (
                break_message(ended, drive_label(self.steps, self.step_index)) if self.phase == "trial_end" else None
            ),
        }
        if self._on_publish is not None:
            self._on_publish(self._published)

    def _set_phase(self, phase: str) -> None:
        self.phase = phase
        self.version += 1
        self._publish()
        # The step pointer is written only where it moves (_move_to), never from a stale copy here; the
        # phase only while the row is still at this step (one writer of sessions.phase: runtime/phases.py).
        self.rows.session({"phase": phase}, at_step=self.step_index)
        self._render()

    def _move_to(self, index: int, phase: str, extra: dict[str, Any] | None = None) -> None:
        """Move the session to step ``index`` in ``phase``, durably before anyone is told.

        The API reads the step pointer from the database, so the batch is
        flushed before the new phase is published (the drive is over: no
        tick waits for this).
        """
        self.step_index = index
        self.rows.session({"current_step": index, "phase": phase, **(extra or {})}, flush=True)
        self._set_phase(phase)

    def _maybe_start(self) -> None:
        """Start a waiting drive, or resume a paused one, when its page is ready and its main view has a client."""
        if self.phase not in ("ready", "paused") or self.connections == 0 or not self._page_ready:
            return
        if self.view is not None and self.view.main_client_count() == 0:
            return  # the participant's main view is not connected yet; the idle loop looks again
        self._page_ready = False
        if self.phase == "ready":
            self._start_trial()
        elif self.trial is not None:
            self._resume()

    def _start_trial(self) -> None:
        step_ = self.current_step
        assert step_ is not None and step_.kind in DRIVE_KINDS, step_
        index = self.step_index
        condition = step_.condition
        assert condition is not None, step_  # every drive step names its controller
        attempt = self.attempts.get(index, 0) + 1
        self.attempts[index] = attempt
        seed = secrets.randbits(63)
        rng = np.random.default_rng(seed)
        trust = self._trust_factory(self.gamma) if self._trust_factory is not None else None
        cfg = EpisodeConfig.from_scenario(self.scenario, controller=condition, hv_gamma=self.gamma, trust_model=trust)
        ep = start_episode(cfg, rng)
        n_before = sum(1 for s in self.steps[:index] if s.kind in DRIVE_KINDS)
        self.trial = TrialState(uuid.uuid4().hex, n_before, step_, attempt, condition, cfg, rng, ep, ep.world)
        self._lateness_ms, self._p_j = 0.0, None
        self.rows.trial_started(
            self.trial,
            seed=seed,
            gamma=self.gamma,
            gamma_source=self.gamma_source,
            style_label=label_for_gamma(self.protocol, self.gamma),
            sim_hz=self.scenario.rates.sim_hz,
        )
        self.input = InputState()
        self._ended = None
        for e in start_events(ep):
            self._event(e.kind, vid=e.vid, detail=e.detail, t_s=e.t_s)
        self._resync = True
        self._set_phase("driving")
        self.log.info("step %d (%s, attempt %d) started", index, step_.key, attempt)

    def _pause(self, why: str | None = None) -> None:
        tr = self.trial
        assert tr is not None
        self._paused_from = self.phase
        # Keys held when the link dropped are not held any more when it comes back.
        self.input.release_all()
        if tr.status == "running":  # a trial that has ended keeps its final status through a pause
            self.rows.trial_status(tr, "paused")
        self._event("pause", detail=why or f"participant disconnected during {self.phase}")
        self._paused_at_s = self.clock.now()
        self._set_phase("paused")

    def _resume(self) -> None:
        tr = self.trial
        assert tr is not None
        if tr.status == "paused":
            self.rows.trial_status(tr, "running")
        n_main = self.view.main_client_count() if self.view is not None else 0
        self._event("resume", detail=f"page ready; main view clients={n_main}")
        self._resync = True
        self._set_phase(self._paused_from)

    def _fail_trial(self, err: Exception) -> None:
        """A domain error inside a tick: record it, end the trial as interrupted, apply the protocol's policy.

        A repeat waits on the break screen, so a failing controller cannot
        spin; after ``max_attempts`` the session goes on.
        """
        self.log.exception("trial failed")
        self._event("error", detail=f"{type(err).__name__}: {err}")
        if self.trial is not None and self.trial.status in ("running", "paused"):
            self._interrupt(f"error: {err}"[:64], break_screen=True)
        else:
            self._complete_drive_step()

    def _interrupt(self, reason: str, *, break_screen: bool = False) -> None:
        """End the running or paused trial as interrupted; run what ``step_after_interruption`` says next."""
        tr = self.trial
        assert tr is not None
        self._event("interrupt", detail=reason)
        self._end_trial("interrupted", reason[:64])
        self.trial = None
        nxt = step_after_interruption(self.protocol, tr.step, self.attempts.get(tr.step.index, 1))
        self.log.info("step %d interrupted (%s); next step %d", tr.step.index, reason, nxt)
        self._ended = EndedDrive(drive_label(self.steps, tr.step.index) or "", "interrupted", nxt == tr.step.index)
        if nxt == tr.step.index:
            self._move_to(nxt, "trial_end" if break_screen else "ready")
        else:
            self._move_to(nxt, arrival_phase(self.steps, nxt))

    def _end_trial(self, status: str, reason: str) -> None:
        """The trial ends (merged, timed out, collided, or interrupted): its final row.

        Every end of a live trial passes here, once per trial.
        """
        tr = self.trial
        assert tr is not None
        self.rows.trial_ended(tr, status, reason)
        # The paper's metrics of the trial, by the same tgld.metrics as tgld simulate, once its rows commit.
        trial_metrics.on_trial_end(self.writer, tr.trial_id, tr.world.tick, self.scenario)

    def _complete_drive_step(self) -> None:
        """The drive of the current step is over (the HV has stopped): refine gamma after practice, move on."""
        tr = self.trial
        assert tr is not None
        label = drive_label(self.steps, tr.step.index) or ""
        if tr.status == "collision":
            # The protocol's collided_trial policy: continue (the default) or repeat the drive.
            nxt = step_after_collision(self.protocol, tr.step, self.attempts.get(tr.step.index, 1))
            if nxt == tr.step.index:
                self.log.info("step %d ended in a collision; it runs again", tr.step.index)
                self._ended = EndedDrive(label, tr.status, True)
                self._move_to(nxt, "trial_end")
                return
        self._ended = EndedDrive(label, tr.status, False)
        extra: dict[str, Any] = {}
        if tr.step.kind == "practice" and tr.status != "interrupted":
            extra = self._refine_gamma(tr)
        self._move_to(self.step_index + 1, arrival_phase(self.steps, self.step_index + 1), extra)

    def _refine_gamma(self, tr: TrialState) -> dict[str, Any]:
        """gamma from the practice drive's trajectory (``tgld.style``); the columns to store."""
        if self._style_refiner is None or len(tr.features) < MIN_STYLE_FEATURE_ROWS:
            self.log.warning("no refined gamma (%d feature rows)", len(tr.features))
            return {}
        g = float(self._style_refiner(np.stack(tr.features)))
        self.gamma_refined = g
        self._event("gamma_refined", detail=f"gamma={g:.2f} from {len(tr.features)} trust-rate samples")
        out: dict[str, Any] = {"gamma_refined": g}
        if self.gamma_policy == "practice":
            self.gamma, self.gamma_source = g, "practice"
            out |= {"gamma": g, "gamma_source": "practice", "style_label": label_for_gamma(self.protocol, g)}
        self.log.info("practice drive reads gamma %.2f (in use: %.2f from %s)", g, self.gamma, self.gamma_source)
        return out

    def _event(self, kind: str, *, vid: str = "", detail: str = "", t_s: float | None = None) -> None:
        assert self.trial is not None
        self.rows.event(self.trial, kind, vid=vid, detail=detail, t_s=t_s)

    # -- the tick (inside the lock) ------------------------------------------------------

    def _store_idle_inputs(self) -> None:
        """Store messages that arrive while no trial steps (nothing applies them)."""
        msgs = self.input.drain_idle(self._inputs)
        self.rows.inputs(msgs, self.trial.trial_id if self.trial is not None else None, None, None)

    def _tick(self, timing: TickTiming) -> None:
        tr = self.trial
        assert tr is not None
        t_work0 = self.clock.now()
        now_ms = self._wall_ms()
        tick = tr.world.tick + 1  # the tick whose state these inputs shape
        inp = self.input
        applied = inp.drain_for_tick(self._inputs)
        if not applied.msgs and inp.deadman_due(timing.start_s, self.params.deadman_timeout_s):
            inp.release_keys()
            self._event("deadman_release", detail=f"no input for {self.params.deadman_timeout_s} s")
        self.rows.inputs(applied.msgs, tr.trial_id, tick, now_ms)

        tr.missed += timing.missed
        late_ms = max(0.0, timing.lateness_s * 1e3)
        self._lateness_ms += LATENESS_EWMA_ALPHA * (late_ms - self._lateness_ms)
        if self.phase == "driving":
            inp.pedals = update_pedals(inp.pedals, inp.held, inp.throttle, inp.brake, self.dt_s, self.params.pedals)
            cmd = hv_command(inp.pedals, applied.lane_request, tr.ep.world, self.params.pedals)
            tr.ep, out = advance(tr.ep, tr.cfg, cmd, tr.rng)
            tr.world = tr.ep.world
            if tr.step.kind == "practice" and tr.world.tick % self.scenario.rates.ticks_per_trust_update == 0:
                tr.features.append(world_features(tr.world))
            for e in out.events:
                self._event(e.kind, vid=e.vid, detail=e.detail, t_s=e.t_s)
            if out.decision is not None:
                self._p_j = out.decision.p_j
                self.rows.decision(tr, out.decision)
        else:  # pull over: the HV brakes to a stop, everyone else follows IDM
            hv = hv_of(tr.world)
            tr.world = step(tr.world, {hv.vid: Command(accel_mps2=-self.params.pull_over_decel_mps2)}, self.dt_s)

        self.rows.samples(tr)
        self.rows.tick_timing(tr, timing, (self.clock.now() - t_work0) * 1e3)

        if self.phase == "driving" and tr.ep.ended:
            reason = tr.ep.end_reason
            self._end_trial(END_REASON_STATUS.get(reason, reason), reason)
            tr.pull_over_start_t_s = tr.world.t_s
            self._event("pull_over")
            self._set_phase("pull_over")
        elif self.phase == "pull_over":
            hv = hv_of(tr.world)
            assert tr.pull_over_start_t_s is not None
            if hv.speed_mps <= STOPPED_SPEED_MPS or tr.world.t_s - tr.pull_over_start_t_s >= MAX_PULL_OVER_S:
                self._event("stopped", vid=hv.vid, detail=f"speed_mps={hv.speed_mps:.3f}")
                self.rows.trial_counts(tr)
                self._complete_drive_step()
                return
        if tr.world.tick % self.params.render_every_ticks == 0:
            self._render()
        self._publish()

    def _render(self) -> None:
        if self._pump is None or self.trial is None:
            return
        hv = hv_of(self.trial.world)
        # The page's top bar shows the drive and its phase, its notice box the phase's message (the
        # collision notice too) and its footer the keys: the HUD in the view shows the speed, the SV's
        # blinker notice and which car is which, so no status and no key list shows twice.
        hud: dict[str, object] = {
            "speed_mps": hv.speed_mps,
            "t_s": self.trial.world.t_s,
            "throttle": self.input.pedals.throttle,
            "brake": self.input.pedals.brake,
            "instructions": HUD_LEGEND,
        }
        self._pump.post(self.trial.world, hud)
