"""Deployment: docker-compose.yml read as Compose reads it, and what ``tgld serve`` prints.

Compose is not installed here, so the file is parsed with PyYAML and interpolated by ``interpolate``
below, which implements the Compose specification's rules (``$$``, ``$VAR``, ``${VAR}``, the
``:-``/``-`` defaults, ``:?``/``?`` required values, ``:+``/``+`` alternatives, nesting). Compose
interpolates every value of the file before it looks at profiles, which is why a required variable
in a profile-gated service stops the default ``docker compose up`` too.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from server.cli.commands.serve import masked_url

COMPOSE_FILE = Path(__file__).resolve().parents[2] / "docker-compose.yml"
NAME = re.compile(r"[_a-zA-Z][_a-zA-Z0-9]*")


class MissingVariable(Exception):
    """A ``${VAR:?err}`` / ``${VAR?err}`` whose variable is missing: Compose stops with the message."""


def _closing(text: str, start: int) -> int:
    """Index of the ``}`` closing the ``${`` at ``start``, nested ones included."""
    depth, i = 0, start
    while i < len(text):
        if text.startswith("$$", i):
            i += 2
            continue
        if text.startswith("${", i):
            depth += 1
            i += 2
            continue
        if text[i] == "}":
            depth -= 1
            if depth == 0:
                return i
        i += 1
    raise ValueError(f"unclosed ${{ in {text!r}")


def interpolate(text: str, env: dict[str, str]) -> str:
    """``text`` interpolated as Compose does, against ``env``."""
    out, i = [], 0
    while i < len(text):
        if text.startswith("$$", i):
            out.append("$")
            i += 2
        elif text.startswith("${", i):
            end = _closing(text, i)
            out.append(_braced(text[i + 2 : end], env))
            i = end + 1
        elif text[i] == "$" and (m := NAME.match(text, i + 1)):
            out.append(env.get(m.group(), ""))
            i = m.end()
        else:
            out.append(text[i])
            i += 1
    return "".join(out)


def _braced(expr: str, env: dict[str, str]) -> str:
    m = NAME.match(expr)
    assert m, f"not a variable: ${{{expr}}}"
    name, rest = m.group(), expr[m.end() :]
    value, is_set = env.get(name, ""), name in env
    if rest == "":
        return value
    for op in (":-", ":?", ":+", "-", "?", "+"):
        if rest.startswith(op):
            arg = rest[len(op) :]
            present = bool(value) if op.startswith(":") else is_set
            if op.endswith("-"):
                return value if present else interpolate(arg, env)
            if op.endswith("?"):
                if not present:
                    raise MissingVariable(f"{name}: {interpolate(arg, env)}")
                return value
            return interpolate(arg, env) if present else ""
    raise AssertionError(f"an operator Compose does not support: ${{{expr}}}")


def load_compose(env: dict[str, str]) -> dict:
    """docker-compose.yml with every value interpolated (keys are not, as in Compose)."""

    def walk(node):
        if isinstance(node, dict):
            return {k: walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return interpolate(node, env) if isinstance(node, str) else node

    return walk(yaml.safe_load(COMPOSE_FILE.read_text()))


def test_the_interpolator_follows_the_compose_rules() -> None:
    env = {"A": "a", "E": ""}
    assert interpolate("$$A ${A} $A ${E:-d} ${E-d} ${U-d} ${A:+r} ${E:+r} ${E+r}", env) == "$A a a d  d r  r"
    assert interpolate("${U:-${A:-x}}/${U:-${V:-x}}", env) == "a/x"
    with pytest.raises(MissingVariable, match="U: set U"):
        interpolate("${U:?set U}", env)
    assert interpolate("${E?fine when set, even empty}", env) == ""


def test_the_default_up_needs_no_variable_and_uses_sqlite() -> None:
    compose = load_compose({})  # no .env at all: must not raise, as ${POSTGRES_PASSWORD:?...} did
    app, db = compose["services"]["app"], compose["services"]["db"]
    assert "profiles" not in app and db["profiles"] == ["postgres"]
    assert app["environment"]["TGLD_DATABASE_URL"] == "sqlite:////app/data/db/tgld.db"
    assert app["depends_on"]["db"] == {"condition": "service_healthy", "required": False}
    assert all(p.startswith("127.0.0.1:") for p in app["ports"]), "published on the host's loopback only"


def test_no_value_requires_a_variable() -> None:
    raw = yaml.safe_load(COMPOSE_FILE.read_text())
    found: list[str] = []

    def walk(node) -> None:
        if isinstance(node, dict):
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)
        elif isinstance(node, str):
            found.extend(re.findall(r"(?<!\$)\$\{[_a-zA-Z][_a-zA-Z0-9]*:?\?[^}]*\}", node.replace("$$", "")))

    walk(raw)
    assert found == [], "a required variable stops every `docker compose up`, profile or not"


def _db_entrypoint(tmp_path: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """Run the db service's entrypoint as its container would, with a stand-in for the postgres image's."""
    db = load_compose(env)["services"]["db"]
    assert db["entrypoint"][:2] == ["sh", "-c"]
    fake = tmp_path / "bin"
    fake.mkdir(exist_ok=True)
    (fake / "docker-entrypoint.sh").write_text('#!/bin/sh\necho "postgres starts: $*"\n')
    (fake / "docker-entrypoint.sh").chmod(0o755)
    container_env = {"PATH": f"{fake}:/usr/bin:/bin", **db["environment"]}
    return subprocess.run(db["entrypoint"], env=container_env, capture_output=True, text=True, timeout=30, check=False)


PG_URL = "postgresql+psycopg://tgld:s3cret@db:5432/tgld"


@pytest.mark.parametrize(
    ("env", "says"),
    [
        ({}, "TGLD_DATABASE_URL"),
        ({"POSTGRES_PASSWORD": "s3cret"}, "TGLD_DATABASE_URL"),
        ({"POSTGRES_PASSWORD": "s3cret", "TGLD_DATABASE_URL": "sqlite:////app/data/db/tgld.db"}, "SQLite"),
        ({"POSTGRES_PASSWORD": "s3cret", "TGLD_DATABASE_URL": "postgresql+psycopg://u:p@elsewhere/x"}, "SQLite"),
        ({"TGLD_DATABASE_URL": PG_URL}, "POSTGRES_PASSWORD"),
    ],
)
def test_the_postgres_profile_refuses_to_start_beside_an_app_that_would_not_use_it(
    tmp_path: Path, env: dict[str, str], says: str
) -> None:
    r = _db_entrypoint(tmp_path, env)
    assert r.returncode == 1 and says in r.stderr, r
    assert "postgres starts" not in r.stdout
    assert "s3cret" not in r.stderr, "the refusal does not print the password"


def test_the_postgres_profile_with_both_variables_starts_and_the_app_uses_it(tmp_path: Path) -> None:
    env = {"POSTGRES_PASSWORD": "s3cret", "TGLD_DATABASE_URL": PG_URL}
    r = _db_entrypoint(tmp_path, env)
    assert r.returncode == 0 and r.stdout.strip() == "postgres starts: postgres", r
    compose = load_compose(env)
    assert compose["services"]["app"]["environment"]["TGLD_DATABASE_URL"] == PG_URL
    assert compose["services"]["db"]["environment"]["POSTGRES_PASSWORD"] == "s3cret"


def test_masked_url_hides_only_the_password() -> None:
    assert masked_url("postgresql+psycopg://tgld:s3cret@db:5432/tgld") == "postgresql+psycopg://tgld:***@db:5432/tgld"
    assert masked_url("sqlite:////app/data/db/tgld.db") == "sqlite:////app/data/db/tgld.db"


@pytest.mark.slow
def test_serve_does_not_print_the_database_password(pg_url: str, tmp_path: Path) -> None:
    """The real ``tgld serve`` on PostgreSQL (a URL with a password), stopped by SIGINT once it is up."""
    from sqlalchemy.engine import make_url

    password = make_url(pg_url).password
    assert password
    with socket_port() as port:
        pass
    env = {**os.environ, "TGLD_ADMIN_PASSWORD": "deploy-test-pw", "TGLD_WORKER_SPARES": "0"}
    cmd = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main(sys.argv[1:]))"]
    args = ["serve", "--no-view", "--host", "127.0.0.1", "--port", str(port), "--database-url", pg_url]
    proc = subprocess.Popen(
        cmd + args, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 90.0
        assert proc.stdout is not None
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "stop with Ctrl-C" in line:
                break
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            rest, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            rest, _ = proc.communicate()
    out = "".join(lines) + (rest or "")
    assert "  database: postgresql+psycopg://" in out and ":***@" in out, out
    assert password not in out


class socket_port:
    """A free port on 127.0.0.1 (released on exit, for the child to bind)."""

    def __enter__(self) -> int:
        import socket

        self._s = socket.socket()
        self._s.bind(("127.0.0.1", 0))
        return int(self._s.getsockname()[1])

    def __exit__(self, *exc: object) -> None:
        self._s.close()
