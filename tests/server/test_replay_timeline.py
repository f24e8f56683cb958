"""The replay page's JSON timeline (``server.replay_timeline``) of a stored trial, and the page's route."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from server.models import Decision, Sample, Trial
from server.replay_timeline import TIMELINE_HZ
from tests.server.helpers import admin_auth, db_session, until_pong
from tests.server.test_api import _new_session, _ready, _to_first_drive

AUTH = admin_auth()


def _drive_with_throttle(client: TestClient) -> str:
    """A practice drive of 2 s: 0.5 s coasting, then ArrowUp held (and re-sent before the dead-man)."""
    token = _new_session(client)["token"]
    _to_first_drive(client, token)
    with client.websocket_connect(f"/ws/p/{token}") as ws:
        ws.receive_json()
        _ready(ws)
        rt = client.app.state.tgld.manager.get(token)
        rt.run(until_s=0.5)
        for seq, until_s in ((1, 0.9), (2, 1.3), (3, 1.7), (4, 2.0)):
            ws.send_text(json.dumps({"type": "input", "held": ["ArrowUp", "ArrowLeft"], "seq": seq}))
            until_pong(ws, f"p{seq}")
            rt.run(until_s=until_s)
    with db_session(client) as db:
        return db.scalars(select(Trial.id)).one()


def test_the_timeline_holds_frames_decisions_inputs_and_the_score(client: TestClient) -> None:
    tid = _drive_with_throttle(client)
    r = client.get(f"/api/admin/trials/{tid}/timeline", auth=AUTH)
    assert r.status_code == 200, r.text
    tl = r.json()
    with db_session(client) as db:
        ticks = db.scalar(select(func.count(func.distinct(Sample.tick))).where(Sample.trial_id == tid))
        n_decisions = db.scalar(select(func.count()).select_from(Decision).where(Decision.trial_id == tid))
        hv_speeds = db.scalars(
            select(Sample.speed_mps).where(Sample.trial_id == tid, Sample.role == "hv").order_by(Sample.tick)
        ).all()
    assert ticks >= 120 and n_decisions > 0
    # 60 Hz ticks thinned to 30 Hz frames; the first frame at t = 0 and the last stored tick kept.
    assert tl["frame_stride"] == 2 and len(tl["t_s"]) == pytest.approx(ticks / 2, abs=1)
    assert tl["t_s"][0] == 0.0 and tl["t_s"][-1] == pytest.approx(tl["duration_s"])
    assert max(b - a for a, b in zip(tl["t_s"], tl["t_s"][1:], strict=False)) <= 1 / TIMELINE_HZ + 1e-9
    roles = {v["role"] for v in tl["vehicles"]}
    assert {"hv", "sv"} <= roles
    (hv,) = [v for v in tl["vehicles"] if v["role"] == "hv"]
    assert len(hv["x_m"]) == len(tl["t_s"]) == len(hv["speed_mps"]) and hv["length_m"] > 3
    assert hv["speed_mps"][0] == pytest.approx(hv_speeds[0]) and hv["speed_mps"][-1] == pytest.approx(hv_speeds[-1])
    d = tl["decisions"]
    assert len(d["t_s"]) == n_decisions and all(0.0 <= p <= 1.0 for p in d["p_j"])
    assert len(d["action"]) == len(d["gap"]) == n_decisions and all(isinstance(g, str) for g in d["gap"])
    inp = tl["inputs"]
    assert inp["throttle"] == [1.0] * 4 and inp["brake"] == [0.0] * 4 and inp["steer"] == [-1] * 4
    assert inp["t_s"][0] == pytest.approx(0.5, abs=0.05) and inp["not_applied"] == 0
    assert tl["trial"]["trial_id"] == tid and tl["trial"]["label"].startswith("practice")
    assert "trust_score_normalised" in tl["trial"] and any(e["kind"] == "start" for e in tl["events"])


def test_the_timeline_of_an_unknown_trial_is_404_and_it_needs_the_login(client: TestClient) -> None:
    assert client.get("/api/admin/trials/nope/timeline", auth=AUTH).status_code == 404
    assert client.get("/api/admin/trials/nope/timeline").status_code == 401
    page = client.get("/admin/replay?trial=x", auth=AUTH)
    assert page.status_code == 200 and '<canvas id="road"' in page.text
