"""``tgld api-token``: make, list and revoke the admin's bearer API tokens from the shell (``server.auth``).

For a machine with no browser: whoever can run this on the server can read the database anyway, so a
token made here needs no login. The token is printed once; only its SHA-256 is stored.
"""

from __future__ import annotations

import argparse

from server.cli.commands.serve import migrated_engine

NAME = "api-token"
HELP = "Make, list or revoke the bearer tokens scripts use for the admin API."


def register(parser: argparse.ArgumentParser) -> None:
    """``tgld api-token create --name NAME [--expires-days N | --no-expiry]``, ``list``, ``revoke ID``."""
    parser.add_argument("--database-url", help="SQLAlchemy URL (TGLD_DATABASE_URL, default sqlite data/tgld.db)")
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    c = sub.add_parser("create", help="make a token and print it (shown once)")
    c.add_argument("--name", required=True, help="what the token is for (letters, digits, . _ -)")
    c.add_argument("--expires-days", type=int, default=90, help="days until it expires (1 to 365; default 90)")
    c.add_argument("--no-expiry", action="store_true", help="valid until revoked")
    sub.add_parser("list", help="every token: id, name, prefix, creator, expiry, revoked, last use")
    r = sub.add_parser("revoke", help="revoke a token at once")
    r.add_argument("token_id", type=int)


def run(args: argparse.Namespace) -> int:
    """Run the action against the configured database (migrated first)."""
    from server.auth import AdminAuth
    from server.crud import check_name
    from server.db import make_sessionmaker, session_scope
    from server.errors import SettingsError

    auth = AdminAuth()
    with migrated_engine(args) as (settings, engine), session_scope(make_sessionmaker(engine)) as db:
        if args.action == "create":
            try:
                name = check_name("token name", args.name)
                made = auth.create_token(
                    db,
                    name=name,
                    created_by=f"cli:{settings.admin_user}",
                    expires_days=None if args.no_expiry else args.expires_days,
                )
            except ValueError as err:
                raise SettingsError(str(err)) from None
            print(made.token)
        elif args.action == "list":
            for t in auth.list_tokens(db):
                print(
                    f"{t.id}\t{t.name}\t{t.prefix}…\t{t.created_by}\t{t.expires_at or 'no expiry'}\t"
                    f"{'revoked ' + str(t.revoked_at) if t.revoked_at else 'live'}\t{t.last_used_at or 'never used'}"
                )
        elif not auth.revoke_token(db, args.token_id):
            raise SettingsError(f"no live API token {args.token_id}")
    return 0
