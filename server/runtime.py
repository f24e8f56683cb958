"""The live session runtime: one fixed-step loop per active session.

Concurrency: each session runs in its own **thread**, not an asyncio task
(that thread lives in a worker process of its own with
``session_workers="process"``, see ``server.workers``, or in the web process).
A tick is CPU work in pure Python (the controller, the physics); on the
event loop it would delay every websocket of every session, and asyncio's
timers are coarser than ``time.sleep``. The thread paces itself to an
injected ``Clock``; the asyncio side talks to it only through thread-safe
calls (``submit_input`` appends to a deque; ``connect``, ``disconnect`` and
``request_next`` take the session lock for a state change).

Pacing and catch-up policy (``TickPacer``): tick k is due at
``t0 + k * dt``. The loop sleeps until the deadline and measures the
lateness ``now - deadline``; every tick's lateness is stored (``tick_timing``).
A tick that is late by up to ``max_catchup_ticks`` periods runs at once, so a
short stall is made up by running at most that many ticks back to back. A
tick later than that drops the deadlines it missed: they are counted
(``missed_deadlines``), the schedule is re-based after them, and the
simulation simply advances one ``dt`` per tick. Sim time then falls behind
wall time by the dropped periods; the simulation never jumps and never runs
faster than real time for more than ``max_catchup_ticks`` ticks.

Steps: the runtime follows the session's protocol steps
(``questionnaires.Step``) and drives the drive steps (practice and trial);
questionnaire steps are answered through the API, which moves the step on
with ``advance_to``. Phases (``phase``): ``questionnaire`` (a page of the API;
nothing runs) or ``ready`` (a drive step, waiting) -> ``driving`` ->
``pull_over`` (the drive has ended: merge done and settled, timeout or
collision; the HV brakes to a stop while the others drive on under IDM) ->
the step is complete and the session moves to the next step: its page
(``questionnaire``), ``done``, or ``trial_end`` when the next step is another
drive (a break screen; the participant continues with ``request_next``).

Start of a drive: a drive step's trial starts only when the participant's
page has reported ``ready`` (``page_ready``: its driving view has loaded) and,
when the session has a view, the view has a browser client. Before, the
world does not exist and no clock runs, so a page still loading (viser's
software rendering delayed its first heartbeats by seconds) cannot lose
keys to the dead-man or miss the start of the drive.

Disconnects: when the last connection of a session closes during
``driving`` or ``pull_over``, the phase becomes ``paused`` and the loop stops
stepping: the world is frozen, no ticks and no samples are made, and the
trial's status is ``paused``. Reconnecting within ``interrupt_after_s``
resumes the same trial from the frozen world (a network blip or a reload);
the schedule is re-based so the pause is not "caught up". A longer
disconnect, a server shutdown or a crash marks the trial ``interrupted``,
and the protocol's ``interrupted_trial`` policy
(``questionnaires.step_after_interruption``) says what runs next: the same
step again (a new attempt) or the next step (the trial's questionnaire).

Inputs: every message is stored with its server receive time and the first
tick that applied it. Between two ticks all messages are applied in order
(a lane-change key pressed and released within one tick still counts). The
dead-man releases every key and pedal when no message has come for
``deadman_timeout_s`` (the page sends a 10 Hz heartbeat).
"""

from __future__ import annotations

import logging
import math
import secrets
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any, Protocol

import numpy as np

from questionnaires import Protocol as StudyProtocolModel
from questionnaires import Step, step_after_interruption
from server import trial_metrics
from server.clock import Clock
from server.errors import RuntimeStoppedError
from server.persistence import BatchWriter, Deferred
from server.study import DRIVE_KINDS, drive_label, label_for_gamma, phase_for_step, trial_number
from tgld.episode import EpisodeConfig, EpisodeState, advance, sample_rows, start_episode, start_events
from tgld.errors import TgldError
from tgld.hv_input import PedalParams, PedalState, hv_command, lane_request, update_pedals
from tgld.scenario import Rates, Scenario
from tgld.sim import World, step
from tgld.trust.features import world_features
from tgld.vehicle import ROLE_HV, Command

logger = logging.getLogger(__name__)

PHASES = ("questionnaire", "ready", "driving", "paused", "pull_over", "trial_end", "done")
"""Every session phase, in the order a session meets them."""
STEPPING_PHASES = frozenset({"driving", "pull_over"})
"""Phases in which the loop ticks."""

