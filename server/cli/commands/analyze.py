"""``tgld analyze DIR``: the paper's analysis of a study written by ``tgld simulate``.

Reads ``DIR/trials.csv`` and writes into ``DIR/analysis/``:
- ``groups.csv``: per controller, group (D-H, D-L, A-H, A-L, all) and metric: n, median, quartiles, IQR;
- ``outcomes.csv``: per controller: trials, merges, collisions, timeouts;
- ``wilcoxon.csv``: TGLD vs baseline, paired on (participant, trial), two-sided Wilcoxon signed-rank;
- ``summary.json``: all of the above;
- ``fig4_safety.png``, ``fig5_efficiency.png``, ``fig6_comfort.png``, ``fig7_ablation.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

from tgld.analysis import analyse, parse_trials
from tgld.errors import TgldError

NAME = "analyze"
HELP = "Analyse DIR/trials.csv (from `tgld simulate`) as the paper does: group medians/IQR, Wilcoxon, figures."


def register(parser: argparse.ArgumentParser) -> None:
    """``tgld analyze DIR [--no-figures]``."""
    parser.add_argument("dir", type=Path, metavar="DIR", help="output folder of `tgld simulate` (holds trials.csv)")
    parser.add_argument("--no-figures", action="store_true", help="write the tables and JSON only")


def _json_safe(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


def _write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        if not rows:
            return
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        for r in rows:
            w.writerow({k: repr(v) if isinstance(v, float) else v for k, v in r.items()})


def run(args: argparse.Namespace) -> int:
    """Read, analyse, write; print the ablation table."""
    src = args.dir / "trials.csv"
    try:
        with open(src, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as err:
        raise TgldError(f"cannot read {src}: {err.strerror}") from None
    if not rows:
        raise TgldError(f"{src} holds no trials")
    try:
        trials = parse_trials(rows)
    except (KeyError, ValueError) as err:
        raise TgldError(f"{src}: unexpected content: {err}") from None
    result = analyse(trials)
    out = args.dir / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    _write_csv(out / "groups.csv", result["groups"])
    _write_csv(out / "outcomes.csv", result["outcomes"])
    _write_csv(out / "wilcoxon.csv", result.get("wilcoxon_tgld_vs_baseline", []))
    (out / "summary.json").write_text(
        json.dumps(_json_safe(result), indent=2, sort_keys=True, allow_nan=False) + "\n", encoding="utf-8"
    )
    if not args.no_figures:
        from tgld.figures import all_figures

        all_figures(trials, out)
    for o in result["outcomes"]:
        print(
            f"{o['controller']:>14s}: {o['trials']} trials, {o['merged']} merged, "
            f"{o['collisions']} collisions, {o['timeouts']} timeouts"
        )
    for w in result.get("wilcoxon_tgld_vs_baseline", []):
        print(
            f"{w['metric']:>18s}: n={w['n_pairs']:4d} (dropped {w['n_dropped_nonfinite']})  "
            f"median tgld {w['median_a']:.3f}  baseline {w['median_b']:.3f}  "
            f"diff {w['median_diff']:+.3f}  p={w['p_value']:.3g}"
        )
    print(f"wrote {out}/groups.csv, outcomes.csv, wilcoxon.csv, summary.json" + ("" if args.no_figures else ", *.png"))
    return 0
