"""The OpenAPI schema is complete: refusals documented, times with their zone, the answers body declared."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

from fastapi.testclient import TestClient

from server.persistence import WriterHealth, writer_alert
from server.schemas import WriterHealthOut, WriterHealthPublic
from tests.server.conftest import ADMIN_PASSWORD
from tests.server.helpers import admin_auth

AUTH = admin_auth()  # the admin of conftest.settings


def _operations(spec: dict):
    for path, item in spec["paths"].items():
        for method, op in item.items():
            yield path, method, op


def test_every_admin_route_documents_401_and_every_token_route_404(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    ops = list(_operations(spec))
    admin = [(p, m, op) for p, m, op in ops if p.startswith("/api/admin")]
    token = [(p, m, op) for p, m, op in ops if "{token}" in p]
    assert admin and token
    assert all("401" in op["responses"] for _, _, op in admin), [
        p for p, _, op in admin if "401" not in op["responses"]
    ]
    assert all("404" in op["responses"] for _, _, op in token)
    next_op = spec["paths"]["/api/p/{token}/next"]["post"]
    answers = spec["paths"]["/api/p/{token}/steps/{index}/answers"]["post"]
    assert "409" in next_op["responses"] and {"409", "413", "422", "503"} <= set(answers["responses"])
    body = answers["requestBody"]["content"]["application/json"]["schema"]
    assert body["required"] == ["answers"] and body["properties"]["answers"]["maxProperties"] == 200
    index = next(p for p in answers["parameters"] if p["name"] == "index")
    assert index["schema"]["maximum"] == 10_000 and index["schema"]["minimum"] == 0


def test_session_times_carry_their_zone(client: TestClient) -> None:
    sid = client.post("/api/admin/sessions", json={"participant_code": "P1", "study": "s"}, auth=AUTH).json()
    (row,) = [s for s in client.get("/api/admin/sessions", auth=AUTH).json() if s["session_id"] == sid["session_id"]]
    assert row["created_at"].endswith("Z") and row["updated_at"].endswith("Z"), row["created_at"]


def test_writer_health_has_a_public_form_and_an_admin_alert() -> None:
    ok = WriterHealth(True, 0, None, 10, 2, 0, 0, 0, None, None)
    bad = WriterHealth(True, 120, 3.0, 10, 2, 5, 5, 1, "OperationalError: database or disk is full", 1.0, 2)
    assert writer_alert([ok]) is None
    alert = writer_alert([ok, bad])
    assert alert is not None and "disk is full" in alert and "120 rows" in alert and "2 rows could not" in alert
    pub = WriterHealthPublic.of(bad)
    assert pub.ok is False and pub.quarantined_rows == 2 and pub.consecutive_failures == 5


def test_the_public_writer_health_is_the_record_and_its_ok() -> None:
    record = [f.name for f in dataclasses.fields(WriterHealth)]
    assert list(WriterHealthPublic.model_fields) == [*record, "ok"]
    assert list(WriterHealthOut.model_fields) == [*record, "ok", "source", "session_id", "pid"]
    h = WriterHealth(True, 3, 0.5, 10, 2, 0, 0, 0, None, None, 4)
    out = WriterHealthOut.of(h, source="worker", session_id=7, pid=99).model_dump()
    assert out == {**dataclasses.asdict(h), "ok": True, "source": "worker", "session_id": 7, "pid": 99}


_FIELD_ADDED = """
import dataclasses, json, sys
from server import writer_health

@dataclasses.dataclass(frozen=True, slots=True)
class WriterHealthPlus(writer_health.WriterHealth):
    probe_rows: int = 7

writer_health.WriterHealth = WriterHealthPlus  # before anything reads the record
from fastapi.testclient import TestClient
from server.app import create_app
from server.clock import FakeClock
from server.settings import Settings

db_url, protocol_path, password = sys.argv[1:4]
settings = Settings(_env_file=None, database_url=db_url, admin_password=password, enable_view=False,
                    protocol_path=protocol_path, trust_model="constant", session_workers="thread")
with TestClient(create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)) as c:
    health = c.get("/healthz").json()
    schema = c.get("/openapi.json").json()["components"]["schemas"]["WriterHealthOut"]
print(json.dumps({"writer": health["writers"][0], "properties": list(schema["properties"])}))
"""


def test_a_field_added_to_the_writer_health_record_reaches_healthz(tmp_path: Path, protocol_path: Path) -> None:
    """In a fresh interpreter the record gets one more field before the app is imported: ``/healthz`` shows
    it with the writer's value, and the OpenAPI schema lists it (nothing else names the record's fields)."""
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root), "TGLD_LOG_LEVEL": "WARNING"}
    args = [f"sqlite:///{tmp_path / 'probe.db'}", str(protocol_path), ADMIN_PASSWORD]
    proc = subprocess.run(
        [sys.executable, "-c", _FIELD_ADDED, *args], capture_output=True, text=True, env=env, cwd=root, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["writer"]["probe_rows"] == 7, got["writer"]
    assert "probe_rows" in got["properties"], got["properties"]
