"""The paper's analysis (Sec. III-C, III-D) of a study's trials: pure functions from rows to tables.

Input rows are the rows of ``trials.csv`` (as written by ``tgld simulate``), either as strings
straight from ``csv.DictReader`` or already typed; ``parse_trials`` types them. Outputs are lists
of flat dicts (one row per observation) and plain dicts, ready to write as CSV or JSON.

- ``group_summary``: per controller, design group (D-H, D-L, A-H, A-L) and metric: n, median,
  quartiles and IQR (Figs. 4-6).
- ``paired_wilcoxon``: the ablation of Sec. III-D, TGLD vs the baseline, paired on
  (participant, trial) (the study runs both controllers on the same seeds), two-sided Wilcoxon
  signed-rank test (``scipy.stats.wilcoxon``).

Infinite values: ``min_thw_s`` is ``inf`` when SV and HV never share a lane in the interaction
window (no car-following between them, so no THW). Medians and quartiles are taken over the
finite values, and the number of infinite ones is reported beside them. The paired test drops a
pair in which either side is not finite and reports how many it dropped: a signed rank needs a
finite difference, and replacing ``inf`` by an arbitrary cap would invent its size.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats

GROUPS = ("D-H", "D-L", "A-H", "A-L")
"""The paper's design groups: style (Defensive, Aggressive) by trust (High, Low)."""

METRICS = (
    "min_thw_s",
    "min_distance_m",
    "avg_speed_hv_mps",
    "avg_speed_sv_mps",
    "max_jerk_hv_mps3",
    "max_jerk_sv_mps3",
)
"""The paper's metrics: safety (THW, distance), efficiency (speeds), comfort (jerks)."""

WILCOXON_METRICS = METRICS
"""Metrics of the ablation test (the paper names min THW, min distance, average speed and max jerk)."""

_FLOAT_FIELDS = (
    *METRICS,
    "gamma",
    "trust_latent",
    "final_p_j",
    "merge_time_s",
    "intention_to_merge_s",
    "merge_position_m",
    "window_start_s",
    "window_end_s",
)
_INT_FIELDS = ("participant_index", "trial", "ticks")
_BOOL_FIELDS = ("collision", "merge_completed")


def _to_bool(v: Any) -> bool:
    if isinstance(v, bool):
        return v
    s = str(v).strip().lower()
    if s in ("true", "1", "yes"):
        return True
    if s in ("false", "0", "no", ""):
        return False
    raise ValueError(f"not a boolean: {v!r}")


