"""The batched writer: every runtime write goes through one queue and one thread.

The session loops only append to an in-memory list (a lock held for a list
append), so a tick never waits on the database. The writer thread commits
everything pending in one transaction when the oldest pending row is
``batch_age_s`` old (half the flush interval), waking every fifth of that, so
nothing stays unflushed longer than about 0.6 flush intervals plus the
commit itself (under 1 s with the default 0.5 s interval). ``stop()`` flushes
the rest.

Within a flush the order is: inserts into parent tables (trials), then the
other inserts table by table, then updates in arrival order. A trial's rows
therefore never reach the database before the trial itself. Callbacks queued
with ``after_commit`` run on the writer thread once everything queued before
them is committed (the metrics of a trial that has just ended read its
samples back this way), before ``flush`` returns.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import Engine, insert, update
from sqlalchemy.exc import SQLAlchemyError

from server.clock import Clock, RealClock
from server.models import Base

logger = logging.getLogger(__name__)

PARENT_TABLES = ("trials",)
"""Tables whose rows other queued rows refer to; inserted first."""

MAX_PENDING_ROWS = 2_000_000
"""Refuse to grow past this many unflushed rows (about 15 min of 8 sessions with the DB down)."""


WRITER_NICE = 0
"""Nice increment of the writer thread. It was 10 ("a flush is batch work"), but at nice +10 a thread
gets about a tenth of a nice-0 thread's CPU share: with busy processes beside the server, a kill -9
lost 2.0 s of a session's rows (issue 15; 1.89 s with six CPU hogs on this 2-core machine), against the
"under 1 s" above. At 0 the writer competes on equal terms and the same test loses 0.2 s
(``tests/server/test_workers.py``, slow); a flush is a few ms every quarter second, small beside the
session loops' work. ``_lower_thread_priority`` stays for a deployment that sets it otherwise."""


