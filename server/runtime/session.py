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

The phases a session goes through are in ``server.runtime.phases``; the
phase changes (the start of a drive, see there, its pause, resume and end) in
``server.runtime.transitions``; one tick in ``server.runtime.tick``; the state
and the snapshot in ``server.runtime.session_state``. The class is built in
those layers, and only this one takes the session lock (the rule is written in
``session_state``).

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
once the new page is ready (``server.runtime.transitions``); the schedule is re-based so the pause is not "caught up". A longer
disconnect, a server shutdown or a crash marks the trial ``interrupted``,
and the protocol's ``interrupted_trial`` policy
(``questionnaires.step_after_interruption``) says what runs next: the same
step again (a new attempt) or the next step (the trial's questionnaire).

Every trial ends in ``_end_trial`` (``server.runtime.transitions``), whatever the reason.
"""

from __future__ import annotations

import threading
from dataclasses import replace
from typing import Any

from questionnaires import step_after_interruption
from server.errors import RuntimeStoppedError, SessionStateError
from server.runtime.input_path import InputMsg
from server.runtime.phases import STEPPING_PHASES, arrival_phase
from server.runtime.render_pump import RenderPump
from server.runtime.tick import SessionTick
from server.study_steps import phase_for_step
from tgld.errors import TgldError

IDLE_WAKE_S = 0.05
"""How often an idle (not stepping) loop looks for work [s]."""
STEER_ACTIONS = ("interrupt", "repeat", "skip", "close", "detach")
"""What ``SessionRuntime.steer`` does."""


class SessionRuntime(SessionTick):
    """One session's mutable state and its loop thread (implements ``server.runtime.interface.Runtime``)."""

    # -- calls from the web side (any thread) ----------------------------------------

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
