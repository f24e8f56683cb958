"""The ``tgld`` console script.

Each subcommand lives in its own module under ``server.cli.commands`` and
exposes ``NAME``, ``HELP`` and ``register(parser)`` plus ``run(args) -> int``.
Modules are discovered, so adding a subcommand touches no shared file.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys

# One intra-op thread for torch (read when torch is first imported, so set here, at the entry
# point). The LSTM is tiny: a second thread only spins, and on a shared 2-core machine it
# made one forward pass 70x slower. Parallelism comes from processes (simulate --jobs) and
# from sessions, not from inside one forward pass.
os.environ.setdefault("OMP_NUM_THREADS", "1")

from server.cli import commands as _commands_pkg
from tgld.errors import TgldError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every discovered subcommand."""
    parser = argparse.ArgumentParser(prog="tgld", description="TGLD Lab: the human-in-the-loop merge experiment.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    names = sorted(m.name for m in pkgutil.iter_modules(_commands_pkg.__path__) if not m.name.startswith("_"))
    for name in names:
        mod = importlib.import_module(f"server.cli.commands.{name}")
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.register(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point: parse, configure logging once, run the subcommand."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args._run(args) or 0)
    except TgldError as err:
        print(f"tgld {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