def _lower_thread_priority(nice: int) -> None:
    """Raise the calling thread's nice value by ``nice`` (Linux: a thread is a task with its own priority)."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + nice)
    except (AttributeError, OSError) as err:  # another OS, or a sandbox that forbids it
        logger.info("writer thread keeps its priority (%s)", err)


class Deferred:
    """A column value computed by the writer thread at flush time, off the tick's critical path.

    ``fn`` must be pure and must only read immutable data (e.g. turn a frozen
    decision record into its long-format rows).
    """

    __slots__ = ("fn",)

    def __init__(self, fn: Callable[[], Any]) -> None:
        self.fn = fn


def _resolve(rows: list[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    if not rows or not any(isinstance(v, Deferred) for v in rows[0].values()):
        return rows
    return [{k: (v.fn() if isinstance(v, Deferred) else v) for k, v in r.items()} for r in rows]


@dataclass(slots=True)
class WriterStats:
    """Counters of the writer, for ``/healthz`` and the bench."""

    rows_written: int = 0
    flushes: int = 0
    failed_flushes: int = 0
    max_flush_ms: float = 0.0
    max_age_at_flush_ms: float = 0.0
    last_error: str | None = None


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

    @property
    def ok(self) -> bool:
        return self.alive and self.consecutive_failures == 0 and self.quarantined_batches == 0


@dataclass(slots=True)
class _Pending:
    inserts: dict[str, list[Mapping[str, Any]]] = field(default_factory=dict)
    updates: list[tuple[str, Any, Mapping[str, Any]]] = field(default_factory=list)
    callbacks: list[Callable[[Engine], None]] = field(default_factory=list)
    n_rows: int = 0
    oldest_s: float | None = None


class BatchWriter:
    """Buffers inserts and updates and commits them in batches on its own thread."""

    def __init__(self, engine: Engine, *, flush_interval_s: float, clock: Clock | None = None) -> None:
        if not 0.0 < flush_interval_s <= 1.0:
            raise ValueError(f"flush_interval_s must be in (0, 1], got {flush_interval_s}")
        self._engine = engine
        self._clock = clock or RealClock()
        self.flush_interval_s = flush_interval_s
        self.batch_age_s = 0.5 * flush_interval_s
        self._pending = _Pending()
        self._lock = threading.Lock()
        self._flush_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.stats = WriterStats()
        self._consecutive_failures = 0
        self._last_error_unix_s: float | None = None

    # -- producers (any thread) --------------------------------------------------

    def insert(self, table: str, row: Mapping[str, Any]) -> None:
        """Queue one row for ``table``."""
        self.insert_many(table, (row,))

    def insert_many(self, table: str, rows: list[Mapping[str, Any]] | tuple[Mapping[str, Any], ...]) -> None:
        """Queue rows for ``table`` (all with the same keys; a ``Deferred`` value in the first row's
        columns marks the table's rows for resolution at flush time)."""
        if not rows:
            return
        now = self._clock.now()
        with self._lock:
            p = self._pending
            if p.n_rows + len(rows) > MAX_PENDING_ROWS:
                raise OverflowError(f"writer backlog over {MAX_PENDING_ROWS} rows; is the database reachable?")
            p.inserts.setdefault(table, []).extend(rows)
            p.n_rows += len(rows)
            if p.oldest_s is None:
                p.oldest_s = now

    def update(self, table: str, pk: Any, values: Mapping[str, Any]) -> None:
        """Queue an update of the row with primary key ``pk``."""
        now = self._clock.now()
        with self._lock:
            p = self._pending
            p.updates.append((table, pk, dict(values)))
            p.n_rows += 1
            if p.oldest_s is None:
                p.oldest_s = now

    def after_commit(self, fn: Callable[[Engine], None]) -> None:
        """Run ``fn(engine)`` on the writer thread after everything queued so far is committed.

        An exception in ``fn`` is logged and does not stop the writer. A flush
        that fails keeps its callbacks for the next attempt.
        """
        now = self._clock.now()
        with self._lock:
            p = self._pending
            p.callbacks.append(fn)
            p.n_rows += 1
            if p.oldest_s is None:
                p.oldest_s = now

    @property
    def pending_rows(self) -> int:
        """Rows and updates not yet committed."""
        with self._lock:
            return self._pending.n_rows

    def oldest_age_s(self) -> float | None:
        """Age of the oldest pending row [s], or None when nothing is pending."""
        with self._lock:
            oldest = self._pending.oldest_s
        return None if oldest is None else self._clock.now() - oldest

    def health(self) -> WriterHealth:
        """A snapshot of this writer's health (see ``WriterHealth``)."""
        s = self.stats
        alive = self._thread is not None and self._thread.is_alive()
        return WriterHealth(
            alive=alive,
            pending_rows=self.pending_rows,
            oldest_pending_age_s=self.oldest_age_s(),
            rows_written=s.rows_written,
            flushes=s.flushes,
            failed_flushes=s.failed_flushes,
            consecutive_failures=self._consecutive_failures,
            quarantined_batches=0,
            last_error=s.last_error,
            last_error_unix_s=self._last_error_unix_s,
        )

    # -- consumer ----------------------------------------------------------------

    def flush_due(self) -> bool:
        """Whether the oldest pending row has waited ``batch_age_s``."""
        age = self.oldest_age_s()
        return age is not None and age >= self.batch_age_s

    def poll(self) -> int:
        """Flush if due; returns the rows written."""
        return self.flush() if self.flush_due() else 0

    def flush(self) -> int:
        """Commit everything pending now; returns the rows written. On a DB error the rows are kept."""
        with self._flush_lock:
            with self._lock:
                batch, self._pending = self._pending, _Pending()
            if batch.n_rows == 0:
                return 0
            age_ms = 0.0 if batch.oldest_s is None else (self._clock.now() - batch.oldest_s) * 1e3
            t0 = time.perf_counter()
            try:
                self._write(batch)
            except SQLAlchemyError as err:
                self.stats.failed_flushes += 1
                self.stats.last_error = str(err)
                self._consecutive_failures += 1
                self._last_error_unix_s = time.time()
                logger.exception("flush of %d rows failed; keeping them for the next attempt", batch.n_rows)
                self._requeue(batch)
                return 0
            ms = (time.perf_counter() - t0) * 1e3
            self._consecutive_failures = 0
            s = self.stats
            s.rows_written += batch.n_rows
            s.flushes += 1
            s.max_flush_ms = max(s.max_flush_ms, ms)
            s.max_age_at_flush_ms = max(s.max_age_at_flush_ms, age_ms)
            for fn in batch.callbacks:
                try:
                    fn(self._engine)
                except Exception:  # noqa: BLE001 - a failing callback must not stop the writer
                    logger.exception("after-commit callback %r failed", fn)
            return batch.n_rows

    def _write(self, batch: _Pending) -> None:
        tables = Base.metadata.tables
        order = [t for t in PARENT_TABLES if t in batch.inserts] + [t for t in batch.inserts if t not in PARENT_TABLES]
        with self._engine.begin() as conn:
            for name in order:
                conn.execute(insert(tables[name]), _resolve(batch.inserts[name]))
            for name, pk, values in batch.updates:
                tbl = tables[name]
                (pk_col,) = tbl.primary_key.columns
                conn.execute(update(tbl).where(pk_col == pk).values(**values))

    def _requeue(self, batch: _Pending) -> None:
        with self._lock:
            cur = self._pending
            for name, rows in cur.inserts.items():
                batch.inserts.setdefault(name, []).extend(rows)
            batch.updates.extend(cur.updates)
            batch.callbacks.extend(cur.callbacks)
            batch.n_rows += cur.n_rows
            if batch.oldest_s is None:
                batch.oldest_s = cur.oldest_s
            self._pending = batch

    # -- thread ------------------------------------------------------------------

    def start(self) -> None:
        """Start the writer thread."""
        if self._thread is not None:
            raise RuntimeError("writer already started")
        self._thread = threading.Thread(target=self._run, name="tgld-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        if WRITER_NICE:
            _lower_thread_priority(WRITER_NICE)
        wake_s = self.batch_age_s / 5.0
        while not self._stop.wait(wake_s):
            self.poll()

    def stop(self) -> None:
        """Stop the thread and flush everything still pending."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self.flush()
        left = self.pending_rows
        if left:
            logger.error("writer stopped with %d rows it could not write: %s", left, self.stats.last_error)