END_REASON_STATUS = {"merged": "completed", "timeout": "timeout", "collision": "collision"}
"""Trial status for each of the library's end reasons."""

STOPPED_SPEED_MPS = 0.05
"""The HV counts as stopped below this speed [m/s]."""
MAX_PULL_OVER_S = 15.0
"""Longest pull-over before the end screen shows anyway [s]."""
IDLE_WAKE_S = 0.05
"""How often an idle (not stepping) loop looks for work [s]."""


class View(Protocol):
    """The driving view of one session (``web_ui.view.SessionView``)."""

    port: int

    def client_count(self) -> int:
        """Browsers connected to the view."""

    def update(self, world: World, hud: dict[str, Any]) -> None:
        """Show ``world`` and the HUD values."""

    def close(self) -> None:
        """Release the view's server."""


ViewFactory = Callable[[Scenario], View]
"""Makes a session's view for a scenario."""
TrustFactory = Callable[[float], Any]
"""Makes the trust model (``tgld.episode.TrustModel``) for an HV of style gamma."""
StyleRefiner = Callable[[np.ndarray], float]
"""gamma read from a drive's trust-feature track (rows of ``tgld.trust.features.FEATURE_NAMES`` at the trust rate)."""
MIN_STYLE_FEATURE_ROWS = 10
"""A practice drive shorter than this many trust updates gives no refined gamma."""


class RenderPump:
    """Pushes the latest world to a view from its own thread, off the tick and outside the session lock.

    The loop only drops (world, hud) into a one-slot mailbox; a frame that is
    not drawn before the next one arrives is skipped (only the newest matters).
    """

    def __init__(self, view: View, name: str) -> None:
        self.view = view
        self._slot: tuple[World, dict[str, Any]] | None = None
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._stop = threading.Event()
        self.frames_drawn = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def post(self, world: World, hud: dict[str, Any]) -> None:
        """Offer a frame."""
        with self._lock:
            self._slot = (world, hud)
        self._ready.set()

    def _run(self) -> None:
        while True:
            self._ready.wait()
            self._ready.clear()
            with self._lock:
                frame, self._slot = self._slot, None
            if frame is not None:
                self.view.update(*frame)
                self.frames_drawn += 1
            if self._stop.is_set():
                return  # after drawing the last frame offered

    def close(self) -> None:
        """Draw the pending frame, stop the thread, then close the view."""
        self._stop.set()
        self._ready.set()
        self._thread.join()
        self.view.close()


@dataclass(frozen=True, slots=True)
class RuntimeParams:
    """Timing and behaviour of a session loop."""

    deadman_timeout_s: float = 0.5
    """Release all keys after this long without an input message [s]."""
    max_catchup_ticks: int = 3
    """Late ticks run back to back before missed deadlines are dropped."""
    pull_over_decel_mps2: float = 3.0
    """Deceleration applied to the HV after a trial ends [m/s^2]."""
    render_every_ticks: int = 1
    """Push the world to the view every this many ticks."""
    pedals: PedalParams = field(default_factory=PedalParams)
    """Keyboard pedal ramps and pedal-to-acceleration map."""


def scenario_with_rates(
    scenario: Scenario, sim_hz: float | None, decision_hz: float | None, trust_hz: float | None
) -> Scenario:
    """``scenario`` with any given rate replaced (the scenario's own otherwise)."""
    r = scenario.rates
    rates = Rates(sim_hz or r.sim_hz, decision_hz or r.decision_hz, trust_hz or r.trust_hz)
    for name, hz in (("decision_hz", rates.decision_hz), ("trust_hz", rates.trust_hz)):
        ratio = rates.sim_hz / hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            from tgld.errors import ParameterError

            raise ParameterError(f"{name}: {hz} Hz must divide sim_hz {rates.sim_hz} Hz into whole ticks")
    return replace(scenario, rates=rates)


@dataclass(frozen=True, slots=True)
class TickTiming:
    """When a tick ran against its deadline."""

    deadline_s: float
    """Deadline on the clock [s]."""
    start_s: float
    """When the tick started [s]."""
    missed: int
    """Deadlines dropped just before this tick."""

    @property
    def lateness_s(self) -> float:
        """Start minus deadline [s]."""
        return self.start_s - self.deadline_s


