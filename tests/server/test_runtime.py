"""The session loop on a fake clock: rate, lateness, catch-up, dead-man, trial flow. No test sleeps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from questionnaires import Step, load_protocol
from server.clock import FakeClock
from server.models import EventRow, InputMessage, Sample, TickTiming, Trial
from server.persistence import BatchWriter
from server.runtime.input_path import InputMsg
from server.runtime.pacer import TickPacer
from server.runtime.params import RuntimeParams
from server.runtime.session import SessionRuntime
from tests.server.helpers import seed_session, session_runtime
from tgld.scenario import load_scenario

DT_S = 1.0 / 60.0


TWO_DRIVES = [
    Step(0, "trial", "trial:b1:t1", condition="gap_acceptance", block=1, trial=1),
    Step(1, "trial", "trial:b1:t2", condition="gap_acceptance", block=1, trial=2),
    Step(2, "end", "end"),
]
"""Two drives and the end page: the runtime's part of a protocol."""


_seed_session = seed_session  # other test modules import it from here


def _runtime(engine, clock, *, scenario=None, steps=TWO_DRIVES, **params) -> tuple[SessionRuntime, BatchWriter]:
    return session_runtime(engine, clock, steps=steps, scenario=scenario, params=RuntimeParams(**params))


def _ticks_run(engine, writer: BatchWriter) -> int:
    """Ticks the runtimes have run so far: one ``tick_timing`` row each."""
    writer.flush()
    with Session(engine) as db:
        return db.scalar(select(func.count()).select_from(TickTiming))


def _start(rt: SessionRuntime) -> None:
    """Connect as the page does and report it ready: the drive starts."""
    rt.connect()
    rt.page_ready()
    assert rt.phase == "driving"


def _msg(held: tuple[str, ...], seq: int) -> InputMsg:
    return InputMsg(frozenset(held), None, None, 1000.0 + seq, seq, f'{{"seq": {seq}}}')


def test_pacer_runs_exactly_the_ticks_of_the_simulated_time() -> None:
    clock = FakeClock(start_s=100.0)
    pacer = TickPacer(clock, 60.0, max_catchup_ticks=3)
    timings = []
    while pacer.next_deadline_s < 100.0 + 10.0:
        timings.append(pacer.wait())
    assert len(timings) == 600
    assert all(t.lateness_s == 0.0 and t.missed == 0 for t in timings)
    assert timings[-1].deadline_s == pytest.approx(100.0 + 599 * DT_S)


def test_pacer_catches_up_a_short_stall_and_drops_a_long_one() -> None:
    clock = FakeClock()
    pacer = TickPacer(clock, 60.0, max_catchup_ticks=3)
    pacer.wait()
    clock.advance(2.5 * DT_S)  # a tick that worked 2.5 periods: within the catch-up budget
    late = [pacer.wait() for _ in range(3)]
    assert [t.missed for t in late] == [0, 0, 0]
    assert late[0].lateness_s == pytest.approx(1.5 * DT_S)
    assert late[1].lateness_s == pytest.approx(0.5 * DT_S), "run back to back until on time"
    assert late[2].lateness_s == 0.0
    clock.advance(0.1)  # a 100 ms stall: more than 3 periods late
    t = pacer.wait()
    assert t.missed == 5 and pacer.missed_total == 5
    nxt = pacer.wait()
    assert nxt.lateness_s < DT_S, "after the skip the schedule is on time again"
    assert nxt.deadline_s - t.deadline_s == pytest.approx(6 * DT_S)


