"""``tgld bench NAME``: benchmarks that print figures and ratios measured side by side in one run."""

from __future__ import annotations

import argparse
import importlib
import pkgutil

from server import benches as _benches_pkg

NAME = "bench"
HELP = "Run a benchmark (sim, controller, trust, server) and print its figures."


def _modules():
    for m in sorted(pkgutil.iter_modules(_benches_pkg.__path__), key=lambda m: m.name):
        if not m.name.startswith("_"):
            yield m.name, importlib.import_module(f"server.benches.{m.name}")


def register(parser: argparse.ArgumentParser) -> None:
    """Add one sub-subcommand per benchmark module."""
    sub = parser.add_subparsers(dest="bench", metavar="NAME")
    sub.required = True
    for name, mod in _modules():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.register(p)
        p.set_defaults(_bench_run=mod.run)


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmark."""
    return int(args._bench_run(args) or 0)