def parse_trials(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Typed copies of ``trials.csv`` rows (floats, ints and booleans where the columns hold them)."""
    out = []
    for r in rows:
        d = dict(r)
        for k in _FLOAT_FIELDS:
            if k in d:
                d[k] = float(d[k]) if d[k] not in ("", None) else math.nan
        for k in _INT_FIELDS:
            if k in d and d[k] not in ("", None):
                d[k] = int(float(d[k]))
        for k in _BOOL_FIELDS:
            if k in d:
                d[k] = _to_bool(d[k])
        out.append(d)
    return out


def describe(values: Sequence[float]) -> dict[str, float]:
    """n, number finite, median, first and third quartile and IQR over the finite values."""
    a = np.asarray(values, dtype=float)
    fin = a[np.isfinite(a)]
    if fin.size:
        q1, med, q3 = (float(x) for x in np.percentile(fin, [25, 50, 75]))
    else:
        q1 = med = q3 = math.nan
    return {
        "n": int(a.size),
        "n_finite": int(fin.size),
        "n_inf": int(np.sum(np.isinf(a))),
        "median": med,
        "q1": q1,
        "q3": q3,
        "iqr": q3 - q1,
        "min": float(fin.min()) if fin.size else math.nan,
        "max": float(fin.max()) if fin.size else math.nan,
    }


def group_summary(
    trials: Sequence[Mapping[str, Any]], metrics: Sequence[str] = METRICS, groups: Sequence[str] = GROUPS
) -> list[dict[str, Any]]:
    """One row per (controller, group, metric) with ``describe``'s figures; group "all" pools the groups."""
    controllers = sorted({t["controller"] for t in trials})
    out = []
    for c in controllers:
        mine = [t for t in trials if t["controller"] == c]
        for g in (*groups, "all"):
            sel = mine if g == "all" else [t for t in mine if t["group"] == g]
            for m in metrics:
                out.append({"controller": c, "group": g, "metric": m, **describe([t[m] for t in sel])})
    return out


def outcome_summary(trials: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per controller: trials, merges, collisions, timeouts, median merge time [s]."""
    out = []
    for c in sorted({t["controller"] for t in trials}):
        mine = [t for t in trials if t["controller"] == c]
        mt = [t["merge_time_s"] for t in mine if t.get("merge_completed")]
        out.append(
            {
                "controller": c,
                "trials": len(mine),
                "merged": sum(bool(t.get("merge_completed")) for t in mine),
                "collisions": sum(bool(t.get("collision")) for t in mine),
                "timeouts": sum(t.get("end_reason") == "timeout" for t in mine),
                "median_merge_time_s": float(np.median(mt)) if mt else math.nan,
            }
        )
    return out


def paired(
    trials: Sequence[Mapping[str, Any]], metric: str, a: str, b: str
) -> tuple[np.ndarray, np.ndarray, list[tuple[str, int]]]:
    """Values of ``metric`` for controllers ``a`` and ``b`` paired on (participant, trial), in key order."""
    by: dict[tuple[str, int], dict[str, float]] = {}
    for t in trials:
        if t["controller"] in (a, b):
            key = (str(t["participant"]), int(t["trial"]))
            by.setdefault(key, {})[t["controller"]] = float(t[metric])
    keys = sorted(k for k, v in by.items() if a in v and b in v)
    return (
        np.array([by[k][a] for k in keys], dtype=float),
        np.array([by[k][b] for k in keys], dtype=float),
        keys,
    )


def paired_wilcoxon(
    trials: Sequence[Mapping[str, Any]], metric: str, a: str = "tgld", b: str = "baseline"
) -> dict[str, Any]:
    """Two-sided paired Wilcoxon signed-rank test of ``a`` vs ``b`` on ``metric``.

    Returns the pairs used and dropped (non-finite), medians of each side and of a - b, the
    statistic and the p-value (NaN when there are no pairs or every difference is zero). Zero
    differences are dropped by the test (``zero_method="wilcox"``); ``n_nonzero`` counts the
    pairs that carry a rank.
    """
    xa, xb, _ = paired(trials, metric, a, b)
    ok = np.isfinite(xa) & np.isfinite(xb)
    xa, xb = xa[ok], xb[ok]
    d = xa - xb
    res: dict[str, Any] = {
        "metric": metric,
        "a": a,
        "b": b,
        "n_pairs": int(ok.sum()),
        "n_dropped_nonfinite": int((~ok).sum()),
        "median_a": float(np.median(xa)) if xa.size else math.nan,
        "median_b": float(np.median(xb)) if xb.size else math.nan,
        "median_diff": float(np.median(d)) if d.size else math.nan,
        "n_nonzero": int(np.sum(d != 0)),
        "n_a_greater": int(np.sum(d > 0)),
        "n_b_greater": int(np.sum(d < 0)),
        "statistic": math.nan,
        "p_value": math.nan,
        "note": "",
    }
    if d.size == 0:
        res["note"] = "no finite pairs"
    elif np.all(d == 0):
        res["note"] = "all differences zero"
    else:
        w = stats.wilcoxon(xa, xb, zero_method="wilcox", alternative="two-sided")
        res["statistic"] = float(w.statistic)
        res["p_value"] = float(w.pvalue)
    return res


def ablation(
    trials: Sequence[Mapping[str, Any]], metrics: Sequence[str] = WILCOXON_METRICS, a: str = "tgld", b: str = "baseline"
) -> list[dict[str, Any]]:
    """``paired_wilcoxon`` for every metric."""
    return [paired_wilcoxon(trials, m, a, b) for m in metrics]


def analyse(trials: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Everything the analysis reports, as one JSON-ready dict."""
    controllers = sorted({t["controller"] for t in trials})
    out: dict[str, Any] = {
        "n_trials": len(trials),
        "controllers": controllers,
        "outcomes": outcome_summary(trials),
        "groups": group_summary(trials),
    }
    if "tgld" in controllers and "baseline" in controllers:
        out["wilcoxon_tgld_vs_baseline"] = ablation(trials)
    return out


__all__ = [
    "GROUPS",
    "METRICS",
    "WILCOXON_METRICS",
    "ablation",
    "analyse",
    "describe",
    "group_summary",
    "outcome_summary",
    "paired",
    "paired_wilcoxon",
    "parse_trials",
]
