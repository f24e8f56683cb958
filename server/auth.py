"""Admin login: password check once at login, then a server-side session cookie or a bearer API token.

The rules (docs/protocol_server.md, "Admin login"):

- ``POST /api/auth/login`` checks the password with scrypt **once**. It opens a
  server-side session (``admin_sessions``) and sets two cookies: ``tgld_admin``
  (HttpOnly, SameSite=Strict, Path=/, Max-Age = the session's lifetime; Secure
  on https) and ``tgld_csrf`` (the session's CSRF token, readable by the page's
  scripts, SameSite=Strict). Only the SHA-256 of the session cookie is stored,
  so a database dump opens no session. Every later request costs one indexed
  lookup, no KDF.
- CSRF: a cookie-authenticated request that changes state (any method but
  GET/HEAD/OPTIONS) must carry the session's token in ``X-CSRF-Token`` and, when
  the browser says where it comes from (``Origin``, ``Sec-Fetch-Site``), come
  from this site. A cookie-authenticated GET needs the token too, or the
  browser's own ``Sec-Fetch-Site: same-origin`` / ``none`` (a page navigation
  or a download link, which cannot carry a header; browsers do not let pages
  forge ``Sec-*`` headers). We chose this so that a request that merely carries
  the cookie, with no proof of where it comes from, is refused on every admin
  route, reads included.
- Scripts send ``Authorization: Bearer tgld_...``: a token an admin made on a
  logged-in page (``POST /api/admin/tokens``). A token is 256 random bits, so
  its SHA-256 is stored (a slow KDF adds nothing against guessing 256 bits, and
  would cost the 55 ms per request the issue measured). A bearer request is
  not CSRF-checked: browsers never attach it on their own.
- Failed logins are throttled per client address and per user name (the name
  as typed, known or not, so the throttle does not tell names apart):
  ``ThrottleParams``; a locked-out attempt gets 429 with ``Retry-After`` before
  any KDF runs.
- An unknown user name is checked against a dummy scrypt hash made once with
  the same parameters, so known and unknown names take one KDF each.

HTTP Basic is gone: it has no logout and made every request pay the KDF.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import logging
import math
import secrets
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal
from urllib.parse import urlsplit

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from server.login_throttle import LoginThrottle, ThrottleParams
from server.models import AdminApiToken, AdminCredential, AdminSessionRow
from server.security import hash_password, verify_password

logger = logging.getLogger(__name__)

SESSION_COOKIE = "tgld_admin"
"""HttpOnly cookie holding the admin session's secret."""
CSRF_COOKIE = "tgld_csrf"
"""Script-readable cookie holding the session's CSRF token (the page copies it into ``CSRF_HEADER``)."""
CSRF_HEADER = "x-csrf-token"
API_TOKEN_PREFIX = "tgld_"
"""Every API token starts with this, so a leaked one is easy to recognise (and to scan for)."""
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
BROWSER_SAME_SITE = frozenset({"same-origin", "none"})
"""``Sec-Fetch-Site`` values of a request the user or our own pages made (``none``: typed URL, bookmark)."""
SESSION_ROWS_KEPT = dt.timedelta(days=7)
"""Expired session rows are deleted at the next login after this long."""
TOKEN_USE_NOTE_INTERVAL = dt.timedelta(minutes=1)
"""A token's ``last_used_at`` is stored at most this often."""
TOKEN_BYTES = 32
"""Random bytes of a session secret, a CSRF token and an API token (256 bits)."""


@dataclass(frozen=True, slots=True)
class AuthParams:
    """Session and throttle parameters."""

    session_lifetime_s: float = 8 * 3600.0
    """A login lasts one lab day; the cookie's Max-Age and the row's ``expires_at``. No sliding renewal: we
    chose an absolute expiry so that a forgotten browser is logged out by the evening."""
    api_token_max_days: int = 365
    throttle: ThrottleParams = field(default_factory=ThrottleParams)


def _utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _aware(t: dt.datetime) -> dt.datetime:
    """SQLite gives back naive datetimes; every time here is UTC."""
    return t if t.tzinfo is not None else t.replace(tzinfo=dt.UTC)


