"""``GET /healthz``: the database, every batched writer and every session worker, in one answer.

In process mode the web process's writer writes almost nothing: each session worker has its own
``BatchWriter``, and each worker pushes that writer's ``health()`` over its pipe every second
(``server.workers``). This route reads those reports (it never waits for a worker) and answers 503,
with ``status`` naming the most serious problem, when the database is unreachable, a worker died in
the last minute, a writer's thread is dead, its last flush failed, it quarantined rows, or a worker
stopped reporting.
"""

from __future__ import annotations

import logging
import time
from typing import NamedTuple

from fastapi import APIRouter, Response
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from server.deps import AppState, StateDep
from server.persistence import WriterHealth
from server.schemas import Health, HealthStatus, WorkerDeathOut, WorkerOut, WriterHealthOut
from server.workers import ProcessRuntime, WorkerHealth

logger = logging.getLogger(__name__)
router = APIRouter(tags=["health"])

STATUS_ORDER: tuple[HealthStatus, ...] = (
    "db_unreachable",
    "worker_dead",
    "writer_dead",
    "writer_failing",
    "rows_quarantined",
    "worker_unresponsive",
)
"""The problems, most serious first; ``status`` is the first one found."""


class Problem(NamedTuple):
    status: HealthStatus
    message: str


def writer_healths(state: AppState) -> list[WriterHealth]:
    """Every writer's health: the web process's and each active worker's last report (an export's guard and
    the study monitor's alert read these; ``ProcessRuntime.flush`` refreshes a worker's report)."""
    out = [state.writer.health()]
    for rt in state.manager.active():
        if isinstance(rt, ProcessRuntime) and (w := rt.worker_health().writer) is not None:
            out.append(w)
    return out


def _writer_out(h: WriterHealth, *, source: str, session_id: int | None, pid: int | None) -> WriterHealthOut:
    return WriterHealthOut.of(h, source=source, session_id=session_id, pid=pid)


def writer_problems(h: WriterHealth, who: str) -> list[Problem]:
    """What is wrong with one writer (``who`` names it in the messages)."""
    out = []
    if not h.alive:
        out.append(Problem("writer_dead", f"{who}: the writer thread is not running ({h.pending_rows} rows pending)"))
    if h.consecutive_failures:
        out.append(
            Problem(
                "writer_failing",
                f"{who}: the last {h.consecutive_failures} flushes failed ({h.pending_rows} rows kept): {h.last_error}",
            )
        )
    if h.quarantined_batches:
        out.append(Problem("rows_quarantined", f"{who}: {h.quarantined_batches} batches could not be written"))
    return out


def worker_problems(w: WorkerHealth) -> list[Problem]:
    """What is wrong with one session worker and its writer."""
    who = f"session {w.session_id} worker (pid {w.pid})"
    if not w.alive:
        return [Problem("worker_dead", f"{who} is dead")]
    out = [] if w.writer is None else writer_problems(w.writer, who)
    if not w.responsive:
        out.append(Problem("worker_unresponsive", f"{who}: no health report for {w.health_age_s:.0f} s"))
    return out


def overall_status(problems: list[Problem]) -> HealthStatus:
    """``ok``, or the most serious of ``problems``."""
    found = {p.status for p in problems}
    return next((s for s in STATUS_ORDER if s in found), "ok")


@router.get("/healthz", response_model=Health, responses={503: {"model": Health, "description": "a problem"}})
def healthz(state: StateDep, response: Response) -> Health:
    """200 when the database answers and every writer and worker is well; 503 naming the problem otherwise."""
    problems: list[Problem] = []
    try:
        with state.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        db_ok = True
    except SQLAlchemyError as err:
        logger.warning("health check: database unreachable (%s)", err)
        db_ok = False
        problems.append(Problem("db_unreachable", f"the database does not answer: {err}"))
    web = state.writer.health()
    healths = [web]
    writers = [_writer_out(web, source="web", session_id=None, pid=None)]
    problems += writer_problems(web, "web process")
    active = state.manager.active()
    workers: list[WorkerOut] = []
    for rt in active:
        if not isinstance(rt, ProcessRuntime):
            continue  # a session thread of this process writes through the web process's writer
        w = rt.worker_health()
        workers.append(
            WorkerOut(
                session_id=w.session_id, pid=w.pid, alive=w.alive, responsive=w.responsive, health_age_s=w.health_age_s
            )
        )
        if w.writer is not None:
            healths.append(w.writer)
            writers.append(_writer_out(w.writer, source="worker", session_id=w.session_id, pid=w.pid))
        problems += worker_problems(w)
    deaths = state.manager.recent_deaths(time.time())
    problems += [Problem("worker_dead", f"session {d.session_id}: {d.reason}") for d in deaths]
    status = overall_status(problems)
    if status != "ok":
        response.status_code = 503
    return Health(
        status=status,
        problems=[p.message for p in problems],
        db_ok=db_ok,
        active_sessions=len(active),
        writers=writers,
        workers=workers,
        worker_deaths=[WorkerDeathOut(session_id=d.session_id, reason=d.reason, unix_s=d.unix_s) for d in deaths],
        writer_pending_rows=sum(h.pending_rows for h in healths),
        writer_rows_written=sum(h.rows_written for h in healths),
        writer_max_flush_ms=state.writer.stats.max_flush_ms,
        refused_messages=state.refused_messages.total(),
    )
