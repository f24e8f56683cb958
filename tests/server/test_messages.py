"""Participant websocket messages: one discriminated union, bounded fields, a key-code allow-list; refusals counted."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st

from server.api.participant import RefusedMessage, parse_message
from server.app import create_app
from server.clock import FakeClock
from server.schemas import MAX_SEQ, InputMessage, PingMessage, ReadyMessage
from tests.server.helpers import until_pong
from tgld.hv_input import DRIVING_KEYS


def _refusal(text: str) -> RefusedMessage:
    with pytest.raises(RefusedMessage) as info:
        parse_message(text)
    return info.value


def test_each_type_parses_to_its_own_model() -> None:
    m = parse_message(json.dumps({"type": "input", "held": ["ArrowUp", "KeyD"], "seq": MAX_SEQ, "extra": 1}))
    assert isinstance(m, InputMessage) and m.held == ["ArrowUp", "KeyD"] and m.seq == MAX_SEQ
    assert isinstance(parse_message('{"type": "ready"}'), ReadyMessage)
    assert parse_message('{"type": "ping", "data": "x"}') == PingMessage(type="ping", data="x")


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ('{"type": "input", "held": ["KeyZ"]}', "bad_key"),
        ('{"type": "input", "held": ["arrowup"]}', "bad_key"),
        ('{"type": "input", "seq": 9007199254740993}', "bad_input"),
        ('{"type": "input", "seq": -1}', "bad_input"),
        ('{"type": "input", "seq": 100000000000000000000}', "bad_input"),  # 10**20: sqlite's OverflowError
        ('{"type": "input", "throttle": NaN}', "bad_input"),
        ('{"type": "input", "brake": Infinity}', "bad_input"),
        ("[" * 1000 + "]" * 1000, "unknown_type"),  # no RecursionError
        ('{"type": "input", "held": ' + "[" * 1000 + "]" * 1000 + "}", "unknown_type"),  # past the depth limit
        ('{"type": "input", "client_ts_ms": 1e300}', "bad_input"),
        ('{"type": "input", "throttle": 1.5}', "bad_input"),
        ('{"type": "input", "held": "not a list"}', "bad_input"),
        ('{"type": "ping", "data": "' + "x" * 65 + '"}', "bad_ping"),
        ('{"type": "launch"}', "unknown_type"),
        ("[1]", "unknown_type"),
        ("not json", "unknown_type"),
        ("x" * 5000, "too_long"),
    ],
)
def test_out_of_bounds_or_unknown_messages_are_refused_with_a_reason(text: str, reason: str) -> None:
    assert _refusal(text).reason == reason


@given(st.lists(st.one_of(st.sampled_from(sorted(DRIVING_KEYS)), st.text(max_size=12)), max_size=4))
def test_only_driving_key_codes_are_accepted(held: list[str]) -> None:
    text = json.dumps({"type": "input", "held": held})
    if set(held) <= DRIVING_KEYS:
        assert parse_message(text).held == held
    else:
        assert _refusal(text).reason == "bad_key"


@given(st.text(max_size=200))
def test_any_text_parses_or_is_refused_never_raises_otherwise(text: str) -> None:
    try:
        parse_message(text)
    except RefusedMessage:
        pass


def test_refused_messages_are_answered_and_counted_in_healthz(settings) -> None:
    app = create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)
    with TestClient(app) as c:
        r = c.post(
            "/api/admin/sessions",
            json={"participant_code": "P001", "study": "pilot"},
            auth=("admin", settings.admin_password.get_secret_value()),
        )
        token = r.json()["token"]
        assert c.get("/healthz").json()["refused_messages"] == 0
        with c.websocket_connect(f"/ws/p/{token}") as ws:
            ws.send_text(json.dumps({"type": "input", "held": ["KeyQ"]}))
            ws.send_text(json.dumps({"type": "bogus"}))
            msgs = until_pong(ws)
        errors = [m["message"] for m in msgs if m["type"] == "error"]
        assert any("bad input message" in e for e in errors) and "unknown message type 'bogus'" in errors
        assert c.get("/healthz").json()["refused_messages"] == 2
