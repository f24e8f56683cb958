"""Shared fixtures: a seeded RNG, the default scenario, a fake clock."""

from __future__ import annotations

import os

# As in the CLI entry point: one torch thread (set before anything imports torch).
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tgld.scenario import load_scenario  # noqa: E402


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: tests never depend on global random state."""
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def scenario():
    """The shipped default scenario."""
    return load_scenario()


class FakeClock:
    """A clock that only moves when told to: timing tests never sleep."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.t_s = start_s

    def now(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s

    def sleep_until(self, t_s: float) -> None:
        self.t_s = max(self.t_s, t_s)


@pytest.fixture
def fake_clock() -> FakeClock:
    """A fake clock starting at 0 s."""
    return FakeClock()
