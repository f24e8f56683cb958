"""FastAPI dependencies and their aliases."""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Annotated
from urllib.parse import quote

from fastapi import Depends, HTTPException, Request, status
from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from server.auth import AdminAuth, AdminIdentity, AuthRefusal, RequestFacts
from server.manager import RuntimeManager
from server.persistence import BatchWriter, error_text, is_transient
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


logger = logging.getLogger(__name__)

DB_UNAVAILABLE_DETAIL = "the database did not store this change ({error}); nothing was saved, please try again"
"""The 503's detail when the database refuses a request's writes (read-only, full, unreachable)."""


def db_unavailable(err: BaseException) -> HTTPException:
    """The 503 of a request whose writes the database refused."""
    return HTTPException(
        status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
        detail=DB_UNAVAILABLE_DETAIL.format(error=error_text(err)),
        headers={"Retry-After": "5"},
    )


def get_state(request: HTTPConnection) -> AppState:
    """The app's open resources."""
    return request.app.state.tgld


StateDep = Annotated[AppState, Depends(get_state)]


def get_db(state: StateDep) -> Iterator[Session]:
    """A DB session committed when the route returns, *before* the response is sent (``scope="function"``
    below): a commit the database refuses is a 503 and nothing is stored, never a 2xx for a row that is
    not there. A transient database error inside the route (read-only, full, unreachable) is a 503 too."""
    with state.sessions() as db:
        try:
            yield db
        except SQLAlchemyError as err:
            db.rollback()
            if is_transient(err):
                logger.error("request refused by the database: %s", error_text(err))
                raise db_unavailable(err) from None
            raise
        except BaseException:
            db.rollback()
            raise
        try:
            db.commit()
        except Exception as err:  # noqa: BLE001 - whatever stopped the commit, the client must not hear "stored"
            db.rollback()
            logger.error("commit refused by the database: %s", error_text(err))
            raise db_unavailable(err) from None


SessionDep = Annotated[Session, Depends(get_db, scope="function")]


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
    if identity.token_id is not None:
        state.auth.note_token_use(state.sessions, identity.token_id)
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
