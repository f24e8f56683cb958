"""Fixtures for the questionnaire tests: shipped instruments, and a way to write
a modified copy of one into a temporary directory."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from questionnaires import INSTRUMENTS_DIR, Instrument, load_instrument


@pytest.fixture
def jian() -> Instrument:
    return load_instrument("jian_trust")


@pytest.fixture
def demographics() -> Instrument:
    return load_instrument("demographics")


def raw_instrument(instrument_id: str) -> dict[str, Any]:
    """The shipped file as plain data, to modify in a test."""
    return yaml.safe_load((INSTRUMENTS_DIR / f"{instrument_id}.yaml").read_text(encoding="utf-8"))


@pytest.fixture
def instruments_dir(tmp_path: Path) -> Path:
    """A copy of the shipped instruments that a test may change."""
    out = tmp_path / "instruments"
    out.mkdir()
    for p in INSTRUMENTS_DIR.glob("*.yaml"):
        (out / p.name).write_text(p.read_text(encoding="utf-8"), encoding="utf-8")
    return out


@pytest.fixture
def write_instrument(tmp_path: Path) -> Callable[[str, Callable[[dict[str, Any]], None]], Path]:
    """Write the shipped instrument ``iid``, changed by ``edit``, to ``tmp_path/iid.yaml``."""

    def write(iid: str, edit: Callable[[dict[str, Any]], None]) -> Path:
        raw = copy.deepcopy(raw_instrument(iid))
        edit(raw)
        path = tmp_path / f"{iid}.yaml"
        path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
        return path

    return write
