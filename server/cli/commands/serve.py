"""``tgld serve``: migrate the database, show the admin login and a demo link, run the server."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy.engine import Engine

from server.settings import Settings

NAME = "serve"
HELP = "Start the experiment server (FastAPI + session loops + viser views) on the configured database."

logger = logging.getLogger(__name__)

DEMO_STUDY = "demo"
DEMO_PARTICIPANT = "demo"


def register(parser: argparse.ArgumentParser) -> None:
    """Options of ``tgld serve``; everything else comes from ``TGLD_*`` variables."""
    parser.add_argument("--host", help="bind address (TGLD_HOST, default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="HTTP port (TGLD_PORT, default 8000)")
    parser.add_argument("--database-url", help="SQLAlchemy URL (TGLD_DATABASE_URL, default sqlite data/tgld.db)")
    parser.add_argument("--scenario", help="scenario TOML (TGLD_SCENARIO_PATH, default the shipped one)")
    parser.add_argument(
        "--protocol", help="study protocol YAML (TGLD_PROTOCOL_PATH, default data/protocols/default.yaml)"
    )
    parser.add_argument("--no-view", action="store_true", help="run sessions headless, without viser views")
    parser.add_argument(
        "--reset-admin-password",
        action="store_true",
        help="generate and show a new admin password (ignored when TGLD_ADMIN_PASSWORD is set)",
    )


def settings_from_args(args: argparse.Namespace) -> Settings:
    """``Settings()`` with the command-line overrides applied."""
    overrides = {}
    for key, value in (
        ("host", getattr(args, "host", None)),
        ("port", getattr(args, "port", None)),
        ("database_url", getattr(args, "database_url", None)),
        ("scenario_path", getattr(args, "scenario", None)),
        ("protocol_path", getattr(args, "protocol", None)),
    ):
        if value is not None:
            overrides[key] = value
    if getattr(args, "no_view", False):
        overrides["enable_view"] = False
    return Settings(**overrides)


@contextmanager
def migrated_engine(args: argparse.Namespace) -> Iterator[tuple[Settings, Engine]]:
    """The settings from ``args`` and an engine on their database, migrated to head; disposed after."""
    from server.db import make_engine, upgrade_head

    settings = settings_from_args(args)
    engine = make_engine(settings.database_url)
    try:
        upgrade_head(engine)
        yield settings, engine
    finally:
        engine.dispose()


def prepare(settings: Settings, *, reset_admin_password: bool = False) -> tuple[str | None, str]:
    """Migrate, make sure an admin can log in and a demo session exists.

    Returns (the admin password if it was generated now, the demo session's link path).
    """
    from sqlalchemy import delete, select

    from server import crud, study
    from server.db import make_engine, make_sessionmaker, session_scope, upgrade_head
    from server.models import AdminCredential, Participant, SessionRow, Study
    from server.startup import load_settings_scenario

    load_settings_scenario(settings)  # fail before binding a port when the scenario is broken
    study.load_study_protocol(settings.protocol_path)  # or the protocol
    engine = make_engine(settings.database_url)
    try:
        upgrade_head(engine)
        with session_scope(make_sessionmaker(engine)) as db:
            pw = settings.admin_password.get_secret_value() if settings.admin_password is not None else None
            if reset_admin_password and pw is None:
                db.execute(delete(AdminCredential).where(AdminCredential.username == settings.admin_user))
            generated = crud.ensure_admin(db=db, username=settings.admin_user, password=pw)
            demo = db.scalar(
                select(SessionRow)
                .join(Participant, Participant.id == SessionRow.participant_id)
                .join(Study, Study.id == SessionRow.study_id)
                # Any open demo session: a code has one session per study, so a fresh demo is demo-2, demo-3, ...
                .where(Study.name == DEMO_STUDY, SessionRow.phase.not_in(("done", "closed")))
                .order_by(SessionRow.id.desc())
            )
            if demo is None:
                demo = study.create_session(
                    db=db,
                    participant_code=DEMO_PARTICIPANT,
                    study_name=DEMO_STUDY,
                    protocol=study.load_study_protocol(settings.protocol_path).protocol,
                    default_gamma=settings.default_gamma,
                )
            link = f"/p/{demo.token}"
    finally:
        engine.dispose()
    return generated, link


def masked_url(url: str) -> str:
    """``url`` with its password shown as ``***``: what ``tgld serve`` prints (its output lands in logs)."""
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def run(args: argparse.Namespace) -> int:
    """Prepare the database, print the login and the demo link, serve until Ctrl-C."""
    import uvicorn

    from server.app import create_app

    settings = settings_from_args(args)
    generated, demo_link = prepare(settings, reset_admin_password=args.reset_admin_password)
    base = settings.base_url
    print(f"TGLD Lab on {base}")
    print(f"  admin page:   {base}/admin   (API docs: {base}/docs)")
    if generated is not None:
        print(f"  admin login:  {settings.admin_user} / {generated}")
        print("                (shown once; keep it, or run `tgld serve --reset-admin-password`)")
    elif settings.admin_password is not None:
        print(f"  admin login:  {settings.admin_user} / the password in TGLD_ADMIN_PASSWORD")
    else:
        print(
            f"  admin login:  {settings.admin_user} / the password shown on first start "
            "(`tgld serve --reset-admin-password` makes a new one)"
        )
    print(f"  demo participant link: {base}{demo_link}")
    print(f"  database: {masked_url(settings.database_url)}")
    print(f"  protocol: {settings.protocol_path or 'data/protocols/default.yaml'}")
    print("  stop with Ctrl-C (every buffered row is written before exit)", flush=True)
    # A waking session loop waits for the GIL at most this long (default 5 ms is a whole lateness budget).
    sys.setswitchinterval(settings.gil_switch_interval_s)
    from server.api.participant_ws import WS_MAX_FRAME_BYTES

    app = create_app(settings)
    # No per-message deflate: the messages are a few hundred bytes, and compressing them only costs CPU.
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_config=None,
        ws="websockets-sansio",
        ws_per_message_deflate=False,
        ws_max_size=WS_MAX_FRAME_BYTES,  # a longer frame is refused as its header arrives, never read
    )
    return 0
