"""The GC monitor: logs long cyclic-garbage-collector pauses, which stall every session loop of a process at once."""

from __future__ import annotations

import gc
import logging
import time
from collections.abc import Callable
from typing import Any

logger = logging.getLogger(__name__)

GC_PAUSE_WARN_MS = 20.0
"""Garbage-collector pauses at least this long are logged [ms]."""


def install_gc_monitor() -> Callable[[], None]:
    """Log every cyclic-GC pause of at least ``GC_PAUSE_WARN_MS``; returns the uninstaller.

    A collection stops every thread, so a long one shows up as lateness in
    every session at once; the log tells it apart from a slow tick.
    """
    started: list[float] = [0.0]

    def callback(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            started[0] = time.perf_counter()
            return
        ms = (time.perf_counter() - started[0]) * 1e3
        if ms >= GC_PAUSE_WARN_MS:
            logger.warning("gc generation %d pause %.1f ms (%d collected)", info["generation"], ms, info["collected"])

    gc.callbacks.append(callback)
    return lambda: gc.callbacks.remove(callback)
