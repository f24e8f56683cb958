"""Protocol conditions are checked against the registered SV controllers, the ablation arms included."""

from __future__ import annotations

from pathlib import Path

import pytest

from questionnaires.protocol import DEFAULT_PROTOCOL_PATH, load_protocol
from server.study import check_conditions
from tgld.scenario import CONTROLLERS


def _with_conditions(conditions: list[str]):
    p = load_protocol(DEFAULT_PROTOCOL_PATH)
    blocks = p.blocks.model_copy(
        update={"conditions": conditions, "order": p.blocks.order.model_copy(update={"scheme": "fixed"})}
    )
    return p.model_copy(update={"blocks": blocks})


def test_every_tgld_arm_is_an_accepted_condition() -> None:
    protocol = _with_conditions(["tgld", "baseline", "static_trust", "tgld_no_reward"])
    check_conditions(protocol, Path("p.yaml"), CONTROLLERS)


def test_an_unknown_condition_is_refused() -> None:
    from server.errors import SettingsError

    with pytest.raises(SettingsError, match="tgld_static"):
        check_conditions(_with_conditions(["tgld", "tgld_static"]), Path("p.yaml"), CONTROLLERS)
