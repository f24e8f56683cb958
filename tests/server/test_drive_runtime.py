"""The participant's drive on a fake clock (issue 14): a crash ends the drive in contact and the protocol's
collision policy applies; the break screen names the drive that ended. No test sleeps."""

from __future__ import annotations

import dataclasses

from sqlalchemy import select
from sqlalchemy.orm import Session

from questionnaires import Step, load_protocol
from server.clock import FakeClock
from server.models import EventRow, Sample, Trial
from server.participant_text import COLLISION_MESSAGE
from server.persistence import BatchWriter
from server.runtime.input_path import InputMsg
from server.runtime.session import SessionRuntime
from tests.server.helpers import session_runtime
from tgld.scenario import load_scenario
from tgld.sim import CONTACT_TOLERANCE_M

PRACTICE_THEN_TRIAL = [
    Step(0, "practice", "practice:1", condition="gap_acceptance", trial=1),
    Step(1, "trial", "trial:b1:t1", condition="gap_acceptance", block=1, trial=1),
    Step(2, "end", "end"),
]


def _runtime(
    engine, clock, steps=PRACTICE_THEN_TRIAL, protocol=None, scenario=None
) -> tuple[SessionRuntime, BatchWriter]:
    return session_runtime(engine, clock, steps=steps, protocol=protocol, scenario=scenario)


def _hold_until(rt: SessionRuntime, clock: FakeClock, held: tuple[str, ...], phase_left: str, limit_s: float) -> None:
    """Hold ``held`` with a 10 Hz heartbeat until the session leaves ``phase_left`` (at most ``limit_s``)."""
    base_s = clock.now()
    for seq in range(1, round(limit_s / 0.1) + 1):
        if rt.phase != phase_left:
            return
        rt.submit_input(InputMsg(frozenset(held), None, None, 1000.0 + seq, seq, "{}"))
        rt.run(until_s=base_s + seq * 0.1)


def _crash(rt: SessionRuntime, clock: FakeClock) -> None:
    """Full throttle into the lead car: the drive ends in a collision."""
    rt.connect()
    rt.page_ready()
    assert rt.phase == "driving"
    _hold_until(rt, clock, ("ArrowUp",), "driving", 120.0)
    assert rt.phase == "pull_over" and rt.trial.status == "collision", rt.trial.status


def test_a_crash_shows_the_collision_message_and_the_cars_rest_in_contact(engine) -> None:
    from server.api.participant import _state

    clock = FakeClock()
    rt, writer = _runtime(engine, clock)
    _crash(rt, clock)
    state = _state(rt)
    assert state["collision"] is True and state["message"] == COLLISION_MESSAGE
    tid = rt.trial.trial_id
    # Throttle still held through the pull-over: the wreck ignores it and comes to rest.
    _hold_until(rt, clock, ("ArrowUp",), "pull_over", 30.0)
    assert rt.phase == "trial_end" and rt.step_index == 1, "default policy: continue"
    writer.flush()
    with Session(engine) as db:
        t = db.get(Trial, tid)
        assert t.status == "collision" and t.end_reason == "collision"
        (hit,) = db.scalars(select(EventRow).where(EventRow.trial_id == tid, EventRow.kind == "collision")).all()
        partner = hit.detail
        hit_tick = hit.tick
        rows = db.scalars(select(Sample).where(Sample.trial_id == tid, Sample.tick >= hit_tick)).all()
    size = {v.vid: (v.length_m, v.width_m) for v in rt.trial.world.vehicles}
    (la, wa), (lb, wb) = size[hit.vid], size[partner]
    by_tick: dict[int, dict[str, Sample]] = {}
    for r in rows:
        by_tick.setdefault(r.tick, {})[r.vid] = r
    assert len(by_tick) > 60, "the pull-over is stored"
    for tick, cars in by_tick.items():
        a, b = cars[hit.vid], cars[partner]
        overlap_m = min(0.5 * (la + lb) - abs(a.x_m - b.x_m), 0.5 * (wa + wb) - abs(a.y_m - b.y_m))
        assert overlap_m <= CONTACT_TOLERANCE_M, (tick, overlap_m)
    last = by_tick[max(by_tick)]
    assert last[hit.vid].speed_mps <= 0.05 and last[partner].speed_mps <= 0.05, "both at rest"