def test_loop_keeps_its_rate_and_stores_every_ticks_lateness(engine) -> None:
    # The OS wakes the thread 1 ms late on the first 30 ticks, on time afterwards.
    clock = FakeClock(wake_delays_s=[0.001] * 30)
    rt, writer = _runtime(engine, clock)
    _start(rt)
    rt.run(until_s=10.0)
    writer.flush()
    assert _ticks_run(engine, writer) == 600
    with Session(engine) as db:
        rows = db.scalars(select(TickTiming).order_by(TickTiming.tick)).all()
        assert [r.tick for r in rows] == list(range(1, 601))
        assert [round(r.lateness_ms, 6) for r in rows[:30]] == [1.0] * 30
        assert all(r.lateness_ms == 0.0 for r in rows[30:])
        assert sum(r.missed_deadlines for r in rows) == 0
        n = db.scalar(select(func.count()).select_from(Sample))
        assert n == 601 * 4, "every vehicle at every tick plus the start"


def test_dead_man_releases_keys_after_half_a_second_of_silence(engine) -> None:
    clock = FakeClock()
    rt, writer = _runtime(engine, clock)
    _start(rt)
    rt.submit_input(_msg(("ArrowUp",), 1))
    rt.run(until_s=0.5)
    assert rt.input.held == frozenset({"ArrowUp"})
    rt.run(until_s=0.52)
    assert rt.input.held == frozenset(), "released once the last message is older than 0.5 s"
    writer.flush()
    with Session(engine) as db:
        (ev,) = db.scalars(select(EventRow).where(EventRow.kind == "deadman_release")).all()
        assert 0.5 < ev.t_s <= 0.5 + 2 * DT_S


def test_heartbeat_keeps_the_keys_held(engine) -> None:
    clock = FakeClock()
    rt, writer = _runtime(engine, clock)
    _start(rt)
    seq = 0
    for k in range(20):  # 10 Hz heartbeat for 2 s
        seq += 1
        rt.submit_input(_msg(("ArrowUp",), seq))
        rt.run(until_s=(k + 1) / 10)
    assert rt.input.held == frozenset({"ArrowUp"})
    writer.flush()
    with Session(engine) as db:
        assert db.scalar(select(func.count()).where(EventRow.kind == "deadman_release")) == 0
        assert db.scalar(select(func.count()).select_from(InputMessage)) == 20
        ticks = db.scalars(select(InputMessage.applied_tick).order_by(InputMessage.seq)).all()
        assert ticks == [1 + 6 * k for k in range(20)], "each message is applied by the next tick"


def test_a_key_pressed_and_released_within_one_tick_still_changes_lane(engine) -> None:
    clock = FakeClock()
    rt, _ = _runtime(engine, clock)
    _start(rt)
    rt.run(until_s=0.1)
    rt.submit_input(_msg(("ArrowLeft",), 1))
    rt.submit_input(_msg((), 2))
    rt.run(until_s=0.2)
    hv = next(v for v in rt.trial.world.vehicles if v.role == "hv")
    assert hv.plan is not None and hv.target_lane == hv.plan.to_lane == 2


def test_trial_flow_timeout_pull_over_end_screen_next_done(engine) -> None:
    scenario = dataclasses.replace(load_scenario(), timeout_s=2.0)
    clock = FakeClock()
    rt, writer = _runtime(engine, clock, scenario=scenario)
    _start(rt)
    rt.run(until_s=2.0 + 0.5 * DT_S)
    assert rt.phase == "pull_over"
    rt.run(until_s=30.0)
    assert rt.phase == "trial_end", "the HV stopped; a break screen before the next drive; the loop idles"
    assert rt.step_index == 1, "the drive step is complete"
    hv = next(v for v in rt.trial.world.vehicles if v.role == "hv")
    assert hv.speed_mps <= 0.05
    ticks_at_end = _ticks_run(engine, writer)
    rt.run(until_s=40.0)
    assert _ticks_run(engine, writer) == ticks_at_end, "nothing steps on the end screen"
    assert rt.request_next() and rt.phase == "ready", "the next drive waits for the page"
    rt.page_ready()
    assert rt.phase == "driving" and rt.trial.index == 1
    assert not rt.request_next(), "no continue while driving"
    rt.run(until_s=clock.now() + 20.0)
    assert rt.phase == "done" and rt.step_index == 2, "the last drive leads to the end page"
    writer.flush()
    with Session(engine) as db:
        trials = db.scalars(select(Trial).order_by(Trial.index)).all()
        assert [(t.index, t.status, t.end_reason) for t in trials] == [
            (0, "timeout", "timeout"),
            (1, "timeout", "timeout"),
        ]
        kinds = [
            e.kind for e in db.scalars(select(EventRow).where(EventRow.trial_id == trials[0].id).order_by(EventRow.id))
        ]
        assert kinds[0] == "start" and kinds[-3:] == ["end", "pull_over", "stopped"]


