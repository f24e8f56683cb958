"""``tgld analyze``: the paper's analysis of a study, from a simulate folder, an export folder or the database.

``tgld analyze DIR`` reads ``DIR/trials.csv`` (and ``DIR/decisions.csv``) of ``tgld simulate`` or
``tgld export`` (or the zip of ``tgld export --zip``) and writes into ``DIR/analysis/`` (``NAME-analysis/`` beside a
zip; or ``--out``);
``tgld analyze --database-url URL --study NAME --out OUT`` reads the same rows the export would.
Files written:
- ``outcomes.csv``: per controller: trials, participants, merges, collisions, timeouts;
- ``groups.csv``: per controller, group (D-H, D-L, A-H, A-L, N-* when present, all) and metric;
- ``wilcoxon.csv``: TGLD against every other controller, paired as ``pairing`` says;
- ``trust_vs_reported.csv``: Spearman rho of the final p_j against the trial's questionnaire score;
- ``trust_trajectories.csv``, ``pj_over_time.csv``: trust across trials, p_j across decisions;
- ``paper_fidelity.csv``: the paper's reported values beside our TGLD group medians [IQR] and whether they lie within tolerance (``tgld.fidelity``);
- ``summary.json``: all of the above but p_j over time;
- every figure of ``tgld.figures.FIGURES`` as PNG and SVG.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from server.analysis_source import (
    AnalysisRun,
    TrialSource,
    csv_text,
    json_safe,
    load_database,
    load_folder,
    run_analysis,
)
from tgld.analysis import AnalysisInputError, BootstrapParams

NAME = "analyze"
HELP = (
    "Analyse a study as the paper does (groups, Wilcoxon, Figs. 4-7, online vs reported trust): "
    "a simulate or export folder, or --database-url/--study."
)


def register(parser: argparse.ArgumentParser) -> None:
    """``tgld analyze [DIR | --database-url URL --study NAME] [--out OUT] [--no-figures] [--seed N]``."""
    parser.add_argument(
        "dir",
        type=Path,
        nargs="?",
        metavar="DIR",
        help="output folder of `tgld simulate` or `tgld export` (holds trials.csv), or an export zip",
    )
    parser.add_argument("--database-url", help="read the study database instead of a folder (with --study)")
    parser.add_argument("--study", help="study name (with --database-url)")
    parser.add_argument("--out", type=Path, help="output folder (default DIR/analysis; required with --database-url)")
    parser.add_argument("--no-figures", action="store_true", help="write the tables and JSON only")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap interval (default 0)")
    parser.add_argument(
        "--bootstrap",
        type=int,
        default=BootstrapParams().n_resamples,
        help=f"bootstrap resamples (default {BootstrapParams().n_resamples})",
    )


def source_of(args: argparse.Namespace) -> tuple[TrialSource, Path]:
    """The trials source and output folder the arguments name (``AnalysisInputError`` when they do not)."""
    if args.database_url is None and args.study is not None and args.dir is None:
        raise AnalysisInputError("--study needs --database-url")
    if args.database_url is not None:
        if args.dir is not None:
            raise AnalysisInputError("give either DIR or --database-url, not both")
        if not args.study:
            raise AnalysisInputError("--database-url needs --study NAME")
        if args.out is None:
            raise AnalysisInputError("--database-url needs --out OUT")
        from server.db import make_engine

        engine = make_engine(args.database_url)
        try:
            return load_database(engine, args.study), args.out
        finally:
            engine.dispose()
    if args.dir is None:
        raise AnalysisInputError("give DIR (a simulate or export folder) or --database-url URL --study NAME")
    default = args.dir.parent / f"{args.dir.stem}-analysis" if args.dir.is_file() else args.dir / "analysis"
    return load_folder(args.dir), args.out or default


def write_outputs(run_: AnalysisRun, out: Path, *, figures: bool) -> list[Path]:
    """Every table as CSV, ``summary.json`` and (with ``figures``) every figure, into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, rows in run_.analysis.tables().items():
        p = out / f"{name}.csv"
        p.write_text(csv_text(rows), encoding="utf-8")
        paths.append(p)
    summary = {"source": run_.source.label, **run_.analysis.summary()}
    p = out / "summary.json"
    p.write_text(json.dumps(json_safe(summary), indent=2, sort_keys=True, allow_nan=False) + "\n", encoding="utf-8")
    paths.append(p)
    if figures:
        from tgld.figures import write_figures

        paths += write_figures(run_.prepared.trials, run_.analysis, out)
    return paths


def _f(x: float, spec: str = ".3f") -> str:
    return format(x, spec) if math.isfinite(x) else "n/a"


def run(args: argparse.Namespace) -> int:
    """Read, analyse, write; print the outcomes, the paired tests and the trust check."""
    source, out = source_of(args)
    if args.bootstrap < 1:
        raise AnalysisInputError("--bootstrap must be >= 1")
    r = run_analysis(source, seed=args.seed, bootstrap=BootstrapParams(n_resamples=args.bootstrap))
    write_outputs(r, out, figures=not args.no_figures)
    a = r.analysis
    print(
        f"{source.label}: {a.n_trials} trials analysed ({a.n_left_out} left out: practice or unfinished); "
        f"groups {', '.join(a.groups)}"
    )
    for o in a.outcomes:
        print(
            f"{o['controller']:>14s}: {o['trials']} trials, {o['participants']} participants, {o['merged']} merged, "
            f"{o['collisions']} collisions, {o['timeouts']} timeouts"
        )
    print(f"Wilcoxon signed-rank, two-sided, {a.pairing.description}:")
    for w in a.wilcoxon:
        print(
            f"  {w['a']} vs {w['b']:<14s} {w['metric']:>18s}: n={w['n_pairs']:4d} "
            f"(dropped {w['n_dropped_nonfinite']}, unmatched {w['n_unmatched']})  "
            f"median {_f(w['median_a'])} vs {_f(w['median_b'])}  diff {_f(w['median_diff'], '+.3f')}  "
            f"p={_f(w['p_value'], '.3g')}{'  (' + w['note'] + ')' if w['note'] else ''}"
        )
    print("online trust (final p_j) against reported trust, Spearman rho [bootstrap CI]:")
    for t in a.trust + a.trust_latent:
        print(
            f"  {t['target']:>12s} {t['controller']:>14s}: n={t['n']:4d}  rho={_f(t['rho'], '+.3f')} "
            f"[{_f(t['ci_low'], '+.3f')}, {_f(t['ci_high'], '+.3f')}]  p={_f(t['p_value'], '.3g')}"
            f"{'  (' + t['note'] + ')' if t['note'] else ''}"
        )
    for n in a.notes:
        print(f"note: {n}")
    print(
        f"wrote {out}/: "
        + ", ".join(f"{k}.csv" for k in a.tables())
        + ", summary.json"
        + ("" if args.no_figures else ", figures (png, svg)")
    )
    return 0
