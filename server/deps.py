"""FastAPI dependencies and their aliases."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Annotated
from urllib.parse import quote

from fastapi import Depends, HTTPException, Request, status
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from server.auth import AdminAuth, AdminIdentity, AuthRefusal, RequestFacts
from server.manager import RuntimeManager
from server.persistence import BatchWriter
from server.replay import ReplayRegistry
from server.settings import Settings
from server.study import StudyProtocol
from tgld.scenario import Scenario


@dataclass(slots=True)
class AppState:
    """Everything the lifespan opens; ``app.state.tgld``."""

    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    writer: BatchWriter
    manager: RuntimeManager
    scenario: Scenario
    study: StudyProtocol
    replays: ReplayRegistry
    """The open trial replays."""
    refused_messages: Counter[str] = field(default_factory=Counter)
    """Websocket messages refused, by reason (``too_long``, ``not_json``, ``unknown_type``, ``bad_input``, ...).
    Counted on the event loop only."""
    auth: AdminAuth = field(default_factory=AdminAuth)
    """Admin logins, sessions, API tokens and the failed-login throttle (``server.auth``)."""


def get_state(request: HTTPConnection) -> AppState:
    """The app's open resources."""
    return request.app.state.tgld


StateDep = Annotated[AppState, Depends(get_state)]


def get_db(state: StateDep) -> Iterator[Session]:
    """A DB session committed when the request succeeds."""
    with state.sessions() as db:
        try:
            yield db
            db.commit()
        except BaseException:
            db.rollback()
            raise


SessionDep = Annotated[Session, Depends(get_db)]


def request_facts(request: Request, state: AppState) -> RequestFacts:
    """What ``server.auth`` reads of a request."""
    return RequestFacts(
        method=request.method,
        headers=request.headers,
        cookies=request.cookies,
        client=request.client.host if request.client is not None else "unknown",
        scheme=request.url.scheme,
        base_url=state.settings.base_url,
    )


def require_admin_identity(request: Request, db: SessionDep, state: StateDep) -> AdminIdentity:
    """The admin behind the request (``server.auth``: session cookie + CSRF, or a bearer API token).

    The one check every admin route uses. A page (a GET outside ``/api/``) without a login is sent to
    ``/login``; everything else gets the refusal's status (401, or 403 for a missing CSRF token).
    """
    try:
        identity = state.auth.identify(db, request_facts(request, state))
    except AuthRefusal as err:
        if err.status_code == 401 and request.method == "GET" and not request.url.path.startswith("/api/"):
            query = request.url.query
            target = quote(request.url.path + (f"?{query}" if query else ""), safe="/")
            raise HTTPException(
                status_code=status.HTTP_303_SEE_OTHER, headers={"Location": f"/login?next={target}"}
            ) from None
        raise HTTPException(status_code=err.status_code, detail=err.detail, headers=err.headers or None) from None
    request.state.admin = identity
    return identity


AdminIdentityDep = Annotated[AdminIdentity, Depends(require_admin_identity)]


def require_admin(identity: AdminIdentityDep) -> str:
    """The admin's name for audit logs (``AdminIdentity.who``); refuses as ``require_admin_identity`` does."""
    return identity.who


AdminDep = Annotated[str, Depends(require_admin)]


def get_manager(state: StateDep) -> RuntimeManager:
    """The runtime registry."""
    return state.manager


ManagerDep = Annotated[RuntimeManager, Depends(get_manager)]


def get_writer(state: StateDep) -> BatchWriter:
    """The batched writer."""
    return state.writer


WriterDep = Annotated[BatchWriter, Depends(get_writer)]