def test_the_repeat_policy_runs_a_crashed_drive_again_after_a_break_screen_that_says_so(engine) -> None:
    from server.api.participant import _state

    base = load_protocol()
    protocol = base.model_copy(
        update={"collided_trial": base.collided_trial.model_copy(update={"policy": "repeat", "max_attempts": 2})}
    )
    clock = FakeClock()
    rt, _ = _runtime(engine, clock, protocol=protocol)
    _crash(rt, clock)
    first = rt.trial.trial_id
    _hold_until(rt, clock, (), "pull_over", 30.0)
    assert rt.phase == "trial_end" and rt.step_index == 0, "the same drive step again"
    state = _state(rt)
    assert (state["ended_label"], state["ended_outcome"], state["repeat"]) == ("Practice drive", "collision", True)
    assert state["message"].startswith("Practice drive ended in a collision. This drive will be repeated.")
    assert "Next: Practice drive (again)." in state["message"]
    assert rt.request_next() and rt.phase == "ready"
    rt.page_ready()
    assert rt.phase == "driving" and rt.trial.attempt == 2 and rt.trial.trial_id != first
    # The second crash uses up max_attempts: the session goes on to the trial.
    _hold_until(rt, clock, ("ArrowUp",), "driving", 120.0)
    _hold_until(rt, clock, (), "pull_over", 30.0)
    assert rt.phase == "trial_end" and rt.step_index == 1
    assert _state(rt)["repeat"] is False and "Next: Drive 1 of 1." in _state(rt)["message"]


def test_the_break_screen_names_the_drive_that_ended_and_the_next_one(engine) -> None:
    from server.api.participant import _state

    clock = FakeClock()
    rt, _ = _runtime(engine, clock, scenario=dataclasses.replace(load_scenario(), timeout_s=2.0))
    rt.connect()
    rt.page_ready()
    rt.run(until_s=30.0)
    assert rt.phase == "trial_end" and rt.step_index == 1
    state = _state(rt)
    assert state["ended_label"] == "Practice drive" and state["drive_label"] == "Drive 1 of 1"
    assert state["message"] == (
        "Practice drive is finished. Next: Drive 1 of 1. Take a short break if you like, then press Continue."
    )
    assert state["collision"] is False


# -- fair pedals: keys and axes ramp alike (tgld.hv_input) -------------------------------------------


def _press(rt: SessionRuntime, clock: FakeClock, seconds: float, held=(), brake=None, throttle=None) -> float:
    """Send the input at 10 Hz for ``seconds``; the largest brake position reached."""
    peak = 0.0
    base_s = rt.pacer.next_deadline_s
    for k in range(1, round(seconds / 0.1) + 1):
        rt.submit_input(InputMsg(frozenset(held), throttle, brake, None, None, "{}"))
        rt.run(until_s=base_s + k * 0.1)  # six ticks of 1/60 s
        peak = max(peak, rt.input.pedals.brake)
    return peak


def _hv_decel_mps2(rt: SessionRuntime) -> float:
    return -next(v for v in rt.trial.world.vehicles if v.role == "hv").accel_mps2


def test_a_tap_brakes_gently_a_hold_firmly_and_a_full_brake_needs_a_deliberate_hold(engine) -> None:
    clock = FakeClock()
    rt, _ = _runtime(engine, clock)
    rt.connect()
    rt.page_ready()
    p = rt.params.pedals
    # A 0.2 s tap: under 1 m/s^2.
    peak = _press(rt, clock, 0.2, held=("ArrowDown",))
    assert 0.05 < peak < 0.1
    assert peak * p.full_brake_decel_mps2 < 1.0
    _press(rt, clock, 1.0)  # released: the pedal is back up within 0.5 s
    assert rt.input.pedals.brake == 0.0
    # A 1 s hold: the comfortable 3.4 m/s^2 (AASHTO), not yet an emergency stop.
    _press(rt, clock, 1.0, held=("ArrowDown",))
    assert abs(rt.input.pedals.brake * p.full_brake_decel_mps2 - 3.4) < 0.2
    assert abs(_hv_decel_mps2(rt) - 3.4) < 0.3
    # Full braking only after about 2.35 s of holding.
    _press(rt, clock, 1.0, held=("ArrowDown",))
    assert rt.input.pedals.brake < 1.0
    _press(rt, clock, 0.5, held=("ArrowDown",))
    assert rt.input.pedals.brake == 1.0


def test_an_analog_brake_slammed_to_full_ramps_like_the_key(engine) -> None:
    clock = FakeClock()
    rt, _ = _runtime(engine, clock)
    rt.connect()
    rt.page_ready()
    peak = _press(rt, clock, 0.2, brake=1.0)
    assert 0.05 < peak < 0.1, "a trigger pulled all the way brakes no harder at first than a key"
    _press(rt, clock, 2.5, brake=0.5)
    assert rt.input.pedals.brake == 0.5, "an analog pedal holds the position it is at"
    _press(rt, clock, 0.1, brake=0.0)
    assert abs(rt.input.pedals.brake - (0.5 - 0.2)) < 0.05, "and releases at the key's rate"
    # Throttle alike: rise 0.5/s.
    _press(rt, clock, 1.0, brake=0.0, throttle=1.0)
    assert abs(rt.input.pedals.throttle - 0.5) < 0.05
