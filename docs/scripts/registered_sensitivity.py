"""The registered sensitivity study (docs/preregistration.md, registrations 2 and 3), from two `tgld simulate` folders.

Usage: python docs/scripts/registered_sensitivity.py LOW_DIR HIGH_DIR

LOW_DIR and HIGH_DIR are `tgld simulate --controllers tgld --trust constant --trust-value P`
folders of the same study (seed, participants, trials) with P = 0.1 and P = 0.9. Trials pair by
(participant, trial). Prints a Markdown table: gap taken differs (target >= 20 %), SV speed
(one-sided paired Wilcoxon, high > low, target p < 0.01), collisions (target 0), the share of
trials with the SV's max jerk below the 2.5 m/s^3 limiter (target >= 80 %) and the largest stop
jerk (target <= 5 m/s^3); and, reported but not tested (registration 3), the paired merge time.
Reads only; writes nothing.
"""

from __future__ import annotations

import csv
import sys
from collections import Counter
from pathlib import Path

import numpy as np
from scipy import stats

LIMITER_MPS3 = 2.5


def _rows(folder: Path) -> dict[tuple[str, str], dict[str, str]]:
    with open(folder / "trials.csv", newline="", encoding="utf-8") as f:
        return {(r["participant"], r["trial"]): r for r in csv.DictReader(f) if r["controller"] == "tgld"}


def _true(v: str) -> bool:
    return v in ("1", "True", "true")


def _merge_time_row(t_lo: np.ndarray, t_hi: np.ndarray) -> str:
    """Paired merge time (0.9 - 0.1), trials merged at both levels; reported, not tested (registration 3)."""
    both = np.isfinite(t_lo) & np.isfinite(t_hi)
    d = t_hi[both] - t_lo[both]
    p_two = float(stats.wilcoxon(t_hi[both], t_lo[both]).pvalue) if np.any(d != 0) else float("nan")
    return (
        f"| merge time, mean paired difference (0.9 - 0.1) | | {np.mean(d):+.2f} s over {int(both.sum())} pairs; "
        f"{int(np.sum(d < 0))} earlier / {int(np.sum(d > 0))} later; two-sided p = {p_two:.3g} | reported, not tested |"
    )


def report(low: Path, high: Path) -> str:
    lo, hi = _rows(low), _rows(high)
    if set(lo) != set(hi):
        raise SystemExit("the two folders are not the same study (their trials differ)")
    keys = sorted(lo)
    gap_lo = [lo[k]["gap_taken"] for k in keys]
    gap_hi = [hi[k]["gap_taken"] for k in keys]
    differs = float(np.mean([a != b for a, b in zip(gap_lo, gap_hi, strict=True)]))
    s_lo = np.array([float(lo[k]["avg_speed_sv_mps"]) for k in keys])
    s_hi = np.array([float(hi[k]["avg_speed_sv_mps"]) for k in keys])
    d = s_hi - s_lo
    p_one = float(stats.wilcoxon(s_hi, s_lo, alternative="greater").pvalue) if np.any(d != 0) else float("nan")
    p_two = float(stats.wilcoxon(s_hi, s_lo).pvalue) if np.any(d != 0) else float("nan")

    def col(rows: dict[tuple[str, str], dict[str, str]], name: str) -> np.ndarray:
        return np.array([float(rows[k][name]) for k in keys])

    lines = [
        f"{len(keys)} trial pairs",
        "",
        "| figure | p_j = 0.1 | p_j = 0.9 | target |",
        "| --- | --- | --- | --- |",
        f"| gap taken differs | {100 * differs:.1f} % ({sum(a != b for a, b in zip(gap_lo, gap_hi, strict=True))} "
        f"of {len(keys)}) | | >= 20 % |",
        f"| gaps taken | {dict(Counter(gap_lo))} | {dict(Counter(gap_hi))} | |",
        f"| SV average speed, median | {np.median(s_lo):.2f} m/s | {np.median(s_hi):.2f} m/s | faster at 0.9 |",
        f"| mean paired difference (0.9 - 0.1) | | {np.mean(d):+.3f} m/s; one-sided p = {p_one:.3g} "
        f"(two-sided {p_two:.3g}); {int(np.sum(d > 0))} > / {int(np.sum(d < 0))} < | p < 0.01 |",
        f"| collisions | {sum(_true(lo[k]['collision']) for k in keys)} | "
        f"{sum(_true(hi[k]['collision']) for k in keys)} | 0 |",
        f"| timeouts | {sum(lo[k]['end_reason'] == 'timeout' for k in keys)} | "
        f"{sum(hi[k]['end_reason'] == 'timeout' for k in keys)} | 0 |",
        f"| SV max jerk below the limiter | {np.mean(col(lo, 'max_jerk_sv_mps3') < LIMITER_MPS3 - 1e-6):.0%} | "
        f"{np.mean(col(hi, 'max_jerk_sv_mps3') < LIMITER_MPS3 - 1e-6):.0%} | >= 80 % |",
        f"| largest stop jerk | {np.nanmax(col(lo, 'max_stop_jerk_sv_mps3')):.2f} m/s^3 | "
        f"{np.nanmax(col(hi, 'max_stop_jerk_sv_mps3')):.2f} m/s^3 | <= 5 m/s^3 |",
        f"| median merge time | {np.median(col(lo, 'merge_time_s')):.1f} s | {np.median(col(hi, 'merge_time_s')):.1f} s | |",
        _merge_time_row(col(lo, "merge_time_s"), col(hi, "merge_time_s")),
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    print(report(Path(sys.argv[1]), Path(sys.argv[2])))
