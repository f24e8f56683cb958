"""A session's state and what it shows: the published snapshot, the view's HUD, the trial's events.

``SessionRuntime`` (``server.runtime.session``) is built in layers, one concern a module, each a
subclass of the one before:

- ``session_state.SessionState``: the session's fields, the snapshot the web side reads lock-free
  (``_publish``), the HUD posted to the render pump (``_render``) and the trial's event rows;
- ``transitions.SessionTransitions``: the phase changes, from the start of a drive to its end and
  the protocol's policies after it;
- ``tick.SessionTick``: one fixed step of the running drive (inputs, the episode, the pull-over);
- ``session.SessionRuntime``: the calls of the web side and the loop thread.

The lock rule: ``SessionRuntime``'s public calls and its loop take the session lock; every method of
the three lower layers is called with that lock held and never takes it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from questionnaires import Protocol as StudyProtocolModel
from questionnaires import Step
from server.clock import Clock
from server.logs import session_logger
from server.participant_text import EndedDrive, break_message
from server.persistence import BatchWriter
from server.runtime.input_path import InputMsg, InputState
from server.runtime.pacer import TickPacer
from server.runtime.params import RuntimeParams, StyleRefiner, TrustFactory
from server.runtime.phases import TrialState, hv_of
from server.runtime.render_pump import RenderPump, View, ViewFactory
from server.runtime.session_rows import SessionRows
from server.settings import GammaPolicy
from server.study_steps import drive_label, phase_for_step, trial_number
from tgld.scenario import Scenario

logger = logging.getLogger("server.runtime.session")
"""Every layer's records go out under the session module's name (``self.log``), as before the split."""

HUD_LEGEND = "Blue car: yours · orange car: the automated car that merges"
"""The HUD's line under the speed, in place of viser's key list (the page's footer or practice card lists
the keys, and its notice box the task and the end of a drive: each shows once)."""


def _wall_ms() -> float:
    return time.time() * 1e3


class SessionState:
    """One session's mutable state (the lock's fields included), its snapshot and its HUD."""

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

    def _trial_id(self) -> str | None:
        tr = self.trial
        return tr.trial_id if tr is not None else None

    @property
    def current_step(self) -> Step | None:
        """The step the session is at (None past the last)."""
        return self.steps[self.step_index] if self.step_index < len(self.steps) else None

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

    def _event(self, kind: str, *, vid: str = "", detail: str = "", t_s: float | None = None) -> None:
        assert self.trial is not None
        self.rows.event(self.trial, kind, vid=vid, detail=detail, t_s=t_s)
