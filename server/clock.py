"""Clocks for the session loop and the writer: the real one and a fake for tests.

The loop never reads time itself; it asks an injected ``Clock``. Tests pass
a ``FakeClock`` and so never sleep.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable, Iterator
from typing import Protocol


class Clock(Protocol):
    """Monotonic time in seconds and a way to wait for a moment."""

    def now(self) -> float:
        """Monotonic time [s]."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Block until ``now() >= t_s`` (return at once if it already is)."""
        ...


class RealClock:
    """``time.perf_counter`` and ``time.sleep``.

    Linux wakes a sleeping thread within roughly 0.1 ms of the request, so no
    busy spin is added; the measured lateness shows what the OS delivers.
    """

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, t_s: float) -> None:
        remaining = t_s - time.perf_counter()
        if remaining > 0.0:
            time.sleep(remaining)


class FakeClock:
    """A clock that only moves when told, or when ``sleep_until`` is called.

    ``wake_delays_s`` simulates a late OS wake-up: each ``sleep_until`` returns
    that much after its target (the values are used in turn, then zero).
    Thread-safe, so a runtime thread and a test may share it.
    """

    def __init__(self, start_s: float = 0.0, wake_delays_s: Iterable[float] = ()) -> None:
        self._t = float(start_s)
        self._delays: Iterator[float] = iter(wake_delays_s)
        self._lock = threading.Lock()
        self.sleeps = 0
        """How many times ``sleep_until`` was called."""

    def now(self) -> float:
        with self._lock:
            return self._t

    def sleep_until(self, t_s: float) -> None:
        with self._lock:
            self.sleeps += 1
            self._t = max(self._t, t_s) + next(self._delays, 0.0)

    def advance(self, dt_s: float) -> None:
        """Move time forward by ``dt_s`` seconds."""
        with self._lock:
            self._t += dt_s

    def set(self, t_s: float) -> None:
        """Jump to ``t_s`` (never backwards)."""
        with self._lock:
            self._t = max(self._t, t_s)
