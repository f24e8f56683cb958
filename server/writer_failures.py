"""What a failed flush of the batched writer means, and how a streak of them is logged.

``is_transient`` tells a database that cannot write now (retried with backoff) from a row that can never
be written (quarantined after ``server.persistence.QUARANTINE_AFTER_FAILURES`` failures in a row);
``FailureLog`` logs a streak once with its traceback, then at most one summary line every
``LOG_SUMMARY_EVERY_S`` (docs/protocol_server.md, "Failure handling").
"""

from __future__ import annotations

import logging

from sqlalchemy.exc import DBAPIError, DisconnectionError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError

from server.clock import Clock

logger = logging.getLogger("server.persistence")
"""The writer's logger (its lines kept the name they had before this module was split off)."""

LOG_SUMMARY_EVERY_S = 5.0
"""During a streak of failed flushes, one summary line at most this often [s] (the first gets a traceback)."""

MAX_ERROR_CHARS = 500
"""``last_error`` and a quarantined row's error are cut to this many characters."""

TRANSIENT_ERRORS: tuple[type[BaseException], ...] = (
    OperationalError,
    InterfaceError,
    DisconnectionError,
    PoolTimeoutError,
    OSError,
)
"""Errors of the database rather than of a row: unreachable, locked, read-only, full, a dropped connection."""


TRANSIENT_SQLSTATES = ("08", "25006", "40", "53", "57", "58")
"""PostgreSQL SQLSTATEs (or their classes) of a database that cannot write now: connection exceptions,
a read-only transaction (a hot standby after a failover), a rollback (serialization, deadlock),
insufficient resources (disk full, out of memory), operator intervention (shutdown) and system errors.
psycopg maps some of them (25006) to ``InternalError``, not ``OperationalError``."""


def is_transient(err: BaseException) -> bool:
    """Whether ``err`` says the database cannot write now (retry) rather than that a row can never be written."""
    if isinstance(err, DBAPIError):
        if err.connection_invalidated:
            return True
        sqlstate = getattr(err.orig, "sqlstate", None)  # psycopg's errors carry it; sqlite3's do not
        if isinstance(sqlstate, str) and sqlstate.startswith(TRANSIENT_SQLSTATES):
            return True
    return isinstance(err, TRANSIENT_ERRORS)


def error_text(err: BaseException) -> str:
    """One line naming ``err``: its type and the first line of its message, cut to ``MAX_ERROR_CHARS``."""
    first = str(err).strip().splitlines()[0] if str(err).strip() else ""
    text = f"{type(err).__name__}: {first}" if first else type(err).__name__
    return text[:MAX_ERROR_CHARS]


class FailureLog:
    """Rate-limited logging of a streak of failed flushes: one traceback, then a summary line at most every
    ``LOG_SUMMARY_EVERY_S``, then one line when a flush passes again."""

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self.streak = 0
        self._since_s = 0.0
        self._last_log_s = 0.0
        self._suppressed = 0

    def failed(self, err: BaseException, n_rows: int, retry_in_s: float) -> None:
        now = self._clock.now()
        self.streak += 1
        if self.streak == 1:
            self._since_s = self._last_log_s = now
            self._suppressed = 0
            logger.error("flush of %d rows failed; keeping them, retrying in %.2f s", n_rows, retry_in_s, exc_info=err)
        elif now - self._last_log_s >= LOG_SUMMARY_EVERY_S:
            self._last_log_s = now
            logger.error(
                "flush still failing: %d attempts in %.1f s (%d not logged), %d rows kept; last error %s",
                self.streak,
                now - self._since_s,
                self._suppressed,
                n_rows,
                error_text(err),
            )
            self._suppressed = 0
        else:
            self._suppressed += 1

    def recovered(self, n_rows: int) -> None:
        if self.streak:
            logger.warning(
                "flush recovered after %d failed attempts in %.1f s; wrote %d rows",
                self.streak,
                self._clock.now() - self._since_s,
                n_rows,
            )
        self.streak = 0
