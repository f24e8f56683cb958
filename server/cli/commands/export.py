"""``tgld export``: every table of the study database as tidy CSV, plus the data dictionary."""

from __future__ import annotations

import argparse
from pathlib import Path

from server.cli.commands.serve import migrated_engine

NAME = "export"
HELP = "Write the study data as tidy long-format CSV files (SI units in column names) and dictionary.csv."


def register(parser: argparse.ArgumentParser) -> None:
    """``tgld export --out DIR``."""
    parser.add_argument("--out", required=True, type=Path, help="output folder (created when missing)")
    parser.add_argument("--database-url", help="SQLAlchemy URL (TGLD_DATABASE_URL, default sqlite data/tgld.db)")


def run(args: argparse.Namespace) -> int:
    """Export every table; print one line per file."""
    from server import export

    with migrated_engine(args) as (_, engine):
        counts = export.write_all(engine, args.out)
    for name, n in counts.items():
        print(f"{args.out / (name + '.csv')}\t{n} rows")
    return 0
