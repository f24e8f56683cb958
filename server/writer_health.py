"""A batched writer's health record (``WriterHealth``), its counters, and the admin's one-line alert.

The record is the contract between the writer (``server.persistence.BatchWriter``), the workers that
report it over their pipe (``server.workers``) and ``/healthz``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(slots=True)
class WriterStats:
    """Counters of the writer, for ``/healthz`` and the bench."""

    rows_written: int = 0
    flushes: int = 0
    failed_flushes: int = 0
    max_flush_ms: float = 0.0
    max_age_at_flush_ms: float = 0.0
    last_error: str | None = None
    quarantined_batches: int = 0
    quarantined_rows: int = 0


@dataclass(frozen=True, slots=True)
class WriterHealth:
    """One writer's health, as ``/healthz`` aggregates it over the web process and every worker.

    This record is the contract between the writer (``server/persistence.py``), the workers that
    report it over their pipe (``server/workers.py``) and ``/healthz``. ``ok`` is False when the
    writer thread is dead, or its last flush failed, or a batch was quarantined.
    """

    alive: bool
    pending_rows: int
    oldest_pending_age_s: float | None
    rows_written: int
    flushes: int
    failed_flushes: int
    consecutive_failures: int
    quarantined_batches: int
    last_error: str | None
    last_error_unix_s: float | None
    quarantined_rows: int = 0
    """Rows moved to ``writer_quarantine`` because they could never be written."""

    @property
    def ok(self) -> bool:
        return self.alive and self.consecutive_failures == 0 and self.quarantined_batches == 0

    @property
    def flush_failing(self) -> bool:
        """Rows are waiting behind a failed flush (an export now would miss them)."""
        return self.consecutive_failures > 0 and self.pending_rows > 0


def writer_alert(healths: Iterable[WriterHealth]) -> str | None:
    """The admin page's one-line alert for these writers (the web process's and each worker's), or None
    when every one is ok: a dead writer, writes refused by the database, or quarantined rows."""
    hs = list(healths)
    dead = sum(1 for h in hs if not h.alive)
    failing = [h for h in hs if h.consecutive_failures > 0]
    quarantined = sum(h.quarantined_rows for h in hs)
    parts = []
    if failing:
        rows = sum(h.pending_rows for h in failing)
        parts.append(
            f"the database is refusing writes ({failing[0].last_error}): {rows} rows are kept in memory and "
            "will be written when it accepts them again"
        )
    if dead:
        parts.append(f"{dead} writer thread(s) not running")
    if quarantined:
        parts.append(f"{quarantined} rows could not be stored and are kept in writer_quarantine")
    return "; ".join(parts).capitalize() if parts else None
