"""The registered sensitivity study (docs/preregistration.md, registrations 2-5), from two `tgld simulate` folders.

Usage: python docs/scripts/registered_sensitivity.py LOW_DIR HIGH_DIR

LOW_DIR and HIGH_DIR are `tgld simulate --controllers tgld --trust constant --trust-value P`
folders of the same study (seed, participants, trials) with P = 0.1 and P = 0.9. Trials pair by
(participant, trial). Prints a Markdown table: gap taken differs (target >= 20 %), SV speed
(one-sided paired Wilcoxon, high > low, target p < 0.01), collisions (target 0), the share of
trials with the SV's max jerk below the 2.5 m/s^3 limiter (target >= 80 %) and the largest stop
jerk (target <= 5 m/s^3); and, reported but not tested (registration 3), the paired merge time.
The figures are `tgld.sensitivity`'s (the same as `tgld bench sensitivity`'s). Reads only; writes nothing.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from tgld.episode import END_TIMEOUT
from tgld.scenario import load_scenario
from tgld.sensitivity import SensitivityTrial, executor_jerk_limit_mps3, markdown_table, sensitivity_figures


def _rows(folder: Path) -> dict[tuple[str, str], dict[str, str]]:
    with open(folder / "trials.csv", newline="", encoding="utf-8") as f:
        return {(r["participant"], r["trial"]): r for r in csv.DictReader(f) if r["controller"] == "tgld"}


def _trial(r: dict[str, str]) -> SensitivityTrial:
    return SensitivityTrial(
        gap_taken=r["gap_taken"],
        avg_speed_sv_mps=float(r["avg_speed_sv_mps"]),
        collision=r["collision"] in ("1", "True", "true"),
        timeout=r["end_reason"] == END_TIMEOUT,
        max_jerk_sv_mps3=float(r["max_jerk_sv_mps3"]),
        max_stop_jerk_sv_mps3=float(r["max_stop_jerk_sv_mps3"]),
        merge_time_s=float(r["merge_time_s"] or "nan"),
    )


def report(low: Path, high: Path) -> str:
    lo, hi = _rows(low), _rows(high)
    if set(lo) != set(hi):
        raise SystemExit("the two folders are not the same study (their trials differ)")
    keys = sorted(lo)
    limiter = executor_jerk_limit_mps3(load_scenario())
    fig = sensitivity_figures([_trial(lo[k]) for k in keys], [_trial(hi[k]) for k in keys], limiter)
    return markdown_table(fig, 0.1, 0.9)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    print(report(Path(sys.argv[1]), Path(sys.argv[2])))
