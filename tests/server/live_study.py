"""A short live study through the real app with a headless client (not a fixture: a plain function).

The app is ``server.app.create_app`` on a fake clock, in this process; the client is FastAPI's
TestClient over HTTP and the participant websocket, answering every questionnaire and driving
every drive to its end (the scenario's timeout, or the merge). Used by the end-to-end analysis
test and by the browser test of the analysis page (which then serves the same database).
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from fastapi.testclient import TestClient

from server.app import create_app
from server.clock import FakeClock
from server.settings import Settings
from tests.server.helpers import admin_auth, until_pong

ADMIN_PASSWORD = "test-admin-pw-7f3a9c"
AUTH = admin_auth("admin", ADMIN_PASSWORD)
CONSENT = {"agree": True}
DEMOGRAPHICS = {"age_years": 34, "gender": "female", "years_licensed": "12.5", "annual_mileage_km": 15000}
DBQ = {
    "low": {"horn_annoyance": 1, "anger_chase": 2, "anger_hostility": 1},
    "high": {"horn_annoyance": 5, "anger_chase": 4, "anger_hostility": 6},
}
"""Answers to the aggressive-driving scale: defensive (low) or aggressive (high)."""
JIAN = {
    "high": dict(zip([f"q{i:02d}" for i in range(1, 13)], [2, 1, 3, 2, 1, 6, 5, 6, 7, 6, 5, 4], strict=True)),
    "low": {f"q{i:02d}": (6 if i <= 5 else 2) for i in range(1, 13)},
    "mid": {f"q{i:02d}": 4 for i in range(1, 13)},
}
"""Answers to the trust questionnaire (docs/questionnaires.md): normalised about 0.81, 0.17 and 0.5."""


@dataclass(frozen=True)
class LiveParticipant:
    """One participant of the study: code, scale answers and one trust answer per trial."""

    code: str
    dbq: str
    trust: tuple[str, ...]


def write_protocol(path: Path, *, trials_per_condition: int) -> Path:
    """The default protocol with a rule-based practice drive and ``trials_per_condition`` trials per condition."""
    import yaml

    from questionnaires import DEFAULT_PROTOCOL_PATH

    data = yaml.safe_load(DEFAULT_PROTOCOL_PATH.read_text())
    for page in data["sequence"]:
        if page["kind"] == "practice":
            page["condition"] = "gap_acceptance"
    data["blocks"]["trials_per_condition"] = trials_per_condition
    path.write_text(yaml.safe_dump(data))
    return path


def study_settings(tmp_path: Path, db_url: str, *, timeout_s: float, trials_per_condition: int) -> Settings:
    """Settings of the short study: rule-based practice, constant trust, drives of ``timeout_s``."""
    from tgld.scenario import DEFAULT_SCENARIO_PATH

    text, n = re.subn(r"(?m)^timeout_s = [0-9.]+", f"timeout_s = {timeout_s}", DEFAULT_SCENARIO_PATH.read_text())
    assert n == 1
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(text)
    return Settings(
        _env_file=None,
        database_url=db_url,
        admin_password=ADMIN_PASSWORD,
        enable_view=False,
        protocol_path=write_protocol(tmp_path / "protocol.yaml", trials_per_condition=trials_per_condition),
        scenario_path=scenario,
        flush_interval_s=0.2,
        trust_model="constant",
        session_workers="thread",
    )


def _drive(client: TestClient, ws, token: str) -> None:
    rt = client.app.state.tgld.manager.get(token)
    if rt.phase == "trial_end":
        ws.send_text(json.dumps({"type": "next"}))
    ws.send_text(json.dumps({"type": "ready"}))
    until_pong(ws, "drive")
    assert rt.phase == "driving"
    rt.run(until_s=rt.clock.now() + 120.0)
    assert rt.phase not in ("driving", "pull_over"), rt.phase


def run_live_study(
    tmp_path: Path,
    db_url: str,
    participants: Sequence[LiveParticipant],
    *,
    study: str = "pilot",
    timeout_s: float = 4.0,
    trials_per_condition: int = 1,
) -> None:
    """Every participant walks the whole protocol; the database holds the study when this returns."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    settings = study_settings(tmp_path, db_url, timeout_s=timeout_s, trials_per_condition=trials_per_condition)
    app = create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app) as c:
        for p in participants:
            r = c.post("/api/admin/sessions", json={"participant_code": p.code, "study": study}, auth=AUTH)
            assert r.status_code == 201, r.text
            token = r.json()["token"]
            for i, answers in enumerate((CONSENT, DEMOGRAPHICS, DBQ[p.dbq])):
                assert c.post(f"/api/p/{token}/steps/{i}/answers", json={"answers": answers}).status_code == 200
            with c.websocket_connect(f"/ws/p/{token}") as ws:
                ws.receive_json()
                _drive(c, ws, token)  # practice
                for trust in p.trust:
                    _drive(c, ws, token)
                    step = c.get(f"/api/p/{token}/step").json()
                    assert step["kind"] == "questionnaire" and step["instrument"]["id"] == "jian_trust", step
                    r = c.post(f"/api/p/{token}/steps/{step['index']}/answers", json={"answers": JIAN[trust]})
                    assert r.status_code == 200, r.text
                assert c.get(f"/api/p/{token}/step").json()["kind"] == "end"
        c.app.state.tgld.writer.flush()
