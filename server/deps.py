"""FastAPI dependencies and their aliases."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, HTTPException, status
from fastapi.security import HTTPBasic, HTTPBasicCredentials
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from server import crud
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
