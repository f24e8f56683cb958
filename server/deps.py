"""FastAPI dependencies and their aliases."""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, HTTPException, status
from fastapi.security import HTTPBasic, HTTPBasicCredentials
from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from server import crud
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

_basic = HTTPBasic(auto_error=False, realm="TGLD Lab admin")


def require_admin(db: SessionDep, credentials: Annotated[HTTPBasicCredentials | None, Depends(_basic)]) -> str:
    """The admin's user name; 401 without valid HTTP Basic credentials."""
    if credentials is None or not crud.check_admin(db=db, username=credentials.username, password=credentials.password):
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="admin credentials required",
            headers={"WWW-Authenticate": 'Basic realm="TGLD Lab admin"'},
        )
    return credentials.username


AdminDep = Annotated[str, Depends(require_admin)]


def get_manager(state: StateDep) -> RuntimeManager:
    """The runtime registry."""
    return state.manager


ManagerDep = Annotated[RuntimeManager, Depends(get_manager)]


def get_writer(state: StateDep) -> BatchWriter:
    """The batched writer."""
    return state.writer


WriterDep = Annotated[BatchWriter, Depends(get_writer)]
