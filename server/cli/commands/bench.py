"""``tgld bench [NAME]``: benchmarks that print figures and ratios measured side by side in one run.

With no NAME, every benchmark runs and ONE markdown report is written (``server/benches/report.py``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil

from server import benches as _benches_pkg
from server.benches import report

NAME = "bench"
HELP = "Run a benchmark (sim, controller, trust, sensitivity, server, view, export), or with no name the report (sim, controller, trust, server, export)."

RUNNER_MODULES = {"report"}
"""Modules of ``server.benches`` that are not benchmarks of their own."""


def _modules():
    for m in sorted(pkgutil.iter_modules(_benches_pkg.__path__), key=lambda m: m.name):
        if not m.name.startswith("_") and m.name not in RUNNER_MODULES:
            yield m.name, importlib.import_module(f"server.benches.{m.name}")


def register(parser: argparse.ArgumentParser) -> None:
    """The report's options, and one sub-subcommand per benchmark module."""
    report.register(parser)
    sub = parser.add_subparsers(dest="bench", metavar="NAME")
    sub.required = False
    for name, mod in _modules():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.register(p)
        p.set_defaults(_bench_run=mod.run)


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmark, or (no name) the whole report."""
    # The benches' HTTP clients log every request at INFO: not what a benchmark's output is for.
    for name in report.QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    if args.bench is None:
        return report.run(args)
    return int(args._bench_run(args) or 0)
