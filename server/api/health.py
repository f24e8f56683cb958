"""``GET /healthz``."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Response
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from server.deps import StateDep
from server.schemas import Health

logger = logging.getLogger(__name__)
router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz(state: StateDep, response: Response) -> Health:
    """200 with the database reachable, 503 when it is not."""
    try:
        with state.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        db_ok = True
    except SQLAlchemyError:
        logger.exception("health check: database unreachable")
        db_ok = False
        response.status_code = 503
    w = state.writer
    return Health(
        status="ok" if db_ok else "db_unreachable",
        db_ok=db_ok,
        active_sessions=len(state.manager.active()),
        writer_pending_rows=w.pending_rows,
        writer_rows_written=w.stats.rows_written,
        writer_max_flush_ms=w.stats.max_flush_ms,
        refused_messages=state.refused_messages.total(),
    )