def test_decision_records_are_stored_whole_and_export_in_long_format(engine) -> None:
    import csv
    import io

    from server import export
    from server.models import Decision

    clock = FakeClock()
    rt, writer = _runtime(engine, clock)
    records = []
    real_decision = rt.rows.decision
    rt.rows.decision = lambda tr, d: (records.append(d), real_decision(tr, d))
    _start(rt)
    rt.run(until_s=1.0)
    writer.flush()
    assert len(records) == 10, "10 Hz decisions over 1 s"
    with Session(engine) as db:
        stored = db.scalars(select(Decision).order_by(Decision.id)).all()
        assert [d.tick for d in stored] == [r.tick for r in records]
        assert [len(d.rows) for d in stored] == [len(r.to_rows()) for r in records]
    decisions = list(csv.DictReader(io.StringIO("".join(export.iter_csv(engine, "decisions")))))
    assert [int(d["tick"]) for d in decisions] == [r.tick for r in records], "one row per decision"
    text = "".join(export.iter_csv(engine, "decision_values"))
    rows = list(csv.DictReader(io.StringIO(text)))
    expected = [row for r in records for row in r.to_rows() if row["quantity"] != ""]
    assert len(rows) == len(expected)
    for got, want in zip(rows, expected, strict=True):
        assert got["quantity"] == export.split_quantity(want["quantity"]).quantity
        assert got["candidate_action"] == export.split_action(want["candidate_action"]).action
        assert int(got["tick"]) == want["tick"]
        if want["value"] == want["value"]:  # NaN is exported empty
            assert float(got["value"]) == pytest.approx(want["value"])


class _RecordingView:
    port = 8123

    def __init__(self) -> None:
        self.frames: list[tuple[float, dict]] = []
        self.closed = False
        self.clients = 1

    def client_count(self) -> int:
        return self.clients

    def main_client_count(self) -> int:
        return self.clients

    def update(self, world, hud) -> None:
        self.frames.append((world.t_s, hud))

    def close(self) -> None:
        self.closed = True


def test_the_view_gets_frames_off_the_tick_and_closes_with_the_session(engine) -> None:
    clock = FakeClock()
    view = _RecordingView()
    rt, writer = session_runtime(engine, clock, steps=TWO_DRIVES, view_factory=lambda scenario: view)
    _start(rt)
    assert rt.snapshot()["viser_port"] == 8123
    rt.run(until_s=1.0)
    t_last = rt.trial.world.t_s
    rt._render()
    rt._pump.close()  # draws the frame still pending, then stops its thread
    assert view.closed and view.frames, "frames reached the view"
    assert view.frames[-1][0] == t_last and view.frames[-1][1]["t_s"] == t_last
    assert "phase" not in view.frames[-1][1], "the page's top bar shows the phase; the HUD does not repeat it"
    times = [t for t, _ in view.frames]
    assert times == sorted(times), "frames in order; stale ones skipped"


def test_keys_held_at_a_disconnect_are_released_on_resume(engine) -> None:
    clock = FakeClock()
    rt, _ = _runtime(engine, clock)
    _start(rt)
    rt.submit_input(_msg(("ArrowUp",), 1))
    rt.run(until_s=0.3)
    assert rt.input.pedals.throttle > 0.0
    rt.disconnect()
    assert rt.phase == "paused" and rt.input.held == frozenset() and rt.input.pedals.throttle == 0.0
    rt.connect()
    rt.run(until_s=clock.now() + 0.1)
    assert rt.input.pedals.throttle == 0.0, "nothing is pressed until the page says so again"


