"""A session's phase changes: a drive's start, pause, resume and end, and what runs after it.

Start of a drive: a drive step's trial starts only when the participant's
page has reported ``ready`` (``page_ready``: its driving view has loaded) and,
when the session has a view, the participant's own main view has a client
(``main_client_count``: spectators and mirrors do not count, and the view's
port is reachable only through the app's token-checked proxy). Before, the
world does not exist and no clock runs, so a page still loading (viser's
software rendering delayed its first heartbeats by seconds) cannot lose
keys to the dead-man or miss the start of the drive.

Every trial ends in ``_end_trial``, whatever the reason. The phases
themselves are in ``server.runtime.phases``.

Every method here is called with the session lock held (``server.runtime.session_state``).
"""

from __future__ import annotations

import secrets
import uuid
from typing import Any

import numpy as np

from questionnaires import step_after_collision, step_after_interruption
from server import trial_metrics
from server.participant_text import EndedDrive
from server.runtime.input_path import InputState
from server.runtime.phases import MIN_STYLE_FEATURE_ROWS, TrialState, arrival_phase
from server.runtime.session_state import SessionState
from server.study_steps import DRIVE_KINDS, drive_label, label_for_gamma
from tgld.episode import EpisodeConfig, start_episode, start_events


class SessionTransitions(SessionState):
    """The phase changes of ``SessionRuntime`` (inside the lock)."""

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
