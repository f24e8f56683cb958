"""The ``tgld`` console script.

Each subcommand lives in its own module under ``server.cli.commands`` and
exposes ``NAME``, ``HELP`` and ``register(parser)`` plus ``run(args) -> int``.
Modules are discovered, so adding a subcommand touches no shared file.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import os
import pkgutil
import sys

# One intra-op thread for torch (read when torch is first imported, so set here, at the entry
# point). The LSTM is tiny: a second thread only spins, and on a shared 2-core machine it
# made one forward pass 70x slower. Parallelism comes from processes (simulate --jobs) and
# from sessions, not from inside one forward pass.
os.environ.setdefault("OMP_NUM_THREADS", "1")

from server.cli import commands as _commands_pkg
from server.logs import configure_logging, log_config_from_env
from tgld.errors import TgldError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every discovered subcommand."""
    parser = argparse.ArgumentParser(prog="tgld", description="TGLD Lab: the human-in-the-loop merge experiment.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level (else TGLD_LOG_LEVEL)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    names = sorted(m.name for m in pkgutil.iter_modules(_commands_pkg.__path__) if not m.name.startswith("_"))
    for name in names:
        mod = importlib.import_module(f"server.cli.commands.{name}")
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.register(p)
        p.set_defaults(_run=mod.run)
    _options_in_any_position(parser)
    return parser


def _options_in_any_position(parser: argparse.ArgumentParser, inherited: tuple[argparse.Action, ...] = ()) -> None:
    """Let every option of a command also follow its subcommands (``tgld session create --database-url X``
    as well as ``tgld session --database-url X create``; ``tgld -v`` anywhere).

    Each sub-parser gets a copy of its parents' options whose default is ``SUPPRESS``: when the option is
    not given after the subcommand, the value parsed before it (or the parent's default) stays.
    """
    own = tuple(
        a
        for a in parser._actions
        if a.option_strings and not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))
    )
    for sub in (a for a in parser._actions if isinstance(a, argparse._SubParsersAction)):
        for child in dict.fromkeys(sub.choices.values()):  # aliases map to the same parser
            passed = []
            for action in (*inherited, *own):
                if any(o in child._option_string_actions for o in action.option_strings):
                    continue  # the child has an option of its own by that name
                clone = copy.copy(action)
                clone.default = argparse.SUPPRESS
                clone.required = False
                child._add_action(clone)
                passed.append(action)
            _options_in_any_position(child, tuple(passed))


def main(argv: list[str] | None = None) -> int:
    """Entry point: parse, configure logging once, run the subcommand."""
    args = build_parser().parse_args(argv)
    configure_logging(log_config_from_env(verbose=args.verbose))
    try:
        return int(args._run(args) or 0)
    except TgldError as err:
        print(f"tgld {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
