"""The phases of a session and the state of its current trial.

Steps: the runtime follows the session's protocol steps
(``questionnaires.Step``) and drives the drive steps (practice and trial);
questionnaire steps are answered through the API, which moves the step on
with ``advance_to``. Phases: ``questionnaire`` (a page of the API; nothing
runs) or ``ready`` (a drive step, waiting) -> ``driving`` -> ``pull_over``
(the drive has ended: merge done and settled, timeout or collision; the HV
brakes to a stop while the others drive on under IDM) -> the step is
complete and the session moves to the next step: its page
(``questionnaire``), ``done``, or ``trial_end`` when the next step is another
drive (a break screen; the participant continues with ``request_next``).
A disconnect during ``driving`` or ``pull_over`` makes it ``paused``.

Who writes ``sessions.phase`` (and ``current_step``): the owner of the step the
session is at. The answers API owns questionnaire and consent steps: it stores
the answers and moves the pointer and the phase on in one transaction, then
tells the runtime (``advance_to``, which writes nothing). The runtime owns drive
steps: it moves the pointer after a drive (``_move_to``, flushed before it is
published) and writes each phase change within a drive. Every runtime phase
write goes through the batched writer *guarded by its step* (``current_step =
k``), so a phase change queued at step k that is flushed after the API moved
the session on to k+1 changes nothing: the delayed flush can no longer put a
stale ``questionnaire`` over the API's ``ready`` (issue 15).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from questionnaires import Step
from server.study_steps import phase_for_step
from tgld.episode import EpisodeConfig, EpisodeState
from tgld.sim import World
from tgld.vehicle import ROLE_HV, Vehicle

Phase = Literal["questionnaire", "ready", "driving", "paused", "pull_over", "trial_end", "done", "held", "closed"]
"""A session phase."""
PHASES: tuple[Phase, ...] = (
    "questionnaire",
    "ready",
    "driving",
    "paused",
    "pull_over",
    "trial_end",
    "done",
    "held",
    "closed",
)
"""Every session phase, in the order a session meets them; the last two only by a researcher's steering:
``held`` (the researcher interrupted the drive; it waits for a repeat or a skip) and ``closed``."""
STEPPING_PHASES: frozenset[str] = frozenset({"driving", "pull_over"})
"""Phases in which the loop ticks."""

END_REASON_STATUS = {"merged": "completed", "timeout": "timeout", "collision": "collision"}
"""Trial status for each of the library's end reasons."""

STOPPED_SPEED_MPS = 0.05
"""The HV counts as stopped below this speed [m/s]."""
MAX_PULL_OVER_S = 15.0
"""Longest pull-over before the end screen shows anyway [s]."""
MIN_STYLE_FEATURE_ROWS = 10
"""A practice drive shorter than this many trust updates gives no refined gamma."""


@dataclass(slots=True)
class TrialState:
    """The trial a session is driving (or has paused, or is pulling over in)."""

    trial_id: str
    """The ``trials`` row's id."""
    index: int
    """Drives before this one in the protocol (from 0)."""
    step: Step
    """The protocol step it drives."""
    attempt: int
    """Attempt at this step, from 1."""
    condition: str
    """The SV controller (never shown to the participant)."""
    cfg: EpisodeConfig
    """The episode's configuration."""
    rng: np.random.Generator
    """The episode's random stream."""
    ep: EpisodeState
    """The episode as the library steps it."""
    world: World
    """The world shown (the episode's, or the pull-over's after the episode ended)."""
    missed: int = 0
    """Deadlines dropped during this trial."""
    pull_over_start_t_s: float | None = None
    """Sim time the pull-over began [s]."""
    status: str = "running"
    """The trial row's status as last written."""
    features: list[npt.NDArray[np.float64]] = field(default_factory=list)
    """Trust-feature rows of a practice drive (for the refined gamma)."""


def arrival_phase(steps: list[Step], index: int) -> str:
    """The phase a session arrives in at step ``index`` after a drive: a break screen between two drives."""
    phase = phase_for_step(steps, index)
    return "trial_end" if phase == "ready" else phase


def hv_of(world: World) -> Vehicle:
    """The human-driven vehicle of ``world``."""
    return next(v for v in world.vehicles if v.role == ROLE_HV)
