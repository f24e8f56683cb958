"""One fixed step of a running drive: its inputs, the episode or the pull-over, its rows and its end.

Called by the loop (``server.runtime.session``) with the session lock held, at the deadline the
pacer (``server.runtime.pacer``) gave.
"""

from __future__ import annotations

from server.runtime.pacer import TickTiming
from server.runtime.phases import END_REASON_STATUS, MAX_PULL_OVER_S, STOPPED_SPEED_MPS, hv_of
from server.runtime.transitions import SessionTransitions
from tgld.episode import advance
from tgld.hv_input import hv_command, update_pedals
from tgld.sim import step
from tgld.trust.features import world_features
from tgld.vehicle import Command

LATENESS_EWMA_ALPHA = 0.05
"""Weight of a tick's lateness in the monitor's average (about the last 20 ticks, 0.4 s at 50 Hz)."""


class SessionTick(SessionTransitions):
    """The tick of ``SessionRuntime`` (inside the lock)."""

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