def test_a_drive_starts_only_when_the_page_is_ready_and_the_view_has_a_client(engine) -> None:
    clock = FakeClock()
    sid = _seed_session(engine)
    view = _RecordingView()
    view.clients = 0
    writer = BatchWriter(engine, flush_interval_s=0.5, clock=clock)
    rt = SessionRuntime(
        session_id=sid,
        token="tok",
        scenario=load_scenario(),
        steps=TWO_DRIVES,
        protocol=load_protocol(),
        gamma=0.5,
        writer=writer,
        clock=clock,
        params=RuntimeParams(),
        view_factory=lambda scenario: view,
    )
    rt.connect()
    clock.advance(5.0)  # the page loads slowly: no world, no clock, no dead-man meanwhile
    rt.run(until_s=clock.now() + 1.0)
    assert rt.phase == "ready" and rt.trial is None and _ticks_run(engine, writer) == 0
    rt.page_ready()
    assert rt.phase == "ready", "the view has no browser client yet"
    view.clients = 1
    rt.run(until_s=clock.now() + 0.1)  # the idle loop sees the client
    assert rt.phase == "driving" and rt.trial is not None
    rt._pump.close()


def _interrupt_once(rt: SessionRuntime, clock: FakeClock) -> str:
    if rt.connections == 0:
        rt.connect()
    rt.page_ready()
    assert rt.phase == "driving"
    rt.run(until_s=clock.now() + 0.5)
    tid = rt.trial.trial_id
    rt.disconnect()
    clock.advance(rt.interrupt_after_s + 1.0)
    rt.connect()
    return tid


def test_a_long_disconnect_interrupts_the_trial_and_the_repeat_policy_runs_it_again(engine) -> None:
    clock = FakeClock()
    rt, writer = _runtime(engine, clock)
    first = _interrupt_once(rt, clock)
    assert rt.phase == "ready" and rt.step_index == 0 and rt.trial is None
    rt.page_ready()
    assert rt.phase == "driving" and rt.trial.attempt == 2 and rt.trial.trial_id != first
    writer.flush()
    with Session(engine) as db:
        t1 = db.get(Trial, first)
        assert t1.status == "interrupted" and t1.attempt == 1 and "away" in t1.end_reason
        assert db.scalar(select(func.count()).where(EventRow.kind == "interrupt")) == 1


def test_after_max_attempts_the_session_goes_on(engine) -> None:
    clock = FakeClock()
    rt, writer = _runtime(engine, clock)
    for _ in range(3):  # the default protocol: repeat, at most 3 attempts
        assert rt.step_index == 0
        _interrupt_once(rt, clock)
    assert rt.step_index == 1 and rt.phase == "trial_end", "the next drive, after a break screen"
    writer.flush()
    with Session(engine) as db:
        assert [t.attempt for t in db.scalars(select(Trial).order_by(Trial.started_at))] == [1, 2, 3]


def test_a_short_disconnect_resumes_the_same_trial(engine) -> None:
    clock = FakeClock()
    rt, _ = _runtime(engine, clock)
    _start(rt)
    rt.run(until_s=0.5)
    tid = rt.trial.trial_id
    rt.disconnect()
    clock.advance(rt.interrupt_after_s - 1.0)  # a reload or a network blip
    rt.connect()
    assert rt.phase == "paused", "frozen until the new page is ready (resume like a start)"
    rt.page_ready()
    assert rt.phase == "driving" and rt.trial.trial_id == tid and rt.trial.attempt == 1


