"""Figures of the analysis in the spirit of the paper's Figs. 4-7, drawn with matplotlib (Agg).

Each function takes typed trial rows (``tgld.analysis.parse_trials``) and a path, draws one PNG
and returns the path. Nothing here computes a statistic the tables do not already report.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tgld.analysis import GROUPS  # noqa: E402

_COLOURS = {"tgld": "#d95f02", "baseline": "#7570b3", "gap_acceptance": "#1b9e77"}
_LABELS = {
    "min_thw_s": "minimum THW [s]",
    "min_distance_m": "minimum distance [m]",
    "avg_speed_hv_mps": "HV average speed [m/s]",
    "avg_speed_sv_mps": "SV average speed [m/s]",
    "max_jerk_hv_mps3": "HV maximum |jerk| [m/s³]",
    "max_jerk_sv_mps3": "SV maximum |jerk| [m/s³]",
}


def _finite(values) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    return a[np.isfinite(a)]


def grouped_boxes(
    trials: Sequence[Mapping[str, Any]], metrics: Sequence[str], title: str, path: Path, groups=GROUPS
) -> Path:
    """Box plots of ``metrics`` by design group, one box per controller side by side."""
    controllers = sorted({t["controller"] for t in trials})
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 4.2), squeeze=False)
    width = 0.8 / max(1, len(controllers))
    for ax, m in zip(axes[0], metrics, strict=True):
        n_inf = 0
        for ci, c in enumerate(controllers):
            data, pos = [], []
            for gi, g in enumerate(groups):
                vals = [t[m] for t in trials if t["controller"] == c and t["group"] == g]
                n_inf += int(np.sum(np.isinf(np.asarray(vals, dtype=float))))
                data.append(_finite(vals))
                pos.append(gi + (ci - (len(controllers) - 1) / 2) * width)
            bp = ax.boxplot(
                [d if d.size else np.array([np.nan]) for d in data],
                positions=pos,
                widths=width * 0.9,
                patch_artist=True,
                showfliers=True,
            )
            for box in bp["boxes"]:
                box.set_facecolor(_COLOURS.get(c, "#999999"))
                box.set_alpha(0.6)
            ax.plot([], [], "s", color=_COLOURS.get(c, "#999999"), alpha=0.6, label=c)
        ax.set_xticks(range(len(groups)), groups)
        ax.set_ylabel(_LABELS.get(m, m))
        if n_inf:
            ax.set_title(f"{n_inf} trials with no shared lane (inf) left out", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def ablation_bubbles(trials: Sequence[Mapping[str, Any]], path: Path, a: str = "tgld", b: str = "baseline") -> Path:
    """Fig. 7 style: per trial, minimum THW (x) against SV average speed (y); bubble area grows
    as the SV's maximum jerk falls (smoother is bigger), colour by controller."""
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for c in (b, a):
        sel = [t for t in trials if t["controller"] == c]
        if not sel:
            continue
        x = np.array([t["min_thw_s"] for t in sel], dtype=float)
        y = np.array([t["avg_speed_sv_mps"] for t in sel], dtype=float)
        j = np.array([t["max_jerk_sv_mps3"] for t in sel], dtype=float)
        ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(j)
        size = 400.0 / (1.0 + j[ok])
        ax.scatter(x[ok], y[ok], s=size, alpha=0.45, color=_COLOURS.get(c, "#999999"), label=f"{c} (n={ok.sum()})")
    ax.set_xlabel(_LABELS["min_thw_s"])
    ax.set_ylabel(_LABELS["avg_speed_sv_mps"])
    ax.set_title("with vs without trust (bubble area ∝ 1 / (1 + SV max |jerk|))", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def all_figures(trials: Sequence[Mapping[str, Any]], out_dir: Path) -> list[Path]:
    """The four figures (safety, efficiency, comfort, ablation) into ``out_dir``."""
    return [
        grouped_boxes(trials, ("min_thw_s", "min_distance_m"), "Safety (cf. Fig. 4)", out_dir / "fig4_safety.png"),
        grouped_boxes(
            trials, ("avg_speed_hv_mps", "avg_speed_sv_mps"), "Efficiency (cf. Fig. 5)", out_dir / "fig5_efficiency.png"
        ),
        grouped_boxes(
            trials, ("max_jerk_hv_mps3", "max_jerk_sv_mps3"), "Comfort (cf. Fig. 6)", out_dir / "fig6_comfort.png"
        ),
        ablation_bubbles(trials, out_dir / "fig7_ablation.png"),
    ]
