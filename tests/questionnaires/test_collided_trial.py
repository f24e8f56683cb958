"""The protocol's collided_trial policy (issue 14): continue by default, or repeat up to max_attempts."""

from __future__ import annotations

import pytest

from questionnaires import Step, load_protocol, step_after_collision
from questionnaires.errors import ProtocolError

TRIAL = Step(5, "trial", "trial:b1:t1", condition="tgld", block=1, trial=1)


def test_the_default_protocol_continues_after_a_collision() -> None:
    p = load_protocol()
    assert p.collided_trial.policy == "continue"
    assert step_after_collision(p, TRIAL, 1) == 6


def test_repeat_runs_the_drive_again_until_max_attempts() -> None:
    base = load_protocol()
    p = base.model_copy(
        update={"collided_trial": base.collided_trial.model_copy(update={"policy": "repeat", "max_attempts": 2})}
    )
    assert step_after_collision(p, TRIAL, 1) == 5
    assert step_after_collision(p, TRIAL, 2) == 6


def test_only_a_drive_can_collide() -> None:
    with pytest.raises(ProtocolError):
        step_after_collision(load_protocol(), Step(1, "questionnaire", "q", instrument_id="demographics"), 1)
