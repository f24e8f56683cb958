"""Admin login routes (``server.auth``): the login page, log in and out, the session, and scripts' API tokens.

- ``GET /login``: the login page (``web_ui/static/login.html``);
- ``POST /api/auth/login``: ``{username, password}`` -> the session cookies (429 + ``Retry-After`` when throttled);
- ``POST /api/auth/logout``: ends the session (needs its CSRF token, like every state-changing admin request);
- ``GET /api/auth/session``: who is logged in, until when, and the CSRF token;
- ``GET|POST /api/admin/tokens``, ``DELETE /api/admin/tokens/{id}``: bearer tokens for scripts. Only a
  logged-in browser manages tokens: a script's token cannot mint or revoke tokens.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from fastapi.responses import FileResponse, JSONResponse
from pydantic import BaseModel, Field

from server.auth import CSRF_COOKIE, SESSION_COOKIE, AdminIdentity, AuthRefusal
from server.deps import AdminIdentityDep, SessionDep, StateDep, request_facts, require_admin_identity
from server.schemas import UtcDateTime, error_responses

router = APIRouter(tags=["auth"])


class LoginBody(BaseModel):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=1024)


class SessionInfo(BaseModel):
    username: str
    csrf_token: str = Field(description="send it as X-CSRF-Token with every state-changing admin request")
    expires_at: UtcDateTime


class TokenCreate(BaseModel):
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    expires_days: int | None = Field(default=90, ge=1, le=365, description="None: until revoked")


class TokenPublic(BaseModel):
    token_id: int
    name: str
    prefix: str
    created_by: str
    created_at: UtcDateTime
    expires_at: UtcDateTime | None
    revoked_at: UtcDateTime | None
    last_used_at: UtcDateTime | None


class TokenCreated(BaseModel):
    token_id: int
    name: str
    token: str = Field(description="shown once: send it as Authorization: Bearer <token>")
    expires_at: UtcDateTime | None


def _refused(err: AuthRefusal) -> HTTPException:
    return HTTPException(status_code=err.status_code, detail=err.detail, headers=err.headers or None)


@router.get("/login", include_in_schema=False)
def login_page() -> FileResponse:
    """The login page; it posts to ``/api/auth/login`` and goes on to ``?next=`` (a path of this site)."""
    from web_ui.viser_client import STATIC_DIR

    path = STATIC_DIR / "login.html"
    if not path.is_file():
        raise HTTPException(status_code=503, detail="the login page is not installed (web_ui/static)")
    return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-store"})


@router.post("/api/auth/login", response_model=SessionInfo, responses=error_responses(401, 403, 429))
def login(body: LoginBody, request: Request, response: Response, db: SessionDep, state: StateDep) -> SessionInfo:
    """Check the password once and open a session: an HttpOnly, SameSite=Strict cookie with an expiry."""
    try:
        made = state.auth.login(db, username=body.username, password=body.password, facts=request_facts(request, state))
    except AuthRefusal as err:
        raise _refused(err) from None
    secure = request.url.scheme == "https"
    common = {"max_age": made.max_age_s, "path": "/", "samesite": "strict", "secure": secure}
    response.set_cookie(SESSION_COOKIE, made.secret, httponly=True, **common)  # type: ignore[arg-type]
    response.set_cookie(CSRF_COOKIE, made.csrf_token, httponly=False, **common)  # type: ignore[arg-type]
    response.headers["Cache-Control"] = "no-store"
    return SessionInfo(username=body.username, csrf_token=made.csrf_token, expires_at=made.expires_at)


def _session_identity(identity: AdminIdentityDep) -> AdminIdentity:
    if identity.via != "session" or identity.session_id is None:
        raise HTTPException(status_code=403, detail="only a logged-in browser can do this, not an API token")
    return identity


SessionIdentityDep = Annotated[AdminIdentity, Depends(_session_identity)]


@router.post("/api/auth/logout", status_code=status.HTTP_204_NO_CONTENT, responses=error_responses(401, 403))
def logout(identity: SessionIdentityDep, db: SessionDep, state: StateDep) -> Response:
    """End the session: its row is revoked (the cookie no longer opens anything) and the cookies are cleared."""
    assert identity.session_id is not None
    state.auth.logout(db, identity.session_id)
    out = Response(status_code=status.HTTP_204_NO_CONTENT)
    out.delete_cookie(SESSION_COOKIE, path="/", samesite="strict", httponly=True)
    out.delete_cookie(CSRF_COOKIE, path="/", samesite="strict")
    return out


@router.get("/api/auth/session", response_model=SessionInfo, responses=error_responses(401, 403))
def session_info(identity: SessionIdentityDep, request: Request, db: SessionDep, state: StateDep) -> SessionInfo:
    """The logged-in admin, the session's expiry and its CSRF token."""
    row = state.auth.session_of(db, request.cookies)
    assert row is not None  # identify() found it a moment ago
    return SessionInfo(username=identity.username, csrf_token=row.csrf_token, expires_at=row.expires_at)


tokens = APIRouter(
    prefix="/api/admin/tokens",
    tags=["admin"],
    dependencies=[Depends(require_admin_identity)],
    responses=error_responses(401, 403),
)


@tokens.get("", response_model=list[TokenPublic])
def list_tokens(_identity: SessionIdentityDep, db: SessionDep, state: StateDep) -> list[TokenPublic]:
    """Every API token (never the token itself: only its prefix)."""
    return [
        TokenPublic(
            token_id=t.id,
            name=t.name,
            prefix=t.prefix,
            created_by=t.created_by,
            created_at=t.created_at,
            expires_at=t.expires_at,
            revoked_at=t.revoked_at,
            last_used_at=t.last_used_at,
        )
        for t in state.auth.list_tokens(db)
    ]


@tokens.post("", response_model=TokenCreated, status_code=status.HTTP_201_CREATED)
def create_token(body: TokenCreate, identity: SessionIdentityDep, db: SessionDep, state: StateDep) -> TokenCreated:
    """A new bearer token for scripts; the response is the only place it is ever shown."""
    made = state.auth.create_token(db, name=body.name, created_by=identity.username, expires_days=body.expires_days)
    return TokenCreated(token_id=made.token_id, name=made.name, token=made.token, expires_at=made.expires_at)


@tokens.delete(
    "/{token_id}", status_code=status.HTTP_204_NO_CONTENT, response_class=Response, responses=error_responses(404)
)
def revoke_token(token_id: int, _identity: SessionIdentityDep, db: SessionDep, state: StateDep) -> Response:
    """Revoke a token at once; 404 when there is no live token with this id."""
    if not state.auth.revoke_token(db, token_id):
        return JSONResponse(status_code=404, content={"detail": f"no live API token {token_id}"})
    return Response(status_code=status.HTTP_204_NO_CONTENT)
