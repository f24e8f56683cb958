"""The OpenAPI schema is complete: refusals documented, times with their zone, the answers body declared."""

from __future__ import annotations

from fastapi.testclient import TestClient

from server.persistence import WriterHealth, writer_alert
from server.schemas import WriterHealthPublic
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
