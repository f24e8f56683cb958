"""What a participant's page is told of its session: the state of a live runtime (the monitor's own fields
removed, the phase's message in the participant's words) or of a session without one, from its row.

Shared by the participant's HTTP routes (``server.api.participant``) and its websocket
(``server.api.participant_ws``).
"""

from __future__ import annotations

from typing import Any

from server import study, study_steps
from server.manager import PHASE_MESSAGES
from server.participant_text import COLLISION_MESSAGE
from server.runtime.interface import Runtime

MONITOR_ONLY_KEYS = ("p_j", "lateness_ms", "missed_deadlines", "last_input_unix_ms")
"""Snapshot fields for the researcher's monitor that the participant's page is not sent."""


def _state(rt: Runtime) -> dict[str, Any]:
    snap = rt.snapshot()
    for key in MONITOR_ONLY_KEYS:
        snap.pop(key, None)
    snap["sim_hz"] = rt.scenario.rates.sim_hz
    phase = snap["phase"]
    # A researcher's notice (a replaced link, a removed session) replaces the phase's own message; after a
    # collision the collision notice, on the break screen the text that names the drive that ended and the
    # next one (``server.participant_text``).
    notice = snap.pop("notice", None)
    break_text = snap.pop("break_message", None)
    snap["message"] = PHASE_MESSAGES[phase]
    if notice:
        snap["message"] = notice
    elif phase == "pull_over" and snap.get("collision"):
        snap["message"] = COLLISION_MESSAGE
    elif phase == "trial_end" and break_text:
        snap["message"] = break_text
    return snap


def _row_state(row, state) -> dict:
    """The state of a session that has no active runtime, from its row."""
    protocol, steps = study.session_protocol(row)
    phase = row.phase if row.phase in PHASE_MESSAGES else study_steps.phase_for_step(steps, row.current_step)
    cur = steps[row.current_step] if row.current_step < len(steps) else None
    return {
        "phase": phase,
        "step_index": row.current_step,
        "n_steps": len(steps),
        "step_kind": cur.kind if cur is not None else "end",
        "drive_label": study_steps.drive_label(steps, row.current_step),
        "n_trials": sum(1 for s in steps if s.kind == "trial"),
        "trial_index": study_steps.trial_number(steps, row.current_step),
        "trial_id": None,
        "attempt": None,
        "t_s": None,
        "speed_mps": None,
        "viser_port": None,
        "connections": 0,
        "version": 0,
        "sim_hz": state.scenario.rates.sim_hz,
        "message": PHASE_MESSAGES.get(phase, ""),
    }
