"""Study routes: studies, participants in bulk, link sheets, the live monitor, steering and the audit log.

Every route needs the admin (``server.deps.require_admin``, whatever login it checks). The study page
is ``/admin/studies/{id}`` (``web_ui/static/study.html``); the rest is under ``/api/admin``.
"""

from __future__ import annotations

import csv
import dataclasses
import html
import io
from collections.abc import Iterator
from contextlib import contextmanager

from fastapi import APIRouter, Depends, HTTPException, Query, status
from fastapi.responses import FileResponse, HTMLResponse, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from server import crud, monitor, steering, studies, study
from server.api.health import writer_healths
from server.api.study_schemas import (
    AuditPublic,
    BulkCreate,
    BulkCreated,
    ConditionTallyPublic,
    Deleted,
    Monitor,
    MonitorSession,
    SessionLink,
    SteerRequest,
    SteerResult,
    StudyCreate,
    StudyDetail,
    StudyPublic,
)
from server.deps import AdminDep, AppState, ManagerDep, SessionDep, StateDep, require_admin
from server.errors import RuntimeStoppedError
from server.models import SessionRow, Study, utcnow
from server.persistence import writer_alert
from server.schemas import error_responses

router = APIRouter(tags=["studies"], dependencies=[Depends(require_admin)], responses=error_responses(401, 503))


def _study(db: Session, study_id: int) -> Study:
    row = db.get(Study, study_id)
    if row is None:
        raise HTTPException(status_code=404, detail=f"no study {study_id}")
    return row


def _public(row: Study, counts: dict[int, tuple[int, int]]) -> StudyPublic:
    n, done = counts.get(row.id, (0, 0))
    return StudyPublic(
        study_id=row.id,
        name=row.name,
        description=row.description or "",
        target_n=row.target_n,
        is_demo=row.is_demo,
        protocol_id=row.protocol_id,
        protocol_version=row.protocol_version,
        counterbalancing=row.counterbalancing,
        sessions=n,
        completed=done,
        created_at=row.created_at,
    )


def _tallies(db: Session, study_id: int) -> list[ConditionTallyPublic]:
    return [
        ConditionTallyPublic(condition_order=list(t.condition_order), sessions=t.sessions, completed=t.completed)
        for t in studies.tally_conditions(db=db, study_id=study_id)
    ]


def _link(state: AppState, row: SessionRow, code: str) -> SessionLink:
    link = f"/p/{row.token}"
    return SessionLink(
        session_id=row.id,
        participant_code=code,
        participant_index=row.participant_index,
        condition_order=list(row.condition_order),
        is_test=row.is_test,
        link=link,
        url=f"{state.settings.base_url}{link}",
    )


# -- pages ---------------------------------------------------------------------------------


@router.get("/admin/studies/{study_id}", include_in_schema=False)
def study_page(study_id: int, db: SessionDep) -> FileResponse:
    """A study's own page (``web_ui/static/study.html``): its participants, live monitor and steering."""
    from web_ui.viser_client import STATIC_DIR

    _study(db, study_id)
    path = STATIC_DIR / "study.html"
    if not path.is_file():
        raise HTTPException(status_code=503, detail="the study page is not installed (web_ui/static)")
    return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-store"})


# -- studies -------------------------------------------------------------------------------


@router.get("/api/admin/studies", response_model=list[StudyPublic])
def list_studies(db: SessionDep, include_demo: bool = True) -> list[StudyPublic]:
    """Every study, newest first, with its session and completion counts."""
    counts = studies.session_counts(db=db)
    q = select(Study).order_by(Study.id.desc())
    if not include_demo:
        q = q.where(Study.is_demo.is_(False))
    return [_public(s, counts) for s in db.scalars(q)]


@router.post(
    "/api/admin/studies",
    response_model=StudyDetail,
    status_code=status.HTTP_201_CREATED,
    responses=error_responses(409),
)
def create_study(body: StudyCreate, db: SessionDep, state: StateDep, admin: AdminDep) -> StudyDetail:
    """A new study that snapshots the server's protocol; 409 when the name is taken."""
    row = studies.create_study(
        db=db,
        name=body.name,
        protocol=state.study.protocol,
        description=body.description,
        target_n=body.target_n,
        is_demo=body.is_demo,
    )
    crud.audit(db=db, actor=admin, action="create_study", study_id=row.id, detail=f"study {row.name!r}")
    return get_study(row.id, db, state)


@router.get("/api/admin/studies/{study_id}", response_model=StudyDetail)
def get_study(study_id: int, db: SessionDep, state: StateDep) -> StudyDetail:
    """One study with its protocol's conditions and the tally of completed participants per condition order."""
    row = _study(db, study_id)
    protocol = study.study_protocol(db=db, study=row, fallback=state.study.protocol)
    base = _public(row, studies.session_counts(db=db))
    return StudyDetail(**base.model_dump(), conditions=list(protocol.blocks.conditions), tallies=_tallies(db, study_id))


