"""Admin API under ``/api/admin``: every route needs the admin login (``server.deps.require_admin``, see
``server.auth``: session cookie + CSRF token, or a bearer API token).

Studies, bulk links, the monitor and steering are in ``server.api.studies``.
"""

from __future__ import annotations

import re
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path, status
from fastapi.responses import StreamingResponse
from sqlalchemy import select

from server import crud, export, study
from server.api.health import writer_healths
from server.deps import AdminDep, ManagerDep, SessionDep, StateDep, require_admin
from server.models import Study, Trial
from server.schemas import (
    MAX_SQL_INT,
    ExportTables,
    ReplayStarted,
    SessionCreate,
    SessionCreated,
    SessionPublic,
    TrialPublic,
    error_responses,
)

router = APIRouter(
    prefix="/api/admin", tags=["admin"], dependencies=[Depends(require_admin)], responses=error_responses(401, 403, 503)
)


@router.post("/sessions", response_model=SessionCreated, status_code=status.HTTP_201_CREATED)
def create_session(body: SessionCreate, db: SessionDep, state: StateDep, _admin: AdminDep) -> SessionCreated:
    """A new session; the participant opens ``link``."""
    s = state.settings
    row = study.create_session(
        db=db,
        participant_code=body.participant_code,
        study_name=body.study,
        protocol=state.study.protocol,
        default_gamma=s.default_gamma,
    )
    link = f"/p/{row.token}"
    return SessionCreated(session_id=row.id, token=row.token, link=link, url=f"{s.base_url}{link}")


@router.get("/sessions", response_model=list[SessionPublic])
def list_sessions(db: SessionDep, manager: ManagerDep) -> list[SessionPublic]:
    """Every session, newest first, with its live phase when active."""
    out = []
    for row, code, study_name in crud.list_sessions(db=db):
        rt = manager.get(row.token, wait=False)
        out.append(
            SessionPublic(
                session_id=row.id,
                participant_code=code,
                study=study_name,
                link=f"/p/{row.token}",
                phase=rt.phase if rt is not None else row.phase,
                current_step=rt.step_index if rt is not None else row.current_step,
                condition_order=list(row.condition_order),
                gamma=row.gamma,
                participant_index=row.participant_index,
                protocol_id=row.protocol_id,
                protocol_version=row.protocol_version,
                gamma_scale=row.gamma_scale,
                gamma_refined=row.gamma_refined,
                gamma_source=row.gamma_source,
                style_label=row.style_label,
                created_at=row.created_at,
                updated_at=row.updated_at,
                active=rt is not None,
                is_test=row.is_test,
                study_id=row.study_id,
                viser_port=rt.snapshot().get("viser_port") if rt is not None else None,
            )
        )
    return out


@router.get("/sessions/{session_id}/trials", response_model=list[TrialPublic])
def list_trials(
    session_id: Annotated[int, Path(ge=1, le=MAX_SQL_INT)], db: SessionDep, manager: ManagerDep
) -> list[TrialPublic]:
    """The trials of a session in the order they ran (every attempt), as stored now."""
    manager.flush_all(session_id)  # the admin page polls this: only this session's worker, not all of them
    rows = db.scalars(select(Trial).where(Trial.session_id == session_id).order_by(Trial.started_at)).all()
    return [
        TrialPublic(
            trial_id=t.id,
            index=t.index,
            kind=t.kind,
            step_key=t.step_key,
            attempt=t.attempt,
            condition=t.condition,
            gamma=t.gamma,
            status=t.status,
            end_reason=t.end_reason,
            started_at=t.started_at,
            ended_at=t.ended_at,
            ticks=t.ticks,
            missed_deadlines=t.missed_deadlines,
            trust_score_normalised=t.trust_score_normalised,
            trust_group=t.trust_group,
        )
        for t in rows
    ]


@router.post("/trials/{trial_id}/replay", response_model=ReplayStarted, status_code=status.HTTP_201_CREATED)
def start_replay(trial_id: str, state: StateDep, manager: ManagerDep) -> ReplayStarted:
    """Replay a stored trial in a viser view of its own, at real time and looped (``server.replay``)."""
    from server.replay import NoSuchTrialError

    manager.flush_all()  # a trial still running replays up to now
    try:
        r = state.replays.start(trial_id)
    except NoSuchTrialError as err:
        raise HTTPException(status_code=404, detail=str(err)) from None
    except RuntimeError as err:
        raise HTTPException(status_code=409, detail=str(err)) from None
    return ReplayStarted(
        trial_id=trial_id, viser_port=r.port, frames=len(r.frames), duration_s=r.duration_s, label=r.label
    )


@router.get("/export", response_model=ExportTables)
def export_tables() -> ExportTables:
    """Every export table and what one of its rows is, plus the data dictionary."""
    tables = {name: t.description for name, t in export.TABLES.items()}
    return ExportTables(tables={**tables, export.DICTIONARY_NAME: "one row per column of every table"})


@router.get("/export/{table}.csv", response_class=StreamingResponse)
def export_table(
    table: str, state: StateDep, manager: ManagerDep, study: str | None = None, include_demo: bool = False
) -> StreamingResponse:
    """One export table as CSV (``dictionary`` gives the data dictionary); ``?study=NAME`` keeps one study."""
    if table not in export.TABLES and table != export.DICTIONARY_NAME:
        raise HTTPException(
            status_code=404, detail=f"no export table {table!r}; choose one of {sorted(export.TABLES)} or dictionary"
        )
    manager.flush_all()  # the worker processes' buffers too: the export holds everything up to now
    return StreamingResponse(
        export.iter_csv_bytes(state.engine, table, export.ExportFilter(study=study, include_demo=include_demo)),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{table}.csv"', **_export_headers(state)},
    )


def _export_headers(state) -> dict[str, str]:  # noqa: ANN001 - AppState
    """Refuse an export behind a failed flush (503); warn of quarantined rows (``server.export.guard``)."""
    try:
        return export.checked_headers(state.engine, writer_healths(state))  # every worker's writer too
    except export.UnwrittenRowsError as err:
        raise HTTPException(status_code=503, detail=str(err), headers={"Retry-After": "5"}) from None


@router.get("/export.zip", response_class=StreamingResponse)
def export_zip(
    state: StateDep, manager: ManagerDep, study: str | None = None, include_demo: bool = False
) -> StreamingResponse:
    """The whole dataset (``?study=NAME`` for one study) as a zip: every table as CSV and Parquet, the dictionary."""
    if study is not None:
        with state.engine.connect() as conn:
            if conn.scalar(select(Study.id).where(Study.name == study)) is None:
                raise HTTPException(status_code=404, detail=f"no study {study!r}")
    manager.flush_all()
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{study or 'tgld'}-export.zip")
    return StreamingResponse(
        export.iter_zip(state.engine, export.ExportFilter(study=study, include_demo=include_demo)),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="{name}"', **_export_headers(state)},
    )
