"""The admin login (``server.auth``): every admin route refuses without credentials and without the CSRF
token, the cookie's attributes, logout and expiry, the throttle, equal refusal times, API tokens, headers."""

from __future__ import annotations

import datetime as dt
import re
import statistics
import time

import pytest
from fastapi.routing import APIRoute, iter_route_contexts
from fastapi.testclient import TestClient

from server.app import create_app
from server.auth import AdminAuth, AuthParams, LoginThrottle, ThrottleParams
from server.clock import FakeClock
from tests.server.conftest import ADMIN_PASSWORD

UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}


def _login(client: TestClient, password: str = ADMIN_PASSWORD, username: str = "admin", **headers: str):
    r = client.post("/api/auth/login", json={"username": username, "password": password}, headers=headers)
    client.cookies.clear()  # every request below says which cookies it sends
    return r


def _session(client: TestClient) -> tuple[str, str]:
    r = _login(client)
    assert r.status_code == 200, r.text
    return r.cookies["tgld_admin"], r.json()["csrf_token"]


def admin_routes(app) -> list[tuple[str, str]]:
    """(method, path with sample parameters) of every route under /api/admin and /admin, and of logout."""
    out = []
    for ctx in iter_route_contexts(app.routes):  # the included routers' routes, with their prefixes
        route = ctx.original_route
        if not isinstance(route, APIRoute) or ctx.path is None:
            continue
        path = ctx.path
        if not (path.startswith("/api/admin") or path == "/admin" or path.startswith("/admin/")) and path not in (
            "/api/auth/logout",
            "/api/auth/session",
        ):
            continue
        concrete = re.sub(r"\{[^}]+\}", "1", path)
        out.extend((m, concrete) for m in sorted(route.methods - {"HEAD"}))
    return out


def _refused(r, *, page_redirect: bool) -> bool:
    if r.status_code in (401, 403):
        return True
    return page_redirect and r.status_code == 303 and r.headers["location"].startswith("/login?next=")


def test_every_admin_route_refuses_without_credentials_and_without_the_csrf_token(client: TestClient) -> None:
    routes = admin_routes(client.app)
    paths = {p for _m, p in routes}
    # The walk sees the routes of every admin module (a new module's routes are walked without changing this test).
    assert {"/admin", "/admin/analysis", "/admin/replay", "/api/admin/sessions", "/api/admin/tokens"} <= paths
    assert {"/api/admin/trials/1/timeline", "/api/admin/trials/1/replay", "/api/auth/logout"} <= paths
    assert any(m in UNSAFE for m, _p in routes) and len(routes) >= 15
    secret, _csrf = _session(client)
    body = {"participant_code": "P1", "name": "x"}
    for method, path in routes:
        page = not path.startswith("/api/")
        r = client.request(method, path, json=body, follow_redirects=False)
        assert _refused(r, page_redirect=page), ("no credentials", method, path, r.status_code, r.text[:200])
        if page:
            assert r.status_code == 303, (method, path)  # a page sends the browser to the login
        r = client.request(method, path, json=body, headers={"Cookie": f"tgld_admin={secret}"}, follow_redirects=False)
        assert r.status_code == 403, ("cookie without CSRF token", method, path, r.status_code, r.text[:200])
        assert "CSRF" in r.json()["detail"]
        if method in UNSAFE:
            # The browser's own same-origin mark is not enough to change state: the token is.
            r = client.request(
                method, path, json=body, headers={"Cookie": f"tgld_admin={secret}", "Sec-Fetch-Site": "same-origin"}
            )
            assert r.status_code == 403, ("same-origin without CSRF token", method, path, r.status_code)


def test_a_login_gives_a_strict_httponly_cookie_with_an_expiry_and_logout_ends_it(client: TestClient) -> None:
    r = client.post("/api/auth/login", json={"username": "admin", "password": ADMIN_PASSWORD})
    assert r.status_code == 200, r.text
    set_cookies = r.headers.get_list("set-cookie")
    (session_cookie,) = [c for c in set_cookies if c.startswith("tgld_admin=")]
    attrs = {a.strip().split("=")[0].lower() for a in session_cookie.split(";")}
    assert {"httponly", "max-age", "path", "samesite"} <= attrs and "samesite=strict" in session_cookie.lower()
    assert f"max-age={int(AuthParams().session_lifetime_s)}" in session_cookie.lower()
    assert "secure" not in attrs  # plain http here; https sets Secure
    client.cookies.clear()
    secret, csrf = r.cookies["tgld_admin"], r.json()["csrf_token"]
    cookie = {"Cookie": f"tgld_admin={secret}"}
    # A page's script (X-CSRF-Token) and a page navigation (Sec-Fetch-Site) are let through.
    assert client.get("/api/admin/sessions", headers={**cookie, "X-CSRF-Token": csrf}).status_code == 200
    assert client.get("/api/admin/sessions", headers={**cookie, "Sec-Fetch-Site": "same-origin"}).status_code == 200
    assert client.get("/api/admin/sessions", headers={**cookie, "Sec-Fetch-Site": "cross-site"}).status_code == 403
    made = client.post(
        "/api/admin/sessions",
        json={"participant_code": "P1", "study": "pilot"},
        headers={**cookie, "X-CSRF-Token": csrf},
    )
    assert made.status_code == 201, made.text
    wrong = client.post("/api/admin/sessions", json={"participant_code": "P2"}, headers={**cookie, "X-CSRF-Token": "x"})
    assert wrong.status_code == 403
    evil = client.post(
        "/api/admin/sessions",
        json={"participant_code": "P3"},
        headers={**cookie, "X-CSRF-Token": csrf, "Origin": "http://evil.example"},
    )
    assert evil.status_code == 403 and "cross-site" in evil.json()["detail"]
    assert client.get("/api/auth/session", headers={**cookie, "X-CSRF-Token": csrf}).json()["username"] == "admin"
    out = client.post("/api/auth/logout", headers={**cookie, "X-CSRF-Token": csrf})
    assert out.status_code == 204
    assert any(c.startswith("tgld_admin=") and "max-age=0" in c.lower() for c in out.headers.get_list("set-cookie"))
    after = client.get("/api/admin/sessions", headers={**cookie, "X-CSRF-Token": csrf})
    assert after.status_code == 401 and "expired" in after.json()["detail"]