@router.post(
    "/api/admin/studies/{study_id}/participants",
    response_model=BulkCreated,
    status_code=201,
    responses=error_responses(404, 409) | {422: {"description": "the codes or the pattern cannot be used"}},
)
def create_participants(
    study_id: int, body: BulkCreate, db: SessionDep, state: StateDep, admin: AdminDep
) -> BulkCreated:
    """Sessions in bulk from a code pattern or a pasted list; all or none (409 naming the codes taken)."""
    row = _study(db, study_id)
    try:
        if (body.pattern is None) == (body.codes is None):
            raise studies.CodeListError("give either a code pattern with a count, or a list of codes")
        if body.pattern is not None:
            if body.count is None:
                raise studies.CodeListError("a code pattern needs a count (how many sessions to make)")
            codes = studies.codes_from_pattern(body.pattern, body.count, body.start)
        else:
            assert body.codes is not None
            codes = studies.parse_code_list(body.codes)
    except studies.CodeListError as err:
        raise HTTPException(status_code=422, detail=str(err)) from None
    made = studies.create_sessions(
        db=db,
        study_row=row,
        codes=codes,
        protocol=state.study.protocol,
        default_gamma=state.settings.default_gamma,
        is_test=body.is_test,
    )
    codes_of = dict(crud.participant_codes(db=db, session_ids=[s.id for s in made]))
    kind = "test sessions" if body.is_test else "sessions"
    crud.audit(
        db=db, actor=admin, action="create_sessions", study_id=row.id, detail=f"{len(made)} {kind}: {', '.join(codes)}"
    )
    return BulkCreated(study_id=row.id, sessions=[_link(state, s, codes_of[s.id]) for s in made])


def _links(db: Session, state: AppState, study_id: int, ids: str | None) -> tuple[Study, list[SessionLink]]:
    row = _study(db, study_id)
    wanted: set[int] | None = None
    if ids:
        try:
            wanted = {int(x) for x in ids.split(",") if x.strip()}
        except ValueError:
            raise HTTPException(status_code=422, detail="ids: a comma-separated list of session ids") from None
    out = [
        _link(state, s, code)
        for s, code, _name in crud.list_sessions(db=db, study_id=study_id)
        if wanted is None or s.id in wanted
    ]
    out.sort(key=lambda s: s.participant_index)
    return row, out


@router.get("/api/admin/studies/{study_id}/links.csv", response_class=Response)
def links_csv(study_id: int, db: SessionDep, state: StateDep, ids: str | None = None) -> Response:
    """The participant links as CSV (``?ids=1,2,3`` for some sessions); each link is its participant's key."""
    row, links = _links(db, state, study_id, ids)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["participant_code", "session_id", "participant_index", "condition_order", "is_test", "url"])
    for s in links:
        w.writerow(
            [s.participant_code, s.session_id, s.participant_index, " > ".join(s.condition_order), s.is_test, s.url]
        )
    return Response(
        buf.getvalue(),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{row.name}-links.csv"', "Cache-Control": "no-store"},
    )


SHEET = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<link rel="stylesheet" href="/static/study.css"></head>
<body class="sheet"><h1>{title}</h1>
<p class="sheet-note">Each link opens one participant's session: hand each card to its participant only.</p>
<div class="cards">{cards}</div></body></html>
"""
CARD = """<section class="card"><h2>{code}</h2>{qr}<p class="card-url">{url}</p></section>"""


@router.get("/api/admin/studies/{study_id}/links.html", response_class=HTMLResponse)
def links_sheet(study_id: int, db: SessionDep, state: StateDep, ids: str | None = None) -> HTMLResponse:
    """A printable sheet: one card per participant with its code, link and the link as a QR code (segno)."""
    import segno

    row, links = _links(db, state, study_id, ids)
    cards = "".join(
        CARD.format(
            code=html.escape(s.participant_code),
            qr=segno.make(s.url, error="m").svg_inline(scale=3, title=f"QR code of {s.participant_code}'s link"),
            url=html.escape(s.url),
        )
        for s in links
    )
    title = html.escape(f"{row.name}: participant links")
    return HTMLResponse(SHEET.format(title=title, cards=cards), headers={"Cache-Control": "no-store"})


# -- the live monitor ----------------------------------------------------------------------


@router.get("/api/admin/studies/{study_id}/monitor", response_model=Monitor)
def study_monitor(study_id: int, db: SessionDep, state: StateDep, manager: ManagerDep) -> Monitor:
    """Every session of the study, live: drive k of n, phase, time on the step, connections, time since the
    page's last input, speed, p_j and missed deadlines of a running drive, and alerts."""
    row = _study(db, study_id)
    now = utcnow()
    tick_ms = 1e3 / state.scenario.rates.sim_hz
    out = []
    for s, code, _name in crud.list_sessions(db=db, study_id=study_id):
        study.ensure_snapshot(db=db, row=s, protocol=state.study.protocol)
        _protocol, steps = study.session_protocol(s)
        rt = manager.get(s.token, wait=False)
        snap = rt.snapshot() if rt is not None else None
        facts = monitor.SessionFacts(
            session_id=s.id,
            participant_code=code,
            is_test=s.is_test,
            phase=s.phase,
            step_index=s.current_step,
            steps=steps,
            condition_order=list(s.condition_order),
            step_started_at=s.step_started_at,
        )
        rec = monitor.record(
            facts, snapshot=snap, dead=rt.dead if rt is not None else None, now=now, tick_period_ms=tick_ms
        )
        port = snap.get("viser_port") if snap is not None else None
        out.append(
            MonitorSession(
                **dataclasses.asdict(rec),
                link=f"/p/{s.token}",
                preview=f"/p/{s.token}?preview=1",
                viser_port=port if isinstance(port, int) else None,
            )
        )
    tallies = _tallies(db, study_id)
    return Monitor(
        study_id=study_id,
        at=now,
        sessions=out,
        alerts=[a for a in (writer_alert(writer_healths(state)),) if a is not None],  # every worker's writer too
        tallies=tallies,
        target_n=row.target_n,
        completed=sum(t.completed for t in tallies),
    )


