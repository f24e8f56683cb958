"""Errors of the server's own domain (sessions, tokens). Like ``tgld.errors`` they are
``ValueError`` subclasses (via ``TgldError``, so the CLI reports them), and only the
routes turn them into HTTP responses."""

from __future__ import annotations

from tgld.errors import TgldError


class UnknownSessionError(TgldError):
    """No session has this token (made up, mistyped, or of another database)."""


class SessionStateError(TgldError):
    """The request does not fit the session's current phase."""


class SessionClosedError(SessionStateError):
    """The session is over (its study is done): nothing may load it again."""


class SettingsError(TgldError):
    """The settings cannot be used (for example an unreadable scenario)."""


class RuntimeStoppedError(RuntimeError):
    """The session's runtime has been stopped (retired while idle, or its worker is gone); load it again."""
