"""``tgld session``: create and list participant sessions without the admin page."""

from __future__ import annotations

import argparse

from server.cli.commands.serve import migrated_engine

NAME = "session"
HELP = "Create a participant session and print its link, or list the sessions."


def register(parser: argparse.ArgumentParser) -> None:
    """``tgld session create --participant CODE [--study NAME]`` and ``tgld session list``."""
    parser.add_argument("--database-url", help="SQLAlchemy URL (TGLD_DATABASE_URL, default sqlite data/tgld.db)")
    parser.add_argument(
        "--protocol", help="study protocol YAML (TGLD_PROTOCOL_PATH, default data/protocols/default.yaml)"
    )
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    c = sub.add_parser("create", help="create a session and print its participant link")
    c.add_argument("--participant", required=True, help="participant code (letters, digits, . _ -)")
    c.add_argument("--study", default="default", help="study name (created when new; default: default)")
    sub.add_parser("list", help="list every session with its link and phase")


def run(args: argparse.Namespace) -> int:
    """Run the action against the configured database (migrated first)."""
    from pydantic import ValidationError

    from server import crud, study
    from server.db import make_sessionmaker, session_scope
    from server.errors import SettingsError
    from server.schemas import SessionCreate

    with migrated_engine(args) as (settings, engine), session_scope(make_sessionmaker(engine)) as db:
        if args.action == "create":
            try:
                body = SessionCreate(participant_code=args.participant, study=args.study)
            except ValidationError as err:
                raise SettingsError(f"invalid participant code or study: {err.errors()[0]['msg']}") from None
            row = study.create_session(
                db=db,
                participant_code=body.participant_code,
                study_name=body.study,
                protocol=study.load_study_protocol(settings.protocol_path).protocol,
                default_gamma=settings.default_gamma,
            )
            print(f"{settings.base_url}/p/{row.token}")
        else:
            for row, code, study_name in crud.list_sessions(db=db):
                print(
                    f"{row.id}\t{study_name}\t{code}\t{row.phase}\t{row.current_step}\t"
                    f"{settings.base_url}/p/{row.token}"
                )
    return 0
