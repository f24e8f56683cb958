"""Server settings: one pydantic-settings class read from ``TGLD_*`` variables and ``.env``.

Nothing here runs at import time; ``Settings()`` is built by the entry point
(``tgld serve``) or by a test and handed to ``create_app(settings)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

REPO_ROOT = Path(__file__).resolve().parent.parent
"""The checkout (or install) root: ``server/`` sits directly below it."""

DEFAULT_DATABASE_PATH = REPO_ROOT / "data" / "tgld.db"
"""The embedded default database, resolved from the package location, not the cwd."""

PLACEHOLDER_SECRETS = frozenset(
    {
        "changeme",
        "change-me",
        "change_me",
        "password",
        "admin",
        "secret",
        "default",
        "test",
        "tgld",
        "123456",
        "12345678",
    }
)
"""Passwords refused outright: they appear in templates and word lists."""

MIN_ADMIN_PASSWORD_CHARS = 8
"""Shortest admin password accepted."""

GammaPolicy = Literal["practice", "scale"]
"""Where the drives after practice take gamma from (``Settings.gamma_source``)."""
TrustModelName = Literal["mc_lstm", "constant"]
"""The online trust estimators (``Settings.trust_model``)."""
SessionWorkers = Literal["process", "thread"]
"""Where the session loops run (``Settings.session_workers``)."""


class Settings(BaseSettings):
    """Every knob of the server. Rates left unset come from the scenario file."""

    model_config = SettingsConfigDict(
        env_prefix="TGLD_", env_file=(REPO_ROOT / ".env", ".env"), env_file_encoding="utf-8", extra="ignore"
    )

    database_url: str = Field(default=f"sqlite:///{DEFAULT_DATABASE_PATH}", description="SQLAlchemy URL")
    host: str = Field(default="127.0.0.1", description="address the HTTP server binds to")
    port: int = Field(default=8000, ge=1, le=65535, description="HTTP port")
    viser_port_base: int = Field(default=8100, ge=1024, le=65000, description="first port tried for viser views")
    sim_hz: float | None = Field(default=None, gt=0.0, le=1000.0, description="physics/log rate override [Hz]")
    decision_hz: float | None = Field(default=None, gt=0.0, le=1000.0, description="SV decision rate override [Hz]")
    trust_hz: float | None = Field(default=None, gt=0.0, le=1000.0, description="trust update rate override [Hz]")
    render_hz: float | None = Field(default=None, gt=0.0, le=240.0, description="view update rate; default sim rate")
    mirror_hz: float | None = Field(
        default=None, gt=0.0, le=240.0, description="mirrors' drawing rate [Hz]; default web_ui.view.MIRROR_HZ (10)"
    )
    allowed_origins: list[str] = Field(
        default_factory=list,
        description="origins besides this server's own whose pages may open the participant websocket "
        "(JSON list, e.g. '[\"https://lab.example.org\"]' behind a proxy)",
    )
    admin_user: str = Field(default="admin", min_length=1, description="user name of the admin login (/login)")
    admin_password: SecretStr | None = Field(default=None, description="admin password; generated when unset")
    scenario_path: Path | None = Field(default=None, description="scenario TOML; the shipped default when unset")
    deadman_timeout_s: float = Field(default=0.5, gt=0.0, le=5.0, description="release keys after this silence [s]")
    flush_interval_s: float = Field(default=0.5, gt=0.0, le=1.0, description="max age of unflushed rows [s]")
    protocol_path: Path | None = Field(
        default=None,
        description="study protocol YAML (pages, conditions, trials per condition); data/protocols/default.yaml when unset",
    )
    gamma_source: GammaPolicy = Field(
        default="practice",
        description="gamma for the drives after practice: practice (the style classifier's reading of the practice "
        "drive, the scale's gamma when it cannot read one) or scale (the aggressive-driving scale only)",
    )
    interrupt_after_s: float = Field(
        default=10.0,
        ge=0.0,
        le=3600.0,
        description="a drive paused by a disconnect longer than this is interrupted (repeated or continued as the "
        "protocol says) instead of resumed [s]",
    )
    trust_model: TrustModelName = Field(
        default="mc_lstm",
        description="online trust estimator: mc_lstm (shipped LSTM weights) or constant (p_j = 0.5)",
    )
    gil_switch_interval_s: float = Field(
        default=0.0005,
        gt=0.0,
        le=0.05,
        description="Python thread switch interval set by `tgld serve`; short so a waking loop gets the GIL soon",
    )
    session_workers: SessionWorkers = Field(
        default="process",
        description="where the session loops run: process (each active session in a worker process of its own, so "
        "no tick holds the GIL the websockets need; server.workers) or thread (threads of the web process; tests "
        "with fake clocks)",
    )
    worker_spares: int = Field(
        default=1,
        ge=0,
        le=16,
        description="worker processes kept started and warmed up for the next session (process workers only)",
    )
    session_idle_retire_s: float = Field(
        default=300.0,
        ge=1.0,
        le=86400.0,
        description="stop a session's loop (and its worker process) after this long without a page and without "
        "a drive; a finished study's at once [s]",
    )
    abandon_after_s: float = Field(
        default=300.0,
        ge=1.0,
        le=86400.0,
        description="a drive paused with no page for this long is abandoned: the reaper interrupts its trial, "
        "flushes its rows and releases its worker process (TGLD_ABANDON_AFTER_S) [s]",
    )
    max_catchup_ticks: int = Field(default=3, ge=0, le=30, description="late ticks run back to back before skipping")
    pull_over_decel_mps2: float = Field(default=3.0, gt=0.0, le=9.0, description="braking of the HV after a trial")
    enable_view: bool = Field(default=True, description="create a viser driving view per connected session")
    default_gamma: float = Field(default=0.5, ge=0.0, le=1.0, description="HV style factor until the protocol sets it")

    @field_validator("admin_password")
    @classmethod
    def _refuse_placeholder(cls, v: SecretStr | None) -> SecretStr | None:
        if v is None:
            return None
        raw = v.get_secret_value()
        if raw.strip().lower() in PLACEHOLDER_SECRETS:
            raise ValueError("TGLD_ADMIN_PASSWORD is a placeholder; set a real secret or unset it to generate one")
        if len(raw) < MIN_ADMIN_PASSWORD_CHARS:
            raise ValueError(f"TGLD_ADMIN_PASSWORD must have at least {MIN_ADMIN_PASSWORD_CHARS} characters")
        return v

    @property
    def base_url(self) -> str:
        """The URL participants and admins use to reach this server."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"
