"""Replays of stored trials (``server.replay``): rebuilt from the samples, paced on a fake clock."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.app import create_app
from server.clock import FakeClock
from server.models import Sample, Trial
from server.replay import LOOP_PAUSE_S, REPLAY_LIFETIME_S, trial_frames
from tests.server.helpers import db_session
from tests.server.test_api import AUTH, _new_session, _ready, _to_first_drive


class _ClockedView:
    """Records each frame with the clock time it was drawn at."""

    port = 8199

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.frames: list[tuple[float, float, dict]] = []
        self.closed = False

    def client_count(self) -> int:
        return 1

    def main_client_count(self) -> int:
        return 1

    def update(self, world, hud) -> None:
        self.frames.append((self.clock.now(), world.t_s, hud))

    def close(self) -> None:
        self.closed = True


@pytest.fixture
def replay_client(settings):
    clocks: list[FakeClock] = []

    def clock_factory() -> FakeClock:
        clocks.append(FakeClock())
        return clocks[-1]

    views: list[_ClockedView] = []

    def view_factory(_scenario):
        views.append(_ClockedView(clocks[-1] if clocks else FakeClock()))
        return views[-1]

    app = create_app(settings, clock_factory=clock_factory, autostart_runtimes=False, view_factory=view_factory)
    with TestClient(app) as c:
        c.views = views
        yield c


def _drive_one_second(client: TestClient) -> str:
    token = _new_session(client)["token"]
    _to_first_drive(client, token)
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        _ready(ws)
        client.app.state.tgld.manager.get(token).run(until_s=1.0)
    with db_session(client) as db:
        return db.scalars(select(Trial.id)).one()


def test_the_frames_are_the_stored_ticks(replay_client: TestClient) -> None:
    tid = _drive_one_second(replay_client)
    state = replay_client.app.state.tgld
    trial, frames = trial_frames(state.engine, tid, state.scenario)
    with Session(state.engine) as db:
        rows = db.execute(
            select(Sample.tick, Sample.vid, Sample.x_m, Sample.y_m, Sample.blinker)
            .where(Sample.trial_id == tid)
            .order_by(Sample.tick, Sample.vid)
        ).all()
    assert trial.id == tid and [f.tick for f in frames] == sorted({r.tick for r in rows})
    assert len(frames) >= 60, "a second of driving at 60 Hz"
    got = [(f.tick, v.vid, v.x_m, v.y_m, v.blinker) for f in frames for v in sorted(f.vehicles, key=lambda v: v.vid)]
    assert got == [tuple(r) for r in rows]
    sizes = {v.vid: v.length_m for v in frames[0].vehicles}
    assert all(length > 3.0 for length in sizes.values()), "body sizes come from the scenario"


def test_a_replay_plays_at_trial_time_loops_and_closes(replay_client: TestClient) -> None:
    tid = _drive_one_second(replay_client)
    state = replay_client.app.state.tgld
    replay = state.replays.start(tid, autostart=False)
    view = replay.view
    view.clock = replay.clock  # record the replay's own clock
    replay.run()  # on its fake clock: returns when the replay's lifetime is over
    assert view.closed
    first_loop = view.frames[1 : 1 + len(range(0, len(replay.frames), replay._stride))]
    t0_clock, t0_trial = first_loop[0][0], first_loop[0][1]
    for clock_s, t_s, hud in first_loop:
        assert clock_s - t0_clock == pytest.approx(t_s - t0_trial), "each frame at its trial time"
        assert hud["instructions"] == f"{t_s - t0_trial:.1f} s of {replay.duration_s:.1f} s, looping"
        assert hud["trial"].startswith("Replay: practice")
    spacing = first_loop[1][1] - first_loop[0][1]
    assert spacing == pytest.approx(2 / 60.0), "30 Hz of a 60 Hz trial"
    loops = sum(1 for _c, t, _h in view.frames[1:] if t == t0_trial)
    assert loops == pytest.approx(REPLAY_LIFETIME_S / (replay.duration_s + LOOP_PAUSE_S), abs=2)


def test_replay_routes(replay_client: TestClient, settings) -> None:
    tid = _drive_one_second(replay_client)
    r = replay_client.post(f"/api/admin/trials/{tid}/replay", auth=AUTH)
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["frames"] >= 60 and body["viser_port"] == _ClockedView.port and body["duration_s"] > 0.9
    assert replay_client.post("/api/admin/trials/nope/replay", auth=AUTH).status_code == 404
    assert replay_client.post(f"/api/admin/trials/{tid}/replay").status_code == 401


def test_a_server_without_views_says_it_cannot_replay(settings) -> None:
    with TestClient(create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)) as c:
        r = c.post("/api/admin/trials/any/replay", auth=AUTH)
    assert r.status_code == 409 and "without views" in r.json()["detail"]
