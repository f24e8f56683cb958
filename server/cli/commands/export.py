"""``tgld export``: the study dataset as tidy CSV and Parquet with its data dictionary, or one zip.

``--recompute-metrics`` first (re)computes the ``tgld.metrics`` of every
ended trial from its stored samples and events (trials stored before the
metrics were computed at trial end have none; a recompute also picks up a
change of the metric code).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from server.cli.commands.serve import migrated_engine

NAME = "export"
HELP = "Write the study data as tidy CSV and Parquet files with dictionary.csv (or one zip)."


def register(parser: argparse.ArgumentParser) -> None:
    """``tgld export --out DIR [--study NAME] [--zip] [--include-demo] [--no-parquet] [--recompute-metrics]``."""
    parser.add_argument(
        "--out",
        required=True,
        type=Path,
        help="output folder (created when missing); with --zip, the zip file (or a folder for it)",
    )
    parser.add_argument("--study", help="only this study (default: every study)")
    parser.add_argument(
        "--zip", action="store_true", help="write one zip with every table, the dictionary and a README"
    )
    parser.add_argument("--include-demo", action="store_true", help="keep demo studies (left out by default)")
    parser.add_argument("--no-parquet", action="store_true", help="CSV only")
    parser.add_argument(
        "--recompute-metrics",
        action="store_true",
        help="(re)compute the metrics of every ended trial from its stored samples first",
    )
    parser.add_argument(
        "--scenario",
        type=Path,
        default=None,
        help="scenario TOML the trials ran (vehicle lengths, road) for --recompute-metrics "
        "(default: the server's, TGLD_SCENARIO_PATH or the shipped one)",
    )
    parser.add_argument("--database-url", help="SQLAlchemy URL (TGLD_DATABASE_URL, default sqlite data/tgld.db)")


def run(args: argparse.Namespace) -> int:
    """Export; print one line per file."""
    from sqlalchemy import select

    from server import export, trial_metrics
    from server.models import Study
    from tgld.scenario import load_scenario

    f = export.ExportFilter(study=args.study, include_demo=args.include_demo)
    with migrated_engine(args) as (settings, engine):
        if args.study is not None:
            with engine.connect() as conn:
                if conn.scalar(select(Study.id).where(Study.name == args.study)) is None:
                    print(f"tgld export: error: no study {args.study!r}", file=sys.stderr)
                    return 2
        if args.recompute_metrics:
            report = trial_metrics.recompute(
                engine, load_scenario(args.scenario or settings.scenario_path), study=args.study
            )
            print(f"metrics recomputed for {report.computed} trials")
            for tid, reason in report.failed:
                print(f"  trial {tid}: no metrics ({reason})")
        # The CLI reads the database only: rows a running server still holds are not visible from here
        # (its /healthz and the admin export say so); rows the writer quarantined are, and are noted.
        note = export.quarantine_warning(engine)
        stale = trial_metrics.stale_window_count(engine)
        if stale:
            print(
                f"note: {stale} trials' metrics predate the lane-change safety window: their min_thw_s and "
                "min_distance_m are empty (the old values are in min_thw_from_blinker_s and "
                "min_distance_from_blinker_m); --recompute-metrics computes them from the stored ticks"
            )
        if args.zip:
            path = args.out / f"{args.study or 'tgld'}-export.zip" if args.out.is_dir() else args.out
            size = export.write_zip(engine, path, f, parquet=not args.no_parquet)
            print(f"{path}\t{size} bytes")
        else:
            counts = export.write_all(engine, args.out, f, parquet=not args.no_parquet)
            for name, n in counts.items():
                print(f"{args.out / (name + '.csv')}\t{n} rows")
    if note is not None:
        print(f"note: {note}")
    return 0
