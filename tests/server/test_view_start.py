"""Start and resume of a drive wait for the participant's own main view (issues 14.3 and 15.2), on a fake clock."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy import select
from sqlalchemy.orm import Session

from questionnaires import Step
from server.clock import FakeClock
from server.models import EventRow, Sample
from server.persistence import BatchWriter
from server.runtime.session import SessionRuntime
from tests.server.helpers import session_runtime

ONE_DRIVE = [
    Step(0, "trial", "trial:b1:t1", condition="gap_acceptance", block=1, trial=1),
    Step(1, "end", "end"),
]


class _RoleView:
    """A view whose clients have roles, as ``web_ui.view.SessionView`` counts them."""

    port = 8123

    def __init__(self) -> None:
        self.roles: list[str] = []

    def client_count(self) -> int:
        return len(self.roles)

    def main_client_count(self) -> int:
        return self.roles.count("main")

    def update(self, world, hud) -> None:
        pass

    def close(self) -> None:
        pass


def _runtime(engine, clock: FakeClock, view: _RoleView) -> tuple[SessionRuntime, BatchWriter]:
    return session_runtime(engine, clock, steps=ONE_DRIVE, view_factory=lambda scenario: view)


@contextmanager
def _driving(engine, until_s: float) -> Iterator[tuple[FakeClock, _RoleView, SessionRuntime, BatchWriter]]:
    """A runtime whose page is ready and whose main view is connected, run until ``until_s``; stopped after."""
    clock = FakeClock()
    view = _RoleView()
    view.roles = ["main"]
    rt, writer = _runtime(engine, clock, view)
    try:
        rt.connect()
        rt.page_ready()
        rt.run(until_s=until_s)
        yield clock, view, rt, writer
    finally:
        rt.stop()


def test_spectators_and_mirrors_do_not_start_a_drive(engine) -> None:
    clock = FakeClock()
    view = _RoleView()
    rt, _ = _runtime(engine, clock, view)
    try:
        rt.connect()
        view.roles = ["spectator", "rear", "left", "right", "other"]
        rt.page_ready()
        rt.run(until_s=clock.now() + 1.0)
        assert rt.phase == "ready" and rt.trial is None, "only the participant's main view counts"
        view.roles.append("main")
        rt.run(until_s=clock.now() + 0.1)  # the idle loop sees the main client
        assert rt.phase == "driving"
    finally:
        rt.stop()


def test_a_reconnect_stays_frozen_until_the_new_page_is_ready_and_its_main_view_connects(engine) -> None:
    with _driving(engine, until_s=1.0) as (clock, view, rt, writer):
        tick_at_pause = rt.trial.world.tick
        # A reload: the old page goes (its view with it), the new one connects.
        view.roles = []
        rt.disconnect()
        assert rt.phase == "paused"
        clock.advance(2.0)
        rt.connect()
        rt.run(until_s=clock.now() + 1.0)
        assert rt.phase == "paused" and rt.trial.world.tick == tick_at_pause, "not before the page says ready"
        rt.page_ready()
        rt.run(until_s=clock.now() + 1.0)
        assert rt.phase == "paused" and rt.trial.world.tick == tick_at_pause, "not before its main view connects"
        view.roles = ["spectator", "rear"]
        rt.run(until_s=clock.now() + 1.0)
        assert rt.phase == "paused", "a mirror or a spectator is not the main view"
        view.roles.append("main")
        rt.run(until_s=clock.now() + 0.5)
        assert rt.phase == "driving" and rt.trial.world.tick == tick_at_pause + 30
        writer.flush()
        with Session(engine) as db:
            events = db.scalars(select(EventRow).where(EventRow.kind.in_(("pause", "resume"))).order_by(EventRow.id))
            assert [(e.kind, e.tick) for e in events] == [("pause", tick_at_pause), ("resume", tick_at_pause)]
            ticks = [r.tick for r in db.scalars(select(Sample).where(Sample.role == "hv").order_by(Sample.id))]
            assert ticks == list(range(tick_at_pause + 31)), "no tick while frozen, none lost"


def test_a_ready_from_before_the_reconnect_does_not_resume(engine) -> None:
    with _driving(engine, until_s=0.5) as (clock, view, rt, _):
        rt.disconnect()
        rt.page_ready()  # a late message of the old page
        rt.connect()
        rt.run(until_s=clock.now() + 0.5)
        assert rt.phase == "paused"


def test_a_second_page_connecting_mid_drive_freezes_the_world_until_it_is_ready(engine) -> None:
    with _driving(engine, until_s=0.5) as (clock, view, rt, _):
        tick = rt.trial.world.tick
        rt.connect()  # the reloaded page connected before the old one had closed
        assert rt.phase == "paused"
        rt.disconnect()  # the old page closes
        rt.run(until_s=clock.now() + 0.5)
        assert rt.phase == "paused" and rt.trial.world.tick == tick
        rt.page_ready()
        assert rt.phase == "driving"