def sha256_hex(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


class AuthRefusal(Exception):
    """A request the admin routes refuse: its HTTP status, a message for people, and headers."""

    def __init__(self, status_code: int, detail: str, headers: Mapping[str, str] | None = None) -> None:
        super().__init__(detail)
        self.status_code = status_code
        self.detail = detail
        self.headers = dict(headers or {})


@dataclass(frozen=True, slots=True)
class AdminIdentity:
    """Who made an admin request, and how they proved it."""

    username: str
    via: Literal["session", "token"]
    session_id: int | None = None
    token_id: int | None = None
    token_name: str | None = None

    @property
    def who(self) -> str:
        """For audit logs: the user name, or ``token:NAME`` for a script's token."""
        return self.username if self.via == "session" else f"token:{self.token_name}"


@dataclass(frozen=True, slots=True)
class NewSession:
    """What a successful login hands the browser."""

    secret: str
    csrf_token: str
    expires_at: dt.datetime
    max_age_s: int


@dataclass(frozen=True, slots=True)
class NewApiToken:
    """A token made for a script: ``token`` is shown once and never stored."""

    token_id: int
    name: str
    token: str
    prefix: str
    expires_at: dt.datetime | None


@dataclass(frozen=True, slots=True)
class RequestFacts:
    """The parts of an HTTP request the checks read (headers lower-cased)."""

    method: str
    headers: Mapping[str, str]
    cookies: Mapping[str, str]
    client: str
    scheme: str
    base_url: str
    """The server's configured public URL (``Settings.base_url``); its host counts as this site too."""


def same_site_origin(facts: RequestFacts) -> bool:
    """Whether the browser says this request comes from this site (absent ``Origin``/``Sec-Fetch-Site`` pass)."""
    site = facts.headers.get("sec-fetch-site")
    if site is not None and site not in BROWSER_SAME_SITE:
        return False
    origin = facts.headers.get("origin")
    if origin is None:
        return True
    got = urlsplit(origin).netloc.lower()
    ours = {facts.headers.get("host", "").lower(), urlsplit(facts.base_url).netloc.lower()}
    return origin != "null" and got in ours


class AdminAuth:
    """Logins, sessions and tokens; one per app (``AppState.auth``). The wall clock and monotonic clock are
    injected so tests can run expiry and the throttle window on fake time."""

    def __init__(
        self,
        params: AuthParams | None = None,
        *,
        now: Callable[[], dt.datetime] = _utcnow,
        now_s: Callable[[], float] = time.monotonic,
    ) -> None:
        self.params = params or AuthParams()
        self.now = now
        self.throttle = LoginThrottle(self.params.throttle, now_s)
        self._dummy_hash: str | None = None
        self._dummy_lock = threading.Lock()
        self._token_noted: dict[int, dt.datetime] = {}

    # -- login ----------------------------------------------------------------------------------------------

    def dummy_hash(self) -> str:
        """A scrypt hash of a random password with the real parameters, made once (the first login pays it)."""
        with self._dummy_lock:
            if self._dummy_hash is None:
                self._dummy_hash = hash_password(secrets.token_urlsafe(16))
            return self._dummy_hash

    def check_password(self, db: Session, username: str, password: str) -> bool:
        """Exactly one scrypt run whether or not ``username`` exists (equal refusal times)."""
        cred = db.scalar(select(AdminCredential).where(AdminCredential.username == username))
        stored = cred.password_hash if cred is not None else self.dummy_hash()
        ok = verify_password(password, stored)
        return ok and cred is not None

    def login(self, db: Session, *, username: str, password: str, facts: RequestFacts) -> NewSession:
        """A new session for valid credentials; ``AuthRefusal`` 429 when throttled, 403 cross-site, 401 wrong."""
        if not same_site_origin(facts):
            raise AuthRefusal(403, "log in from this server's own login page")
        wait_s = self.throttle.retry_after_s(facts.client, username)
        if wait_s > 0:
            retry = max(1, math.ceil(wait_s))
            raise AuthRefusal(
                429,
                f"too many failed logins from this address or for this user name; try again in {retry} s",
                {"Retry-After": str(retry)},
            )
        if not self.check_password(db, username, password):
            self.throttle.record_failure(facts.client, username)
            raise AuthRefusal(401, "wrong user name or password")
        self.throttle.record_success(facts.client, username)
        now = self.now()
        # Sessions ended over a week ago are of no use any more (a login is rare: this costs nothing).
        db.execute(delete(AdminSessionRow).where(AdminSessionRow.expires_at < now - SESSION_ROWS_KEPT))
        secret, csrf = secrets.token_urlsafe(TOKEN_BYTES), secrets.token_urlsafe(TOKEN_BYTES)
        expires = now + dt.timedelta(seconds=self.params.session_lifetime_s)
        db.add(
            AdminSessionRow(
                token_sha256=sha256_hex(secret),
                csrf_token=csrf,
                username=username,
                client=facts.client[:64],
                created_at=now,
                expires_at=expires,
            )
        )
        db.flush()
        return NewSession(secret, csrf, expires, int(self.params.session_lifetime_s))

    def _live_session(self, db: Session, secret: str) -> AdminSessionRow | None:
        row = db.scalar(select(AdminSessionRow).where(AdminSessionRow.token_sha256 == sha256_hex(secret)))
        if row is None or row.revoked_at is not None or _aware(row.expires_at) <= self.now():
            return None
        return row

    def session_of(self, db: Session, cookies: Mapping[str, str]) -> AdminSessionRow | None:
        """The live session of the request's cookie, if any."""
        secret = cookies.get(SESSION_COOKIE)
        return self._live_session(db, secret) if secret else None

    def logout(self, db: Session, session_id: int) -> None:
        row = db.get(AdminSessionRow, session_id)
        if row is not None and row.revoked_at is None:
            row.revoked_at = self.now()
            db.flush()

    # -- every admin request -------------------------------------------------------------------------------

    def identify(self, db: Session, facts: RequestFacts) -> AdminIdentity:
        """The admin behind a request, or ``AuthRefusal`` (401 without valid credentials, 403 for CSRF)."""
        authz = facts.headers.get("authorization", "")
        scheme, _, value = authz.partition(" ")
        if scheme.lower() == "bearer" and value.strip():
            return self._identify_token(db, value.strip())
        if authz:
            raise AuthRefusal(
                401,
                "send Authorization: Bearer <token> (an API token an admin made), or log in at /login",
                {"WWW-Authenticate": "Bearer"},
            )
        row = self.session_of(db, facts.cookies)
        if row is None:
            detail = "log in at /login" if SESSION_COOKIE not in facts.cookies else "your login expired; log in again"
            raise AuthRefusal(401, detail, {"WWW-Authenticate": "Bearer"})
        sent = facts.headers.get(CSRF_HEADER)
        # Bytes: compare_digest refuses non-ASCII str, and a header may hold any latin-1 text.
        token_ok = sent is not None and hmac.compare_digest(sent.encode("latin-1", "replace"), row.csrf_token.encode())
        if facts.method.upper() in SAFE_METHODS:
            if not token_ok and facts.headers.get("sec-fetch-site") not in BROWSER_SAME_SITE:
                raise AuthRefusal(403, "this request has the admin cookie but no CSRF token (X-CSRF-Token)")
        elif not token_ok:
            raise AuthRefusal(403, "missing or wrong CSRF token (X-CSRF-Token): reload the page")
        elif not same_site_origin(facts):
            raise AuthRefusal(403, "cross-site request refused")
        return AdminIdentity(username=row.username, via="session", session_id=row.id)

    def _identify_token(self, db: Session, token: str) -> AdminIdentity:
        row = db.scalar(select(AdminApiToken).where(AdminApiToken.token_sha256 == sha256_hex(token)))
        now = self.now()
        if row is None or row.revoked_at is not None or (row.expires_at is not None and _aware(row.expires_at) <= now):
            raise AuthRefusal(
                401, "unknown, revoked or expired API token", {"WWW-Authenticate": 'Bearer error="invalid_token"'}
            )
        return AdminIdentity(username=row.created_by, via="token", token_id=row.id, token_name=row.name)

    def note_token_use(self, sessions: Callable[[], Session], token_id: int) -> None:
        """Store a token's ``last_used_at``, at most once a minute per token, in a transaction of its own.

        Not in the request's: a read must not write (a read-only database still serves the admin's GETs),
        and a failure here never fails the request (the time of last use is for people, not for checks).
        """
        now = self.now()
        with self._dummy_lock:
            last = self._token_noted.get(token_id)
            if last is not None and now - last < TOKEN_USE_NOTE_INTERVAL:
                return
            self._token_noted[token_id] = now
        try:
            with sessions() as db:
                row = db.get(AdminApiToken, token_id)
                if row is not None:
                    row.last_used_at = now
                    db.commit()
        except Exception:  # noqa: BLE001 - best effort, see above
            logger.warning("could not store the last use of API token %d", token_id, exc_info=True)

    # -- API tokens ----------------------------------------------------------------------------------------

    def create_token(self, db: Session, *, name: str, created_by: str, expires_days: int | None) -> NewApiToken:
        if expires_days is not None and not 1 <= expires_days <= self.params.api_token_max_days:
            raise ValueError(f"expires_days must be between 1 and {self.params.api_token_max_days}")
        token = API_TOKEN_PREFIX + secrets.token_urlsafe(TOKEN_BYTES)
        now = self.now()
        expires = now + dt.timedelta(days=expires_days) if expires_days is not None else None
        row = AdminApiToken(
            name=name,
            token_sha256=sha256_hex(token),
            prefix=token[: len(API_TOKEN_PREFIX) + 6],
            created_by=created_by,
            created_at=now,
            expires_at=expires,
        )
        db.add(row)
        db.flush()
        return NewApiToken(row.id, name, token, row.prefix, expires)

    def list_tokens(self, db: Session) -> list[AdminApiToken]:
        return list(db.scalars(select(AdminApiToken).order_by(AdminApiToken.id)).all())

    def revoke_token(self, db: Session, token_id: int) -> bool:
        """Whether a live token was revoked."""
        row = db.get(AdminApiToken, token_id)
        if row is None or row.revoked_at is not None:
            return False
        row.revoked_at = self.now()
        db.flush()
        return True
