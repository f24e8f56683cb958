"""Logging: one ``logging.config.dictConfig`` per process, read from ``TGLD_LOG_LEVEL`` and ``TGLD_LOG_FORMAT``.

``configure_logging`` is called once, by the entry point (``tgld``, ``server.cli.main``) and by each
session worker process (``server.workers``, which gets the web process's ``LogConfig``).

- ``TGLD_LOG_LEVEL``: ``DEBUG``, ``INFO`` (default), ``WARNING`` or ``ERROR``; ``tgld -v`` is ``DEBUG``.
- ``TGLD_LOG_FORMAT``: ``text`` (default) or ``json``: one JSON object a line with ``ts``, ``level``,
  ``logger``, ``process``, ``message``, ``session_id`` and ``trial_id`` (null outside a session), and
  ``exc`` for an exception.

A session's records carry its ids as fields, not in the text: log through ``session_logger``.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import logging.config
import sys
from collections.abc import Callable, MutableMapping
from dataclasses import dataclass
from typing import Any, Literal

from pydantic_settings import BaseSettings, SettingsConfigDict

LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR"]
"""A level name ``TGLD_LOG_LEVEL`` may take."""
LogFormat = Literal["text", "json"]
"""``text`` lines for a terminal, ``json`` lines for a log collector."""

QUIET_LOGGERS = {"alembic": "WARNING", "httpx": "WARNING", "httpcore": "WARNING"}
"""Loggers held at WARNING unless the level is DEBUG: alembic (its plugin set-up and migration context
lines), and every HTTP request of a client (the bench's)."""
TEXT_FORMAT = "%(asctime)s %(levelname)s %(name)s%(process_tag)s%(ids)s: %(message)s"
"""A text line: time, level, logger, ``[worker]`` in a worker process, ``[session N trial T]``, message."""


class LogSettings(BaseSettings):
    """The ``TGLD_LOG_*`` variables (``.env`` too)."""

    model_config = SettingsConfigDict(env_prefix="TGLD_LOG_", env_file=".env", extra="ignore")

    level: LogLevel = "INFO"
    format: LogFormat = "text"


@dataclass(frozen=True, slots=True)
class LogConfig:
    """How a process logs."""

    level: LogLevel = "INFO"
    """Lowest level written."""
    format: LogFormat = "text"
    """Text or JSON lines."""
    process: str = "web"
    """``web`` (the entry point's process) or ``worker`` (a session worker)."""


_current = LogConfig()


def current_log_config() -> LogConfig:
    """The configuration this process was set up with (a worker process is started with it)."""
    return _current


def log_config_from_env(*, verbose: bool = False) -> LogConfig:
    """``TGLD_LOG_LEVEL`` and ``TGLD_LOG_FORMAT``; ``verbose`` (``-v``) makes the level DEBUG."""
    env = LogSettings()
    return LogConfig(level="DEBUG" if verbose else env.level, format=env.format)


class _ContextFields(logging.Filter):
    """Gives every record the fields the formats use: ``session_id``, ``trial_id``, ``ids``, ``process_tag``."""

    def __init__(self, process: str) -> None:
        super().__init__()
        self._tag = "" if process == "web" else f"[{process}]"
        self._process = process

    def filter(self, record: logging.LogRecord) -> bool:
        sid = getattr(record, "session_id", None)
        tid = getattr(record, "trial_id", None)
        record.session_id, record.trial_id = sid, tid
        record.ids = "" if sid is None else f" [session {sid}" + (f" trial {tid}]" if tid else "]")
        record.process_tag = self._tag
        record.process_name = self._process
        return True


class StderrHandler(logging.StreamHandler[Any]):
    """Writes to whatever ``sys.stderr`` is at the time of each record (a test's capture, a redirected stream)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, _value: Any) -> None:
        pass


class JsonLines(logging.Formatter):
    """One JSON object a line (``TGLD_LOG_FORMAT=json``)."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": dt.datetime.fromtimestamp(record.created, dt.UTC)
            .isoformat(timespec="milliseconds")
            .replace("+00:00", "Z"),
            "level": record.levelname,
            "logger": record.name,
            "process": getattr(record, "process_name", "web"),
            "message": record.getMessage(),
            "session_id": getattr(record, "session_id", None),
            "trial_id": getattr(record, "trial_id", None),
        }
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out)


def configure_logging(config: LogConfig) -> None:
    """Set up this process's logging (replacing any earlier set-up): one handler on stderr."""
    global _current
    _current = config
    # Named every time: dictConfig leaves the level of a logger it is not told about as it was.
    quiet = {name: {"level": "NOTSET" if config.level == "DEBUG" else lvl} for name, lvl in QUIET_LOGGERS.items()}
    # A worker's protocol notices repeat the web process's.
    quiet["questionnaires"] = {"level": "NOTSET" if config.process == "web" else "WARNING"}
    logging.config.dictConfig(
        {
            "version": 1,
            "disable_existing_loggers": False,
            "filters": {"context": {"()": _ContextFields, "process": config.process}},
            "formatters": {
                "text": {"format": TEXT_FORMAT},
                "json": {"()": JsonLines},
            },
            "handlers": {
                "stderr": {"()": StderrHandler, "formatter": config.format, "filters": ["context"]},
            },
            "root": {"level": config.level, "handlers": ["stderr"]},
            "loggers": quiet,
        }
    )


class SessionLogger(logging.LoggerAdapter[logging.Logger]):
    """A logger whose records carry a session's id and its current trial's id as fields."""

    def __init__(
        self, logger: logging.Logger, session_id: int, trial_id: Callable[[], str | None] | None = None
    ) -> None:
        super().__init__(logger, {})
        self.session_id = session_id
        self._trial_id = trial_id

    def process(self, msg: Any, kwargs: MutableMapping[str, Any]) -> tuple[Any, MutableMapping[str, Any]]:
        extra = dict(kwargs.get("extra") or {})
        extra.setdefault("session_id", self.session_id)
        extra.setdefault("trial_id", self._trial_id() if self._trial_id is not None else None)
        kwargs["extra"] = extra
        return msg, kwargs


def session_logger(
    logger: logging.Logger, session_id: int, trial_id: Callable[[], str | None] | None = None
) -> SessionLogger:
    """``logger`` for one session (and, through ``trial_id``, its current trial)."""
    return SessionLogger(logger, session_id, trial_id)