class TickPacer:
    """Fixed-rate deadlines on a clock, with the bounded catch-up described in the module docstring."""

    def __init__(self, clock: Clock, rate_hz: float, max_catchup_ticks: int) -> None:
        self.clock = clock
        self.rate_hz = rate_hz
        self.dt_s = 1.0 / rate_hz
        self.max_catchup_ticks = max_catchup_ticks
        self.missed_total = 0
        self.reset()

    def reset(self) -> None:
        """Make the next tick due now (after a pause: no catching up)."""
        # Deadlines are base + k / rate, not a running sum, so they do not drift by rounding.
        self._base_s = self.clock.now()
        self._k = 0

    @property
    def next_deadline_s(self) -> float:
        """When the next tick is due [s]."""
        return self._base_s + self._k / self.rate_hz

    def wait(self) -> TickTiming:
        """Sleep until the next deadline; return the timing of the tick about to run."""
        deadline = self.next_deadline_s
        self.clock.sleep_until(deadline)
        now = self.clock.now()
        late_s = now - deadline
        missed = 0
        if late_s > self.max_catchup_ticks * self.dt_s:
            missed = int(late_s // self.dt_s)
            self.missed_total += missed
        self._k += missed + 1
        return TickTiming(deadline, now, missed)


@dataclass(frozen=True, slots=True)
class InputMsg:
    """One input message as received (validated by the route)."""

    held: frozenset[str]
    """Key codes held (``KeyboardEvent.code``)."""
    throttle: float | None
    """Analog throttle in [0, 1], or None for the keyboard ramp."""
    brake: float | None
    """Analog brake in [0, 1], or None."""
    client_ts_ms: float | None
    """The page's timestamp (epoch ms)."""
    seq: int | None
    """The page's sequence number."""
    raw: str
    """The message text."""
    recv_clock_s: float = 0.0
    """Receive time on the runtime clock [s]."""
    recv_unix_ms: float = 0.0
    """Receive time (epoch ms)."""


@dataclass(slots=True)
class _TrialState:
    trial_id: str
    index: int
    step: Step
    attempt: int
    condition: str
    cfg: EpisodeConfig
    rng: np.random.Generator
    ep: EpisodeState
    world: World
    missed: int = 0
    pull_over_start_t_s: float | None = None
    status: str = "running"
    features: list[np.ndarray] = field(default_factory=list)


class SessionRuntime:
    """One session's mutable state and its loop thread."""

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
        gamma_policy: str = "practice",
        interrupt_after_s: float = 10.0,
        wall_ms: Callable[[], float] = lambda: time.time() * 1e3,
        gamma_refined: float | None = None,
        on_publish: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self.session_id = session_id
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
        self.writer = writer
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
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._resync = True

        self.phase = phase if phase is not None else phase_for_step(self.steps, start_step)
        self.step_index = start_step
        self.connections = 0
        self.trial: _TrialState | None = None
        self.version = 0
        """Bumped on every phase change, so pushers know when to send a new state."""

        self._held: frozenset[str] = frozenset()
        self._throttle: float | None = None
        self._brake: float | None = None
        self._pedals = PedalState()
        self._last_input_s: float | None = None
        self._deadman_released = True
        self.ticks = 0
        """Ticks run by this runtime (all trials)."""
        self._published: dict[str, Any] = {}
        self._publish()

    # -- calls from the web side (any thread) ----------------------------------------

    def submit_input(self, msg: InputMsg) -> None:
        """Stamp an input message with its receive time and queue it for the next tick; never blocks on the loop."""
        self.queue_input(replace(msg, recv_clock_s=self.clock.now(), recv_unix_ms=self._wall_ms()))

    def queue_input(self, msg: InputMsg) -> None:
        """Queue a message already stamped where it was received (a worker process gets them stamped)."""
        self._inputs.append(msg)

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
                if self.phase == "paused":
                    assert self._paused_at_s is not None
                    away_s = self.clock.now() - self._paused_at_s
                    if away_s > self.interrupt_after_s and self.trial is not None and self.trial.status == "paused":
                        self._interrupt(f"participant away {away_s:.1f} s (> {self.interrupt_after_s:g} s)")
                    else:
                        self._resume()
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
        """The participant's page has loaded its driving view: a waiting drive may start."""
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

    @property
    def current_step(self) -> Step | None:
        """The step the session is at (None past the last)."""
        return self.steps[self.step_index] if self.step_index < len(self.steps) else None

    def _maybe_start(self) -> None:
        if self.phase != "ready" or self.connections == 0 or not self._page_ready:
            return
        if self.view is not None and self.view.client_count() == 0:
            return  # the view's browser client is not connected yet; the idle loop looks again
        self._page_ready = False
        self._start_trial()

    def snapshot(self) -> dict[str, Any]:
        """What the participant page needs to know, as JSON-ready values.

        Lock-free: the loop publishes a fresh dict after every tick and phase
        change, so the event loop never waits for a tick in progress.
        """
        return dict(self._published)

    def _publish(self) -> None:
        tr = self.trial
        hv = _hv(tr.world) if tr is not None else None
        cur = self.current_step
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
        }
        if self._on_publish is not None:
            self._on_publish(self._published)

    # -- the loop ----------------------------------------------------------------

    def start(self) -> None:
        """Start the loop thread."""
        if self._thread is not None:
            raise RuntimeError("runtime already started")
        self._thread = threading.Thread(target=self.run, name=f"tgld-session-{self.session_id}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop, mark a running or paused trial interrupted, close the view."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            self._apply_inputs_idle()
            if self.trial is not None and self.phase in (*STEPPING_PHASES, "paused"):
                if self.trial.status in ("running", "paused"):
                    self._interrupt("server shutdown")
                else:  # ended, stopped during the pull-over: the drive step is complete
                    self._event("stopped", detail="server shutdown during pull-over")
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
                if self.phase == "ready":
                    self._maybe_start()  # the view's client may have connected since the page said ready
                stepping = self.phase in STEPPING_PHASES
                if not stepping:
                    self._apply_inputs_idle()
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

    # -- inside the lock ------------------------------------------------------------

    def _set_phase(self, phase: str) -> None:
        self.phase = phase
        self.version += 1
        self._publish()
        # The step pointer is written only where it moves (_move_to), never from a stale copy here.
        self.writer.update("sessions", self.session_id, {"phase": phase})
        self._render()

    def _move_to(self, index: int, phase: str, extra: dict[str, Any] | None = None) -> None:
        """Move the session to step ``index`` in ``phase``, durably before anyone is told.

        The API reads the step pointer from the database, so the batch is
        flushed before the new phase is published (the drive is over: no
        tick waits for this).
        """
        self.step_index = index
        self.writer.update("sessions", self.session_id, {"current_step": index, "phase": phase, **(extra or {})})
        self.writer.flush()
        self._set_phase(phase)

    def _start_trial(self) -> None:
        step_ = self.current_step
        assert step_ is not None and step_.kind in DRIVE_KINDS, step_
        index = self.step_index
        condition = step_.condition
        attempt = self.attempts.get(index, 0) + 1
        self.attempts[index] = attempt
        seed = secrets.randbits(63)
        rng = np.random.default_rng(seed)
        trust = self._trust_factory(self.gamma) if self._trust_factory is not None else None
        cfg = EpisodeConfig.from_scenario(self.scenario, controller=condition, hv_gamma=self.gamma, trust_model=trust)
        ep = start_episode(cfg, rng)
        tid = uuid.uuid4().hex
        n_before = sum(1 for s in self.steps[:index] if s.kind in DRIVE_KINDS)
        self.trial = _TrialState(tid, n_before, step_, attempt, condition, cfg, rng, ep, ep.world)
        self.writer.insert("trials", {
            "id": tid, "session_id": self.session_id, "index": n_before, "condition": condition,
            "controller": cfg.controller.name, "gamma": self.gamma, "trust_model": cfg.trust_model.name,
            "seed": seed, "status": "running",
            "end_reason": None, "started_at": _utc(self._wall_ms()), "ended_at": None,
            "sim_hz": self.scenario.rates.sim_hz, "ticks": 0, "missed_deadlines": 0,
            "step_index": index, "step_key": step_.key, "kind": step_.kind, "block": step_.block,
            "trial_in_block": step_.trial if step_.kind == "trial" else None, "attempt": attempt,
            "gamma_source": self.gamma_source, "style_label": label_for_gamma(self.protocol, self.gamma),
        })
        self._pedals = PedalState()
        self._held, self._throttle, self._brake = frozenset(), None, None
        self._deadman_released = True
        self._last_input_s = None
        self.writer.insert_many("samples", [{**r, "trial_id": tid} for r in sample_rows(ep.world)])
        for e in start_events(ep):
            self._event(e.kind, vid=e.vid, detail=e.detail, t_s=e.t_s)
        self._resync = True
        self._set_phase("driving")
        logger.info("session %d: step %d (%s, attempt %d) started", self.session_id, index, step_.key, attempt)

    def _pause(self) -> None:
        tr = self.trial
        assert tr is not None
        self._paused_from = self.phase
        # Keys held when the link dropped are not held any more when it comes back.
        self._held, self._throttle, self._brake = frozenset(), None, None
        self._pedals = PedalState()
        self._deadman_released = True
        if tr.status == "running":  # a trial that has ended keeps its final status through a pause
            tr.status = "paused"
            self.writer.update("trials", tr.trial_id, {"status": "paused"})
        self._event("pause", detail=f"participant disconnected during {self.phase}")
        self._paused_at_s = self.clock.now()
        self._set_phase("paused")

    def _resume(self) -> None:
        tr = self.trial
        assert tr is not None
        if tr.status == "paused":
            tr.status = "running"
            self.writer.update("trials", tr.trial_id, {"status": "running"})
        self._event("resume")
        self._resync = True
        self._set_phase(getattr(self, "_paused_from", "driving"))

    def _fail_trial(self, err: Exception) -> None:
        """A domain error inside a tick: record it, end the trial as interrupted, apply the protocol's policy.

        A repeat waits on the break screen, so a failing controller cannot
        spin; after ``max_attempts`` the session goes on.
        """
        logger.exception("session %d: trial failed", self.session_id)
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
        self._finish_trial("interrupted", reason[:64])
        self.trial = None
        nxt = step_after_interruption(self.protocol, tr.step, self.attempts.get(tr.step.index, 1))
        logger.info("session %d: step %d interrupted (%s); next step %d", self.session_id, tr.step.index, reason, nxt)
        if nxt == tr.step.index:
            self._move_to(nxt, "trial_end" if break_screen else "ready")
        else:
            self._move_to(nxt, self._arrival_phase(nxt))

    def _arrival_phase(self, index: int) -> str:
        # Between two drives the participant gets a break screen; otherwise the next page shows.
        phase = phase_for_step(self.steps, index)
        return "trial_end" if phase == "ready" else phase

    def _complete_drive_step(self) -> None:
        """The drive of the current step is over (the HV has stopped): refine gamma after practice, move on."""
        tr = self.trial
        assert tr is not None
        extra: dict[str, Any] = {}
        if tr.step.kind == "practice" and tr.status != "interrupted":
            extra = self._refine_gamma(tr)
        self._move_to(self.step_index + 1, self._arrival_phase(self.step_index + 1), extra)

    def _refine_gamma(self, tr: _TrialState) -> dict[str, Any]:
        """gamma from the practice drive's trajectory (``tgld.style``); the columns to store."""
        if self._style_refiner is None or len(tr.features) < MIN_STYLE_FEATURE_ROWS:
            logger.warning("session %d: no refined gamma (%d feature rows)", self.session_id, len(tr.features))
            return {}
        g = float(self._style_refiner(np.stack(tr.features)))
        self.gamma_refined = g
        self._event("gamma_refined", detail=f"gamma={g:.2f} from {len(tr.features)} trust-rate samples")
        out: dict[str, Any] = {"gamma_refined": g}
        if self.gamma_policy == "practice":
            self.gamma, self.gamma_source = g, "practice"
            out |= {"gamma": g, "gamma_source": "practice", "style_label": label_for_gamma(self.protocol, g)}
        logger.info("session %d: practice drive reads gamma %.2f (in use: %.2f from %s)",
                    self.session_id, g, self.gamma, self.gamma_source)
        return out

    def _finish_trial(self, status: str, reason: str) -> None:
        tr = self.trial
        assert tr is not None
        tr.status = status
        self.writer.update("trials", tr.trial_id, {
            "status": status, "end_reason": reason, "ended_at": _utc(self._wall_ms()),
            "ticks": tr.world.tick, "missed_deadlines": tr.missed,
        })
        trial_metrics.on_trial_end(self.writer, tr.trial_id, tr.world.tick, self.scenario)

    def _event(self, kind: str, *, vid: str = "", detail: str = "", t_s: float | None = None) -> None:
        tr = self.trial
        assert tr is not None
        self.writer.insert("events", {
            "trial_id": tr.trial_id, "tick": tr.world.tick, "t_s": tr.world.t_s if t_s is None else t_s,
            "kind": kind, "vid": vid or None, "detail": detail or None, "unix_ms": self._wall_ms(),
        })

    def _input_row(self, m: InputMsg, tick: int | None, applied_ms: float | None) -> dict[str, Any]:
        return {
            "session_id": self.session_id, "trial_id": self.trial.trial_id if self.trial is not None else None,
            "recv_unix_ms": m.recv_unix_ms, "client_ts_ms": m.client_ts_ms, "seq": m.seq,
            "held": sorted(m.held), "throttle": m.throttle, "brake": m.brake,
            "applied_tick": tick, "applied_unix_ms": applied_ms, "raw": m.raw,
        }

    def _apply_inputs_idle(self) -> None:
        """Store messages that arrive while no trial steps (nothing applies them)."""
        rows = []
        while self._inputs:
            m = self._inputs.popleft()
            self._held, self._throttle, self._brake = m.held, m.throttle, m.brake
            self._last_input_s = m.recv_clock_s
            rows.append(self._input_row(m, None, None))
        self.writer.insert_many("inputs", rows)

    def _tick(self, timing: TickTiming) -> None:
        tr = self.trial
        assert tr is not None
        t_work0 = self.clock.now()
        now_ms = self._wall_ms()
        tick = tr.world.tick + 1  # the tick whose state these inputs shape
        lane_req = 0
        rows = []
        prev = self._held
        while self._inputs:
            m = self._inputs.popleft()
            lr = lane_request(prev, m.held)
            lane_req = lane_req or lr
            prev = m.held
            self._throttle, self._brake = m.throttle, m.brake
            self._last_input_s = m.recv_clock_s
            rows.append(self._input_row(m, tick, now_ms))
        self._held = prev
        if rows:
            self._deadman_released = False
        elif (
            not self._deadman_released
            and self._last_input_s is not None
            and timing.start_s - self._last_input_s > self.params.deadman_timeout_s
        ):
            self._held, self._throttle, self._brake = frozenset(), None, None
            self._deadman_released = True
            self._event("deadman_release", detail=f"no input for {self.params.deadman_timeout_s} s")
        self.writer.insert_many("inputs", rows)

        tr.missed += timing.missed
        if self.phase == "driving":
            self._pedals = update_pedals(
                self._pedals, self._held, self._throttle, self._brake, self.dt_s, self.params.pedals
            )
            cmd = hv_command(self._pedals, lane_req, tr.ep.world, self.params.pedals)
            tr.ep, out = advance(tr.ep, tr.cfg, cmd, tr.rng)
            tr.world = tr.ep.world
            if tr.step.kind == "practice" and tr.world.tick % self.scenario.rates.ticks_per_trust_update == 0:
                tr.features.append(world_features(tr.world))
            for e in out.events:
                self._event(e.kind, vid=e.vid, detail=e.detail, t_s=e.t_s)
            if out.decision is not None:
                self._decision(out.decision)
        else:  # pull over: the HV brakes to a stop, everyone else follows IDM
            hv = _hv(tr.world)
            tr.world = step(tr.world, {hv.vid: Command(accel_mps2=-self.params.pull_over_decel_mps2)}, self.dt_s)

        self.writer.insert_many("samples", [{**r, "trial_id": tr.trial_id} for r in sample_rows(tr.world)])
        self.ticks += 1
        work_ms = (self.clock.now() - t_work0) * 1e3
        self.writer.insert("tick_timing", {
            "trial_id": tr.trial_id, "tick": tr.world.tick, "lateness_ms": timing.lateness_s * 1e3,
            "work_ms": work_ms, "missed_deadlines": timing.missed,
        })

        if self.phase == "driving" and tr.ep.ended:
            reason = tr.ep.end_reason
            self._finish_trial(END_REASON_STATUS.get(reason, reason), reason)
            tr.pull_over_start_t_s = tr.world.t_s
            self._event("pull_over")
            self._set_phase("pull_over")
        elif self.phase == "pull_over":
            hv = _hv(tr.world)
            assert tr.pull_over_start_t_s is not None
            if hv.speed_mps <= STOPPED_SPEED_MPS or tr.world.t_s - tr.pull_over_start_t_s >= MAX_PULL_OVER_S:
                self._event("stopped", vid=hv.vid, detail=f"speed_mps={hv.speed_mps:.3f}")
                self.writer.update("trials", tr.trial_id, {"ticks": tr.world.tick, "missed_deadlines": tr.missed})
                self._complete_drive_step()
                return
        if tr.world.tick % self.params.render_every_ticks == 0:
            self._render()
        self._publish()

    def _decision(self, d: Any) -> None:
        tr = self.trial
        assert tr is not None
        self.writer.insert("decisions", {
            "trial_id": tr.trial_id, "tick": d.tick, "t_s": d.t_s, "p_j": d.p_j, "gamma": d.gamma,
            "controller": d.controller, "chosen_action": d.chosen_action, "chosen_gap": d.chosen_gap,
            "accel_mps2": d.accel_mps2, "lane_change": bool(d.lane_change), "blinker": d.blinker,
            "override": d.override,
            # The long-format rows are built by the writer thread: up to 400 rows a decision
            # would cost the tick several milliseconds.
            "rows": Deferred(partial(compact_decision_rows, d)),
        })

    def _render(self) -> None:
        if self._pump is None or self.trial is None:
            return
        hv = _hv(self.trial.world)
        hud = {
            "phase": self.phase, "speed_mps": hv.speed_mps, "t_s": self.trial.world.t_s,
            "trial": drive_label(self.steps, self.trial.step.index),
            "throttle": self._pedals.throttle, "brake": self._pedals.brake,
        }
        self._pump.post(self.trial.world, hud)


def warm_up(scenario: Scenario, conditions: tuple[str, ...], trust_factory: TrustFactory | None, ticks: int) -> None:
    """Import and exercise every controller (and the trust model) once, before any session runs.

    Lazy imports and first-call set-up (torch, the controller modules) would
    otherwise land inside the first live ticks and hold the GIL for hundreds
    of milliseconds.
    """
    from tgld.hv_input import PedalParams as _P

    for condition in dict.fromkeys(conditions):
        trust = trust_factory(0.5) if trust_factory is not None else None
        cfg = EpisodeConfig.from_scenario(scenario, controller=condition, hv_gamma=0.5, trust_model=trust)
        rng = np.random.default_rng(0)
        ep = start_episode(cfg, rng)
        for _ in range(ticks):
            ep, _out = advance(ep, cfg, hv_command(PedalState(), 0, ep.world, _P()), rng)
            sample_rows(ep.world)


def _hv(world: World) -> Any:
    return next(v for v in world.vehicles if v.role == ROLE_HV)


def _utc(unix_ms: float):  # noqa: ANN202 - datetime
    import datetime as dt

    return dt.datetime.fromtimestamp(unix_ms / 1e3, dt.UTC)


DECISION_ROW_FIELDS = ("candidate_action", "candidate_gap", "quantity", "value")
"""What ``decisions.rows`` keeps of each long-format row; the rest repeats the decision's own columns."""


def compact_decision_rows(record: Any) -> list[list[Any]]:
    """The record's ``to_rows()`` as [candidate_action, candidate_gap, quantity, value] lists.

    Non-finite values become None (PostgreSQL's JSON refuses NaN).
    """
    out = []
    for r in record.to_rows():
        v = r["value"]
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out.append([r["candidate_action"], r["candidate_gap"], r["quantity"], v])
    return out


GC_PAUSE_WARN_MS = 20.0
"""Garbage-collector pauses at least this long are logged [ms]."""


def install_gc_monitor() -> Callable[[], None]:
    """Log every cyclic-GC pause of at least ``GC_PAUSE_WARN_MS``; returns the uninstaller.

    A collection stops every thread, so a long one shows up as lateness in
    every session at once; the log tells it apart from a slow tick.
    """
    import gc

    started: list[float] = [0.0]

    def callback(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            started[0] = time.perf_counter()
            return
        ms = (time.perf_counter() - started[0]) * 1e3
        if ms >= GC_PAUSE_WARN_MS:
            logger.warning("gc generation %d pause %.1f ms (%d collected)", info["generation"], ms, info["collected"])

    gc.callbacks.append(callback)
    return lambda: gc.callbacks.remove(callback)
