"""What the participant page reads about the end of a drive: the collision notice and the break screen.

The texts name the drive ("Practice drive", "Drive 2 of 6"), never its
condition (blinding). The page shows ``message`` of the state as it is; these
functions build it where it depends on how the last drive ended.
"""

from __future__ import annotations

from dataclasses import dataclass

COLLISION_MESSAGE = "Collision! Your car hit another vehicle. This drive is over; your car stops."
"""Shown while the cars come to rest after a collision (instead of the normal end-of-drive notice)."""


@dataclass(frozen=True, slots=True)
class EndedDrive:
    """The drive that has just ended, as the break screen reports it."""

    label: str
    """Its label ("Practice drive", "Drive 2 of 6")."""
    outcome: str
    """The trial's final status: ``completed``, ``timeout``, ``collision`` or ``interrupted``."""
    repeat: bool
    """The next drive runs the same step again (the protocol's repeat policy)."""


_OUTCOME_TEXT = {
    "completed": "is finished.",
    "timeout": "is finished.",
    "collision": "ended in a collision.",
    "interrupted": "was cut off by a technical problem.",
}


def break_message(ended: EndedDrive | None, next_label: str | None) -> str:
    """The break screen's text: which drive just ended, how, and what comes next."""
    parts: list[str] = []
    if ended is not None:
        parts.append(f"{ended.label} {_OUTCOME_TEXT.get(ended.outcome, 'is finished.')}")
        if ended.repeat:
            parts.append("This drive will be repeated.")
    if next_label is not None:
        again = " (again)" if ended is not None and ended.repeat else ""
        parts.append(f"Next: {next_label}{again}.")
    parts.append("Take a short break if you like, then press Continue.")
    return " ".join(parts)
