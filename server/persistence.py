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

Failure handling (docs/protocol_server.md, "Failure handling"): a flush that
raises anything keeps its rows. A *transient* error (the database is
unreachable, locked, read-only or full: ``OperationalError`` and kin) is
retried with a capped exponential backoff until it passes. Any other error
(an integrity error, a value the driver cannot bind) means some row can never
be written; after ``QUARANTINE_AFTER_FAILURES`` such failures in a row the
batch is bisected, every row that fails on its own goes to the
``writer_quarantine`` table (kept there as JSON with its error), and the rest
is written. The first failure of a streak logs its traceback, then at most
one line every ``LOG_SUMMARY_EVERY_S``, and one line when it recovers.

The queue's records and how a batch is written are ``server.writer_batch``; what a failure means and
its log, ``server.writer_failures``; the health record ``/healthz`` reads, ``server.writer_health``.
"""

from __future__ import annotations

import datetime as dt
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

from sqlalchemy import Engine, insert

from server.clock import Clock, RealClock
from server.models import Base, WriterQuarantineRow
from server.writer_batch import (
    PARENT_TABLES,
    Deferred,
    Op,
    Pending,
    Quarantined,
    Update,
    quarantine_record,
    resolve,
    update_row,
    write_ops,
)
from server.writer_failures import LOG_SUMMARY_EVERY_S, FailureLog, error_text, is_transient
from server.writer_health import WriterHealth, WriterStats, writer_alert

__all__ = ["QUARANTINE_AFTER_FAILURES", "RETRY_MAX_S", "BatchWriter", "Deferred", "WriterHealth", "WriterStats"]
__all__ += ["error_text", "is_transient", "writer_alert"]  # their import path from before the split

logger = logging.getLogger(__name__)

MAX_PENDING_ROWS = 2_000_000
"""Refuse to grow past this many unflushed rows (about 15 min of 8 sessions with the DB down)."""

RETRY_BASE_S = 0.05
"""Wait after the first failed flush before the writer thread tries again [s]; doubled per failure."""
RETRY_MAX_S = 5.0
"""Longest wait between two attempts of the writer thread [s] (a database back up is written within this)."""
QUARANTINE_AFTER_FAILURES = 3
"""Non-transient failures in a row before the batch is bisected and its unwritable rows quarantined.
Not 1: the same error twice more (about 0.15 s of backoff) rules out a one-off race."""
STOP_DRAIN_S = 10.0
"""``stop()`` keeps retrying a failing flush for up to this long before it gives up on the rows [s]."""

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


class BatchWriter:
    """Buffers inserts and updates and commits them in batches on its own thread."""

    def __init__(self, engine: Engine, *, flush_interval_s: float, clock: Clock | None = None) -> None:
        if not 0.0 < flush_interval_s <= 1.0:
            raise ValueError(f"flush_interval_s must be in (0, 1], got {flush_interval_s}")
        self._engine = engine
        self._clock = clock or RealClock()
        self.flush_interval_s = flush_interval_s
        self.batch_age_s = 0.5 * flush_interval_s
        self._pending = Pending()
        self._lock = threading.Lock()
        self._flush_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.stats = WriterStats()
        self._consecutive_failures = 0
        self._row_failures = 0
        """Non-transient failures in a row (a bad row); at ``QUARANTINE_AFTER_FAILURES`` the batch is bisected."""
        self._retry_at_s = float("-inf")
        self._last_error_unix_s: float | None = None
        self._unstored: list[Quarantined] = []
        """Quarantined rows not yet in ``writer_quarantine`` (its insert failed); kept and retried."""
        self._log = FailureLog(self._clock)
        self._quarantine_logged_s = float("-inf")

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

    def update(self, table: str, pk: Any, values: Mapping[str, Any], *, where: Mapping[str, Any] | None = None) -> None:
        """Queue an update of the row with primary key ``pk``; with ``where``, only if the row still has
        those column values when the update is written (a compare-and-set: a queued update that the row
        has moved past meanwhile changes nothing)."""
        now = self._clock.now()
        with self._lock:
            p = self._pending
            p.updates.append(Update(table, pk, dict(values), None if where is None else dict(where)))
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
        """Rows and updates not yet committed (quarantined rows not yet stored included)."""
        with self._lock:
            return self._pending.n_rows + len(self._unstored)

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
            quarantined_batches=s.quarantined_batches,
            last_error=s.last_error,
            last_error_unix_s=self._last_error_unix_s,
            quarantined_rows=s.quarantined_rows,
        )

    # -- consumer ----------------------------------------------------------------

    def flush_due(self) -> bool:
        """Whether the oldest pending row has waited ``batch_age_s`` and no retry backoff is running."""
        age = self.oldest_age_s()
        return age is not None and age >= self.batch_age_s and self._clock.now() >= self._retry_at_s

    def retry_delay_s(self) -> float:
        """The backoff after the current streak of failures [s]: 0 with none, then 50 ms doubling to 5 s."""
        n = self._consecutive_failures
        return 0.0 if n == 0 else min(RETRY_MAX_S, RETRY_BASE_S * 2.0 ** min(n - 1, 32))

    def poll(self) -> int:
        """Flush if due; returns the rows written."""
        return self.flush() if self.flush_due() else 0

    def flush(self) -> int:
        """Commit everything pending now; returns the rows written.

        Never raises on a write failure: the rows are kept (see the module's "Failure handling").
        """
        with self._flush_lock:
            self._store_quarantine()
            with self._lock:
                batch, self._pending = self._pending, Pending()
            if batch.n_rows == 0:
                return 0
            age_ms = 0.0 if batch.oldest_s is None else (self._clock.now() - batch.oldest_s) * 1e3
            t0 = time.perf_counter()
            try:
                if self._row_failures >= QUARANTINE_AFTER_FAILURES:
                    written = self._bisect(batch)
                else:
                    self._write(batch)
                    written = batch.n_rows - len(batch.callbacks)
            except Exception as err:  # noqa: BLE001 - anything at all keeps the rows; the writer goes on
                self._failed(batch, err)
                return 0
            ms = (time.perf_counter() - t0) * 1e3
            self._consecutive_failures = self._row_failures = 0
            self._retry_at_s = float("-inf")
            self._log.recovered(written)
            s = self.stats
            s.rows_written += written + len(batch.callbacks)
            s.flushes += 1
            s.max_flush_ms = max(s.max_flush_ms, ms)
            s.max_age_at_flush_ms = max(s.max_age_at_flush_ms, age_ms)
            for fn in batch.callbacks:
                try:
                    fn(self._engine)
                except Exception:  # noqa: BLE001 - a failing callback must not stop the writer
                    logger.exception("after-commit callback %r failed", fn)
            return written + len(batch.callbacks)

    def _failed(self, batch: Pending, err: BaseException) -> None:
        self._requeue(batch)
        s = self.stats
        s.failed_flushes += 1
        s.last_error = error_text(err)
        self._last_error_unix_s = time.time()
        self._consecutive_failures += 1
        if is_transient(err):
            self._row_failures = 0
        else:
            self._row_failures += 1
        delay = self.retry_delay_s()
        self._retry_at_s = self._clock.now() + delay
        self._log.failed(err, self.pending_rows, delay)

    def _write(self, batch: Pending) -> None:
        tables = Base.metadata.tables
        order = [t for t in PARENT_TABLES if t in batch.inserts] + [t for t in batch.inserts if t not in PARENT_TABLES]
        with self._engine.begin() as conn:
            for name in order:
                conn.execute(insert(tables[name]), resolve(batch.inserts[name]))
            for u in batch.updates:
                update_row(conn, u.table, u.pk, u.values, u.where)

    def _bisect(self, batch: Pending) -> int:
        """Write ``batch`` in halves until each failing row stands alone; quarantine those. Returns the rows
        written. A transient error midway requeues what is left (what was committed stays) and raises."""
        chunks: deque[list[Op]] = deque([batch.ops()])
        written = 0
        bad: list[Quarantined] = []
        while chunks:
            chunk = chunks.popleft()
            try:
                with self._engine.begin() as conn:
                    write_ops(conn, chunk)
                written += len(chunk)
            except Exception as err:  # noqa: BLE001 - a row that cannot be written, or the database
                if is_transient(err):
                    left = [op for c in (chunk, *chunks) for op in c]
                    with self._lock:
                        self._unstored.extend(bad)
                    # What is left is requeued by flush's handler; what was written is not written again.
                    batch.inserts, batch.updates = {}, []
                    rest = Pending.of_ops(left, batch.callbacks, batch.oldest_s)
                    batch.inserts, batch.updates, batch.n_rows = rest.inserts, rest.updates, rest.n_rows
                    self.stats.rows_written += written
                    raise
                if len(chunk) == 1:
                    bad.append(Quarantined(chunk[0], error_text(err)))
                else:
                    mid = len(chunk) // 2
                    chunks.appendleft(chunk[mid:])
                    chunks.appendleft(chunk[:mid])
        if bad:
            s = self.stats
            s.quarantined_batches += 1
            s.quarantined_rows += len(bad)
            logger.error(
                "quarantined %d of %d rows that cannot be written (first: %s into %s: %s); wrote the other %d",
                len(bad),
                len(bad) + written,
                bad[0].op.kind,
                bad[0].op.table,
                bad[0].error,
                written,
            )
            with self._lock:
                self._unstored.extend(bad)
            self._store_quarantine()
        return written

    def _store_quarantine(self) -> None:
        """Move the quarantined rows into ``writer_quarantine``; on failure keep them for the next flush."""
        with self._lock:
            todo, self._unstored = self._unstored, []
        if not todo:
            return
        stamp = dt.datetime.now(dt.UTC)
        try:
            with self._engine.begin() as conn:
                conn.execute(insert(WriterQuarantineRow), [quarantine_record(q, stamp) for q in todo])
        except Exception as err:  # noqa: BLE001 - kept in memory and retried; the failure shows in health
            with self._lock:
                self._unstored = todo + self._unstored
            self.stats.last_error = error_text(err)
            now = self._clock.now()
            if now - self._quarantine_logged_s >= LOG_SUMMARY_EVERY_S:  # rate-limited like the flush log
                self._quarantine_logged_s = now
                logger.error("could not store %d quarantined rows yet (kept, retried): %s", len(todo), error_text(err))

    def _requeue(self, batch: Pending) -> None:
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
            try:
                self.poll()
            except Exception:  # noqa: BLE001 - flush handles its own errors; this keeps the thread alive regardless
                logger.exception("writer thread: unexpected error; going on")

    def stop(self, drain_s: float = STOP_DRAIN_S) -> None:
        """Stop the thread and flush everything still pending, retrying a failing flush for up to ``drain_s``."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        deadline = time.monotonic() + drain_s
        self.flush()
        while self.pending_rows and self._consecutive_failures and time.monotonic() < deadline:
            time.sleep(min(self.retry_delay_s(), max(0.0, deadline - time.monotonic())))
            self.flush()
        left = self.pending_rows
        if left:
            logger.error("writer stopped with %d rows it could not write: %s", left, self.stats.last_error)