def test_continue_policy_goes_to_the_trials_questionnaire(engine) -> None:
    protocol = load_protocol().model_copy(
        update={"interrupted_trial": load_protocol().interrupted_trial.model_copy(update={"policy": "continue"})}
    )
    steps = [
        Step(0, "trial", "trial:b1:t1", condition="gap_acceptance", block=1, trial=1),
        Step(1, "questionnaire", "trial:b1:t1:jian_trust", instrument_id="jian_trust", rates_step=0),
        Step(2, "end", "end"),
    ]
    clock = FakeClock()
    rt, writer = _runtime(engine, clock, steps=steps)
    rt.protocol = protocol
    tid = _interrupt_once(rt, clock)
    assert rt.step_index == 1 and rt.phase == "questionnaire"
    writer.flush()
    with Session(engine) as db:
        assert db.get(Trial, tid).status == "interrupted"
        from server.models import SessionRow

        assert db.get(SessionRow, rt.session_id).current_step == 1, "the pointer is written through"


def test_the_practice_drive_refines_gamma_for_the_next_drives(engine) -> None:
    steps = [
        Step(0, "practice", "practice:1", condition="gap_acceptance", trial=1),
        Step(1, "trial", "trial:b1:t1", condition="gap_acceptance", block=1, trial=1),
        Step(2, "end", "end"),
    ]
    scenario = dataclasses.replace(load_scenario(), timeout_s=3.0)
    seen: list[np.ndarray] = []

    def refiner(features):
        seen.append(features)
        return 0.7

    clock = FakeClock()
    rt, writer = _runtime(engine, clock, scenario=scenario, steps=steps)
    rt._style_refiner = refiner
    rt.gamma, rt.gamma_source = 0.3, "scale"
    _start(rt)
    assert rt.trial.cfg.hv_gamma == 0.3, "practice runs on the scale's gamma"
    rt.run(until_s=30.0)
    assert rt.phase == "trial_end" and rt.gamma == 0.7 and rt.gamma_source == "practice"
    (feats,) = seen
    assert feats.shape[0] == pytest.approx(30, abs=2), "one feature row per trust update (10 Hz) over 3 s"
    assert rt.request_next()
    rt.page_ready()
    assert rt.trial.cfg.hv_gamma == 0.7, "the refined gamma drives the controller"
    writer.flush()
    from server.models import SessionRow

    with Session(engine) as db:
        row = db.get(SessionRow, rt.session_id)
        assert (row.gamma, row.gamma_refined, row.gamma_source, row.style_label) == (0.7, 0.7, "practice", "aggressive")
        kinds = [t.gamma_source for t in db.scalars(select(Trial).order_by(Trial.started_at))]
        assert kinds == ["scale", "practice"]


def _lock_takers(path) -> list[str]:
    """The methods in ``path`` that take the session lock (``with self._lock`` or ``self._lock.acquire``)."""
    import ast

    tree = ast.parse(path.read_text())
    out: list[str] = []
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Attribute) and node.attr == "_lock" and fn.name != "__init__":
                out.append(fn.name)
                break
    return out


def test_only_the_session_layer_takes_the_session_lock() -> None:
    """The lock rule of ``server.runtime.session_state``: the state, transition and tick layers run inside
    the lock the public calls and the loop of ``SessionRuntime`` take, and never take it themselves."""
    from pathlib import Path

    import server.runtime.session as session_mod

    runtime_dir = Path(session_mod.__file__).parent
    for layer in ("session_state.py", "transitions.py", "tick.py"):
        assert _lock_takers(runtime_dir / layer) == [], layer
    takers = set(_lock_takers(runtime_dir / "session.py"))
    assert {"steer", "connect", "disconnect", "page_ready", "request_next", "advance_to", "stop", "run"} <= takers
    # The layers stack in this order, so a lower one never reaches a method only a higher one defines.
    assert [c.__name__ for c in SessionRuntime.__mro__[:4]] == [
        "SessionRuntime",
        "SessionTick",
        "SessionTransitions",
        "SessionState",
    ]