@router.get("/api/admin/studies/{study_id}/audit", response_model=list[AuditPublic])
def study_audit(study_id: int, db: SessionDep, limit: int = Query(default=200, ge=1, le=5000)) -> list[AuditPublic]:
    """The study's audit log, newest first: who did what, when."""
    _study(db, study_id)
    return [
        AuditPublic(
            at=e.at,
            actor=e.actor,
            action=e.action,
            session_id=e.session_id,
            participant_code=e.participant_code,
            trial_id=e.trial_id,
            detail=e.detail,
        )
        for e in crud.list_audit(db=db, study_id=study_id, limit=limit)
    ]


# -- steering ------------------------------------------------------------------------------


@contextmanager
def _worker_errors() -> Iterator[None]:
    """A session worker that died or does not answer mid-action: 503 with a message, not a 500."""
    try:
        yield
    except RuntimeStoppedError as err:
        raise HTTPException(
            status_code=503, detail=f"the session's worker did not take the action ({err}); try again"
        ) from None


def _target(db: Session, session_id: int) -> steering.Target:
    try:
        return steering.target(db=db, session_id=session_id)
    except LookupError as err:
        raise HTTPException(status_code=404, detail=str(err)) from None


@router.post("/api/admin/sessions/{session_id}/steer", response_model=SteerResult, responses=error_responses(404, 409))
def steer_session(
    session_id: int, body: SteerRequest, db: SessionDep, manager: ManagerDep, admin: AdminDep
) -> SteerResult:
    """Interrupt the running drive, then repeat or skip it; or close the session. 409 when it does not apply."""
    t = _target(db, session_id)
    with _worker_errors():
        if body.action == "close":
            phase = steering.close(db=db, manager=manager, t=t, actor=admin)
        else:
            phase = steering.steer_drive(db=db, manager=manager, t=t, actor=admin, action=body.action)
    return SteerResult(session_id=session_id, action=body.action, phase=phase)


@router.post("/api/admin/sessions/{session_id}/reissue", response_model=SessionLink, responses=error_responses(404))
def reissue_link(session_id: int, db: SessionDep, state: StateDep, manager: ManagerDep, admin: AdminDep) -> SessionLink:
    """A new link for the session; the old link stops working at once."""
    t = _target(db, session_id)
    with _worker_errors():
        steering.reissue(db=db, manager=manager, writer=state.writer, t=t, actor=admin)
    return _link(state, t.row, t.code)


@router.delete(
    "/api/admin/sessions/{session_id}",
    response_model=Deleted,
    responses=error_responses(404, 409) | {422: {"description": "the confirmation is not the participant code"}},
)
def delete_session(
    session_id: int, db: SessionDep, state: StateDep, manager: ManagerDep, admin: AdminDep, confirm: str = ""
) -> Deleted:
    """Delete a test session (or a demo study's) with all its rows; ``?confirm=CODE`` repeats its code."""
    t = _target(db, session_id)
    code = t.code
    try:
        with _worker_errors():
            steering.delete(db=db, manager=manager, writer=state.writer, t=t, actor=admin, confirm=confirm)
    except steering.ConfirmationError as err:
        raise HTTPException(status_code=422, detail=str(err)) from None
    return Deleted(session_id=session_id, participant_code=code)
