"""The rows a session writes: its trials, their events, samples, inputs, decisions and tick timing.

Everything goes through the session's ``BatchWriter`` (never a database call
on the tick); this module is the one place that knows the column names.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

from server.models import utcnow
from server.persistence import BatchWriter, Deferred
from server.runtime.decision_rows import compact_decision_rows
from server.runtime.input_path import InputMsg
from server.runtime.pacer import TickTiming
from server.runtime.phases import TrialState
from tgld.controllers import DecisionRecord
from tgld.episode import sample_rows


class SessionRows:
    """Writes one session's rows through its batched writer."""

    def __init__(self, writer: BatchWriter, session_id: int, wall_ms: Callable[[], float]) -> None:
        self.writer = writer
        self.session_id = session_id
        self._wall_ms = wall_ms

    def session(self, values: dict[str, Any], *, flush: bool = False, at_step: int | None = None) -> None:
        """Update the session's row; with ``flush`` the batch is written before this returns. With
        ``at_step`` the update applies only while the row's step pointer is still there (a phase write
        queued at step k never lands after the API has moved the session past k: ``runtime/phases.py``).
        A move of ``current_step`` stamps ``step_started_at`` (the monitor's time on the step)."""
        if "current_step" in values:
            values = {**values, "step_started_at": utcnow()}
        where = None if at_step is None else {"current_step": at_step}
        self.writer.update("sessions", self.session_id, values, where=where)
        if flush:
            self.writer.flush()

    def trial_started(
        self, tr: TrialState, *, seed: int, gamma: float, gamma_source: str, style_label: str, sim_hz: float
    ) -> None:
        """The trial's row, and its first samples."""
        step = tr.step
        self.writer.insert(
            "trials",
            {
                "id": tr.trial_id,
                "session_id": self.session_id,
                "index": tr.index,
                "condition": tr.condition,
                "controller": tr.cfg.controller.name,
                "gamma": gamma,
                "trust_model": tr.cfg.trust_model.name,
                "seed": seed,
                "status": "running",
                "end_reason": None,
                "started_at": utcnow(),
                "ended_at": None,
                "sim_hz": sim_hz,
                "ticks": 0,
                "missed_deadlines": 0,
                "step_index": step.index,
                "step_key": step.key,
                "kind": step.kind,
                "block": step.block,
                "trial_in_block": step.trial if step.kind == "trial" else None,
                "attempt": tr.attempt,
                "gamma_source": gamma_source,
                "style_label": style_label,
            },
        )
        self.samples(tr)

    def trial_status(self, tr: TrialState, status: str) -> None:
        """The trial's status changed (paused, running again)."""
        tr.status = status
        self.writer.update("trials", tr.trial_id, {"status": status})

    def trial_ended(self, tr: TrialState, status: str, reason: str) -> None:
        """The trial's final status, end reason, end time and counts."""
        tr.status = status
        self.writer.update(
            "trials",
            tr.trial_id,
            {
                "status": status,
                "end_reason": reason,
                "ended_at": utcnow(),
                "ticks": tr.world.tick,
                "missed_deadlines": tr.missed,
            },
        )

    def trial_counts(self, tr: TrialState) -> None:
        """The trial's tick and missed-deadline counts (after its pull-over)."""
        self.writer.update("trials", tr.trial_id, {"ticks": tr.world.tick, "missed_deadlines": tr.missed})

    def event(self, tr: TrialState, kind: str, *, vid: str = "", detail: str = "", t_s: float | None = None) -> None:
        """An event of the trial, at its current tick."""
        self.writer.insert(
            "events",
            {
                "trial_id": tr.trial_id,
                "tick": tr.world.tick,
                "t_s": tr.world.t_s if t_s is None else t_s,
                "kind": kind,
                "vid": vid or None,
                "detail": detail or None,
                "unix_ms": self._wall_ms(),
            },
        )

    def samples(self, tr: TrialState) -> None:
        """One sample row per vehicle of the trial's world."""
        self.writer.insert_many("samples", [{**r, "trial_id": tr.trial_id} for r in sample_rows(tr.world)])

    def inputs(self, msgs: list[InputMsg], trial_id: str | None, tick: int | None, applied_ms: float | None) -> None:
        """Input messages with the tick that applied them (None: nothing did)."""
        self.writer.insert_many(
            "inputs",
            [
                {
                    "session_id": self.session_id,
                    "trial_id": trial_id,
                    "recv_unix_ms": m.recv_unix_ms,
                    "client_ts_ms": m.client_ts_ms,
                    "connection_id": m.connection_id,
                    "seq": m.seq,
                    "held": sorted(m.held),
                    "throttle": m.throttle,
                    "brake": m.brake,
                    "applied_tick": tick,
                    "applied_unix_ms": applied_ms,
                    "raw": m.raw,
                }
                for m in msgs
            ],
        )

    def tick_timing(self, tr: TrialState, timing: TickTiming, work_ms: float) -> None:
        """When the tick ran against its deadline, and how long its work took."""
        self.writer.insert(
            "tick_timing",
            {
                "trial_id": tr.trial_id,
                "tick": tr.world.tick,
                "lateness_ms": timing.lateness_s * 1e3,
                "work_ms": work_ms,
                "missed_deadlines": timing.missed,
            },
        )

    def decision(self, tr: TrialState, d: DecisionRecord) -> None:
        """A controller decision."""
        self.writer.insert(
            "decisions",
            {
                "trial_id": tr.trial_id,
                "tick": d.tick,
                "t_s": d.t_s,
                "p_j": d.p_j,
                "gamma": d.gamma,
                "controller": d.controller,
                "chosen_action": d.chosen_action,
                "chosen_gap": d.chosen_gap,
                "accel_mps2": d.accel_mps2,
                "lane_change": bool(d.lane_change),
                "blinker": d.blinker,
                "override": d.override,
                # The long-format rows are built by the writer thread: up to 400 rows a decision
                # would cost the tick several milliseconds.
                "rows": Deferred(partial(compact_decision_rows, d)),
            },
        )
