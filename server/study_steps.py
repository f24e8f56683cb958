"""A session's steps as the server reads them: their phases, the labels a participant sees, their stored form.

Pure functions of the expanded steps (``questionnaires.expand_steps``) and the protocol: no
database, no runtime. The session runtime, the participant routes, the monitor and crash recovery
all read the steps through them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from questionnaires import Protocol, Step

DRIVE_KINDS = frozenset({"practice", "trial"})
"""Step kinds the session runtime drives."""
FORM_KINDS = frozenset({"consent", "questionnaire"})
"""Step kinds answered through the API."""
GAMMA_LABELS = {0.3: "defensive", 0.5: "normal", 0.7: "aggressive"}
"""Style label of the paper's gammas, for a gamma the protocol's bands do not list (a classifier reading)."""


def step_to_dict(step: Step) -> dict[str, Any]:
    """A step as stored in ``sessions.steps``."""
    return dataclasses.asdict(step)


def step_from_dict(d: Mapping[str, Any]) -> Step:
    """The inverse of ``step_to_dict``."""
    return Step(**d)


def phase_for_step(steps: list[Step], index: int) -> str:
    """The session phase on arriving at step ``index``: ready (a drive), questionnaire or done."""
    if index >= len(steps):
        return "done"
    kind = steps[index].kind
    if kind in DRIVE_KINDS:
        return "ready"
    return "done" if kind == "end" else "questionnaire"


def drive_label(steps: list[Step], index: int) -> str | None:
    """What the participant reads about a drive step: "Practice drive" or "Drive 2 of 6" (never the condition)."""
    if index >= len(steps) or steps[index].kind not in DRIVE_KINDS:
        return None
    step = steps[index]
    if step.kind == "practice":
        n = sum(1 for s in steps if s.kind == "practice")
        return "Practice drive" + (f" {step.trial} of {n}" if n > 1 else "")
    trials = [s.index for s in steps if s.kind == "trial"]
    return f"Drive {trials.index(step.index) + 1} of {len(trials)}"


def trial_number(steps: list[Step], index: int) -> int | None:
    """0-based number of a trial step among the trial steps (practice and pages: None)."""
    if index >= len(steps) or steps[index].kind != "trial":
        return None
    return [s.index for s in steps if s.kind == "trial"].index(index)


def label_for_gamma(protocol: Protocol, gamma: float) -> str:
    """Style label of ``gamma``: the protocol's band with this gamma, else the paper's name for it."""
    for g, label in zip(protocol.style.gammas, protocol.style.labels, strict=True):
        if abs(g - gamma) < 1e-9:
            return label
    nearest = min(GAMMA_LABELS, key=lambda g: abs(g - gamma))
    return GAMMA_LABELS[nearest]