def test_a_session_expires(client: TestClient) -> None:
    now = [dt.datetime(2026, 12, 17, 9, 0, tzinfo=dt.UTC)]
    client.app.state.tgld.auth = AdminAuth(now=lambda: now[0])
    secret, csrf = _session(client)
    headers = {"Cookie": f"tgld_admin={secret}", "X-CSRF-Token": csrf}
    assert client.get("/api/admin/sessions", headers=headers).status_code == 200
    now[0] += dt.timedelta(seconds=AuthParams().session_lifetime_s - 1)
    assert client.get("/api/admin/sessions", headers=headers).status_code == 200
    now[0] += dt.timedelta(seconds=2)
    assert client.get("/api/admin/sessions", headers=headers).status_code == 401


def test_pages_without_a_login_go_to_the_login_page_and_it_sends_back_only_to_this_site(client: TestClient) -> None:
    r = client.get("/admin", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login?next=/admin"
    page = client.get("/login")
    assert page.status_code == 200 and 'id="login-form"' in page.text
    js = client.get("/static/login.js").text
    assert 'startsWith("//")' in js  # ?next=//evil.example is not followed (login.js: safeNext)


def test_failed_logins_are_throttled_per_client_with_retry_after(client: TestClient) -> None:
    limit = ThrottleParams().max_failures_per_client
    for _ in range(limit):
        r = _login(client, "wrong-password")
        assert r.status_code == 401 and r.json()["detail"] == "wrong user name or password"
    for password in ("wrong-password", ADMIN_PASSWORD):  # locked out: even the right password waits
        r = _login(client, password)
        assert r.status_code == 429, r.text
        retry_s = int(r.headers["retry-after"])
        assert 0 < retry_s <= ThrottleParams().window_s
        assert f"try again in {retry_s} s" in r.json()["detail"]
    # Another address is not locked out by this one.
    with TestClient(client.app, client=("10.0.0.9", 5000)) as other:
        assert _login(other).status_code == 200


def test_the_throttle_counts_per_user_name_across_addresses_and_forgets_after_its_window() -> None:
    now = [0.0]
    p = ThrottleParams(max_failures_per_client=3, max_failures_per_user=5, window_s=60.0)
    t = LoginThrottle(p, now_s=lambda: now[0])
    for i in range(5):  # five addresses, one failure each, for one name
        assert t.retry_after_s(f"10.0.0.{i}", "admin") == 0
        t.record_failure(f"10.0.0.{i}", "admin")
        now[0] += 1.0
    assert t.retry_after_s("10.0.0.99", "admin") == pytest.approx(55.0)  # the first failure leaves at t = 60
    assert t.retry_after_s("10.0.0.99", "someone-else") == 0
    now[0] = 60.5
    assert t.retry_after_s("10.0.0.99", "admin") == 0
    for _ in range(3):
        t.record_failure("10.0.0.7", f"name{_}")  # unknown names count for the address like known ones
    assert t.retry_after_s("10.0.0.7", "admin") > 0


def test_unknown_and_known_user_names_take_the_same_time_to_refuse(client: TestClient) -> None:
    # The throttle is widened so that it never answers first: this measures the refusal itself.
    wide = ThrottleParams(max_failures_per_client=10_000, max_failures_per_user=10_000)
    client.app.state.tgld.auth = AdminAuth(AuthParams(throttle=wide))
    _login(client, "warm-up")  # makes the dummy hash once (the first unknown name would pay for it otherwise)
    known: list[float] = []
    unknown: list[float] = []
    for i in range(12):  # interleaved, so load on the machine hits both alike
        for name, out in (("admin", known), (f"nobody{i}", unknown)):
            t0 = time.perf_counter()
            r = _login(client, "wrong-password", username=name)
            out.append(time.perf_counter() - t0)
            assert r.status_code == 401 and r.json()["detail"] == "wrong user name or password"
    ratio = statistics.median(unknown) / statistics.median(known)
    print(
        f"login refusal: known name {statistics.median(known) * 1e3:.1f} ms, unknown name "
        f"{statistics.median(unknown) * 1e3:.1f} ms (medians of 12), unknown/known = {ratio:.2f}"
    )
    # The issue measured 1.6-2x before (a dummy hash made per refusal, then checked: two KDF runs).
    assert 1 / 1.5 <= ratio <= 1.5


def test_api_tokens_work_for_scripts_without_csrf_and_can_be_revoked(client: TestClient) -> None:
    secret, csrf = _session(client)
    browser = {"Cookie": f"tgld_admin={secret}", "X-CSRF-Token": csrf}
    made = client.post("/api/admin/tokens", json={"name": "nightly-export", "expires_days": 30}, headers=browser)
    assert made.status_code == 201, made.text
    token, token_id = made.json()["token"], made.json()["token_id"]
    assert token.startswith("tgld_") and len(token) > 40
    bearer = {"Authorization": f"Bearer {token}"}
    assert client.get("/api/admin/sessions", headers=bearer).status_code == 200
    assert client.post("/api/admin/sessions", json={"participant_code": "S1"}, headers=bearer).status_code == 201
    # A token cannot mint or list tokens, and the stored row never holds it.
    assert client.post("/api/admin/tokens", json={"name": "more"}, headers=bearer).status_code == 403
    listed = client.get("/api/admin/tokens", headers=browser).json()
    assert [t["name"] for t in listed] == ["nightly-export"] and token not in str(listed)
    assert listed[0]["last_used_at"] is not None
    from server.models import AdminApiToken

    with client.app.state.tgld.sessions() as db:
        assert token not in str([(t.token_sha256, t.prefix) for t in db.query(AdminApiToken).all()])
    assert client.delete(f"/api/admin/tokens/{token_id}", headers=browser).status_code == 204
    assert client.get("/api/admin/sessions", headers=bearer).status_code == 401
    assert client.get("/api/admin/sessions", headers={"Authorization": "Bearer tgld_nope"}).status_code == 401
    assert client.delete(f"/api/admin/tokens/{token_id}", headers=browser).status_code == 404


def test_a_login_from_another_site_is_refused(client: TestClient) -> None:
    r = _login(client, Origin="http://evil.example")
    assert r.status_code == 403
    assert _login(client, Origin="http://testserver").status_code == 200


def test_pages_send_a_csp_and_x_frame_options(client: TestClient) -> None:
    for path in ("/login", "/admin", "/healthz", "/p/unknown-token", "/static/admin.js"):
        r = client.get(path, follow_redirects=False)
        csp = r.headers["content-security-policy"]
        assert "frame-ancestors 'self'" in csp and "script-src 'self';" in csp, path
        assert r.headers["x-frame-options"] == "SAMEORIGIN" and r.headers["x-content-type-options"] == "nosniff"
    viser = client.get("/viser-client/")
    if viser.status_code == 200:  # the installed viser has its client build
        assert "frame-ancestors 'self'" in viser.headers["content-security-policy"]
        assert "'unsafe-inline'" in viser.headers["content-security-policy"]


def test_tgld_api_token_makes_lists_and_revokes_a_token_the_api_accepts(settings, capsys) -> None:
    from server.cli import main

    url = settings.database_url
    assert main(["api-token", "--database-url", url, "create", "--name", "nightly", "--expires-days", "7"]) == 0
    token = capsys.readouterr().out.strip()
    assert token.startswith("tgld_")
    assert main(["api-token", "--database-url", url, "create", "--name", "bad name"]) == 2
    capsys.readouterr()
    with TestClient(create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)) as c:
        assert c.get("/api/admin/sessions", headers={"Authorization": f"Bearer {token}"}).status_code == 200
        assert main(["api-token", "--database-url", url, "list"]) == 0
        listed = capsys.readouterr().out
        assert "nightly" in listed and token not in listed and "live" in listed
        token_id = listed.split("\t", 1)[0]
        assert main(["api-token", "--database-url", url, "revoke", token_id]) == 0
        assert c.get("/api/admin/sessions", headers={"Authorization": f"Bearer {token}"}).status_code == 401
    assert main(["api-token", "--database-url", url, "revoke", token_id]) == 2


def test_a_non_ascii_csrf_header_is_refused_not_an_error(client: TestClient) -> None:
    secret, _csrf = _session(client)
    r = client.post(
        "/api/admin/sessions",
        json={"participant_code": "P1"},
        headers={"Cookie": f"tgld_admin={secret}", "X-CSRF-Token": b"caf\xc3\xa9"},
    )
    assert r.status_code == 403


def test_expired_session_rows_are_deleted_a_week_later(client: TestClient) -> None:
    from server.models import AdminSessionRow

    now = [dt.datetime(2026, 12, 1, 9, 0, tzinfo=dt.UTC)]
    client.app.state.tgld.auth = AdminAuth(now=lambda: now[0])
    _session(client)
    now[0] += dt.timedelta(days=8)
    _session(client)
    with client.app.state.tgld.sessions() as db:
        assert db.query(AdminSessionRow).count() == 1
