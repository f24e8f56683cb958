"""Figures of the analysis in the spirit of the paper's Figs. 4-7, plus online against reported trust.

Drawn with matplotlib (Agg), from typed trials (``tgld.analysis.PreparedTrials``) and the tables of
``tgld.analysis.Analysis``. Nothing here computes a statistic the tables do not already report.
``FIGURES`` names every figure; ``make_figure(name, ...)`` draws one, ``figure_bytes`` renders it as
PNG or SVG, and ``figure_rows`` gives the data behind it (its CSV). ``write_figures`` writes
``NAME.png`` and ``NAME.svg`` for each into a folder (the one explicit I/O function here).
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from tgld.analysis import REFERENCE, Analysis  # noqa: E402

_PALETTE = ("#7570b3", "#1b9e77", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666")
_LABELS = {
    "min_thw_s": "minimum THW during the lane change [s]",
    "min_distance_m": "minimum distance during the lane change [m]",
    "avg_speed_hv_mps": "HV average speed [m/s]",
    "avg_speed_sv_mps": "SV average speed [m/s]",
    "max_jerk_hv_mps3": "HV maximum |jerk| [m/s³]",
    "max_jerk_sv_mps3": "SV maximum |jerk| [m/s³]",
}
FORMATS = ("png", "svg")
"""Formats every figure is offered in."""


@dataclass(frozen=True, slots=True)
class FigureSpec:
    """One figure: its file name, its title, and the metrics of a box-plot figure."""

    name: str
    title: str
    metrics: tuple[str, ...] = ()


FIGURES = {
    f.name: f
    for f in (
        FigureSpec("fig4_safety", "Safety during the lane change (cf. Fig. 4)", ("min_thw_s", "min_distance_m")),
        FigureSpec("fig5_efficiency", "Efficiency (cf. Fig. 5)", ("avg_speed_hv_mps", "avg_speed_sv_mps")),
        FigureSpec("fig6_comfort", "Comfort (cf. Fig. 6)", ("max_jerk_hv_mps3", "max_jerk_sv_mps3")),
        FigureSpec("fig7_ablation", "With vs without trust (cf. Fig. 7)"),
        FigureSpec("trust_scatter", "Online trust (final p_j) against reported trust"),
        FigureSpec("trust_trajectories", "Each participant's trust across trials"),
        FigureSpec("pj_over_time", "p_j over time beside the questionnaire"),
    )
}
"""Every figure by name."""


def colour(controller: str, controllers: Sequence[str]) -> str:
    """TGLD in orange, the others from a fixed palette in name order."""
    if controller == REFERENCE:
        return "#d95f02"
    others = [c for c in controllers if c != REFERENCE]
    return _PALETTE[others.index(controller) % len(_PALETTE)] if controller in others else "#999999"


def _finite(values: Sequence[float]) -> npt.NDArray[np.float64]:
    a: npt.NDArray[np.float64] = np.asarray(values, dtype=float)
    out: npt.NDArray[np.float64] = a[np.isfinite(a)]
    return out


def _boxes(trials: Sequence[Mapping[str, Any]], a: Analysis, spec: FigureSpec) -> Figure:
    """Box plots of ``spec.metrics`` by design group, one box per controller side by side."""
    controllers, groups = a.controllers, a.groups
    fig, axes = plt.subplots(1, len(spec.metrics), figsize=(5.2 * len(spec.metrics), 4.2), squeeze=False)
    width = 0.8 / max(1, len(controllers))
    for ax, m in zip(axes[0], spec.metrics, strict=True):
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
                box.set_facecolor(colour(c, controllers))
                box.set_alpha(0.6)
            ax.plot([], [], "s", color=colour(c, controllers), alpha=0.6, label=c)
        ax.set_xticks(range(len(groups)), groups)
        ax.set_ylabel(_LABELS.get(m, m))
        if n_inf:
            ax.set_title(f"{n_inf} trials with no shared lane (inf) left out", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(spec.title)
    return fig


def _bubbles(trials: Sequence[Mapping[str, Any]], a: Analysis, spec: FigureSpec) -> Figure:
    """Fig. 7 style: per trial, minimum THW (x) against SV average speed (y); bubble area grows
    as the SV's maximum jerk falls (smoother is bigger), colour by controller."""
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for c in (*[c for c in a.controllers if c != REFERENCE], REFERENCE):
        sel = [t for t in trials if t["controller"] == c]
        x = np.array([t["min_thw_s"] for t in sel], dtype=float)
        y = np.array([t["avg_speed_sv_mps"] for t in sel], dtype=float)
        j = np.array([t["max_jerk_sv_mps3"] for t in sel], dtype=float)
        ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(j)
        size = 400.0 / (1.0 + j[ok])
        ax.scatter(x[ok], y[ok], s=size, alpha=0.45, color=colour(c, a.controllers), label=f"{c} (n={ok.sum()})")
    if not any(t["controller"] in a.controllers and math.isfinite(t["min_thw_s"]) for t in trials):
        ax.text(
            0.5,
            0.5,
            "no trial with a finite minimum THW\n(SV and HV never shared a lane)",
            ha="center",
            va="center",
            transform=ax.transAxes,
            fontsize=9,
        )
    ax.set_xlabel(_LABELS["min_thw_s"])
    ax.set_ylabel(_LABELS["avg_speed_sv_mps"])
    ax.set_title(f"{spec.title}; bubble area ∝ 1 / (1 + SV max |jerk|)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _no_data(fig: Figure, text: str) -> Figure:
    fig.text(0.5, 0.5, text, ha="center", va="center", fontsize=10, wrap=True)
    return fig


def _scatter(trials: Sequence[Mapping[str, Any]], a: Analysis, spec: FigureSpec) -> Figure:
    """Final p_j (y) against the trial's questionnaire score (x), colour by controller; rho in the title."""
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    pooled = next((r for r in a.trust if r["controller"] == "all"), a.trust[0])
    target, xlabel = "trust_score", "reported trust: normalised Jian score of the trial [0, 1]"
    latent = next((r for r in a.trust_latent if r["controller"] == "all"), None)
    if pooled["n"] == 0 and latent is not None and latent["n"] > 0:
        # A synthetic study without questionnaire scores: show the ground truth, and say so.
        note = pooled["note"] or "no trial with both values"
        pooled, target = latent, "trust_latent"
        xlabel = f"latent trust of the synthetic driver [0, 1] ({note})"
    if pooled["n"] == 0:
        ax.set_axis_off()
        return _no_data(fig, f"No online vs reported trust: {pooled['note'] or 'no trial with both values'}")
    for c in a.controllers:
        sel = [t for t in trials if t["controller"] == c]
        x = np.array([t.get(target, math.nan) for t in sel], dtype=float)
        y = np.array([t.get("final_p_j", math.nan) for t in sel], dtype=float)
        ok = np.isfinite(x) & np.isfinite(y)
        ax.scatter(x[ok], y[ok], s=28, alpha=0.7, color=colour(c, a.controllers), label=f"{c} (n={ok.sum()})")
    ax.set_xlim(-0.03, 1.03)
    ax.set_ylim(-0.03, 1.03)
    ax.plot([0, 1], [0, 1], color="#bbbbbb", lw=0.8, ls="--")
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel("online trust: final p_j of the trial [0, 1]")
    if math.isfinite(pooled["rho"]):
        ci = f"{pooled['confidence']:.0%} CI [{pooled['ci_low']:.2f}, {pooled['ci_high']:.2f}]"
        ax.set_title(f"Spearman ρ = {pooled['rho']:.2f}, {ci}, n = {pooled['n']}", fontsize=9)
    else:
        ax.set_title(f"Spearman ρ undefined: {pooled['note']}, n = {pooled['n']}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _panels(n: int) -> tuple[Figure, npt.NDArray[Any]]:
    cols = min(4, max(1, n))
    rows = max(1, math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False, sharey=True)
    for ax in axes.flat[n:]:
        ax.set_axis_off()
    return fig, axes


def _trajectories(trials: Sequence[Mapping[str, Any]], a: Analysis, spec: FigureSpec) -> Figure:
    """One panel per participant: final p_j and the questionnaire score (and latent trust) by trial."""
    parts = sorted({r["participant"] for r in a.trajectories})
    fig, axes = _panels(len(parts))
    for ax, p in zip(axes.flat, parts, strict=False):
        rows = [r for r in a.trajectories if r["participant"] == p]
        seq = [r["seq"] for r in rows]
        ax.plot(seq, [r["final_p_j"] for r in rows], "-", color="#d95f02", lw=1, label="final p_j")
        for r in rows:
            ax.plot(r["seq"], r["final_p_j"], "o", ms=5, color=colour(r["controller"], a.controllers))
        ts = np.array([r["trust_score"] for r in rows], dtype=float)
        if np.isfinite(ts).any():
            ax.plot(seq, ts, "s--", color="#333333", ms=4, lw=0.8, label="questionnaire")
        tl = np.array([r["trust_latent"] for r in rows], dtype=float)
        if np.isfinite(tl).any():
            ax.plot(seq, tl, ":", color="#888888", lw=1, label="latent (synthetic)")
        ax.set_title(p, fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        ax.set_xticks(seq)
        ax.grid(alpha=0.3)
    if parts:
        axes.flat[0].legend(fontsize=6)
    fig.supxlabel("trial, in the order driven (dot colour = controller)", fontsize=9)
    fig.supylabel("trust [0, 1]", fontsize=9)
    fig.suptitle(spec.title)
    return fig


def _pj_time(trials: Sequence[Mapping[str, Any]], a: Analysis, spec: FigureSpec) -> Figure:
    """One panel per participant: p_j at each decision, trial after trial; the questionnaire score
    that followed each trial as a square at its end."""
    if not a.pj_series:
        fig, ax = plt.subplots(figsize=(6.4, 3.0))
        ax.set_axis_off()
        return _no_data(fig, "No p_j over time: the decisions table is not available")
    parts = sorted({r["participant"] for r in a.pj_series})
    fig, axes = _panels(len(parts))
    span: dict[str, float] = {}
    for r in a.pj_series:
        span[r["trial_id"]] = max(span.get(r["trial_id"], 0.0), r["t_s"])
    for ax, p in zip(axes.flat, parts, strict=False):
        traj = [r for r in a.trajectories if r["participant"] == p]
        for r in traj:
            pts = [d for d in a.pj_series if d["trial_id"] == r["trial_id"]]
            if pts:
                t_end = span[r["trial_id"]] or 1.0
                x = [r["seq"] + d["t_s"] / t_end * 0.9 for d in pts]
                ax.plot(x, [d["p_j"] for d in pts], "-", lw=0.9, color=colour(r["controller"], a.controllers))
            if math.isfinite(r["trust_score"]):
                ax.plot(r["seq"] + 0.95, r["trust_score"], "s", color="#333333", ms=4)
        ax.set_title(p, fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    fig.supxlabel("trial (each spans its decision time; square: questionnaire after it)", fontsize=9)
    fig.supylabel("p_j [0, 1]", fontsize=9)
    fig.suptitle(spec.title)
    return fig


def make_figure(name: str, trials: Sequence[Mapping[str, Any]], analysis: Analysis) -> Figure:
    """Figure ``name`` of ``FIGURES`` (``KeyError`` for another name)."""
    spec = FIGURES[name]
    if spec.metrics:
        fig = _boxes(trials, analysis, spec)
    else:
        draw = {
            "fig7_ablation": _bubbles,
            "trust_scatter": _scatter,
            "trust_trajectories": _trajectories,
            "pj_over_time": _pj_time,
        }[name]
        fig = draw(trials, analysis, spec)
    fig.tight_layout()
    return fig


def figure_bytes(fig: Figure, fmt: str) -> bytes:
    """``fig`` rendered as ``png`` or ``svg``; the figure is closed."""
    if fmt not in FORMATS:
        raise ValueError(f"figure format {fmt!r}: choose one of {', '.join(FORMATS)}")
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=110)
    plt.close(fig)
    return buf.getvalue()


def figure_rows(name: str, trials: Sequence[Mapping[str, Any]], analysis: Analysis) -> list[dict[str, Any]]:
    """The data a figure draws, one row per point (its CSV)."""
    spec = FIGURES[name]
    if spec.metrics:
        return [
            {
                "trial_id": t["trial_id"],
                "participant": t["participant"],
                "controller": t["controller"],
                "group": t["group"],
                "metric": m,
                "value": t[m],
            }
            for m in spec.metrics
            for t in trials
        ]
    if name == "fig7_ablation":
        return [
            {
                "trial_id": t["trial_id"],
                "participant": t["participant"],
                "controller": t["controller"],
                "group": t["group"],
                "min_thw_s": t["min_thw_s"],
                "avg_speed_sv_mps": t["avg_speed_sv_mps"],
                "max_jerk_sv_mps3": t["max_jerk_sv_mps3"],
            }
            for t in trials
        ]
    if name == "pj_over_time":
        return analysis.pj_series
    return analysis.trajectories


def write_figures(trials: Sequence[Mapping[str, Any]], analysis: Analysis, out_dir: Path) -> list[Path]:
    """Every figure as ``NAME.png`` and ``NAME.svg`` in ``out_dir``; returns the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in FIGURES:
        for fmt in FORMATS:
            path = out_dir / f"{name}.{fmt}"
            path.write_bytes(figure_bytes(make_figure(name, trials, analysis), fmt))
            paths.append(path)
    return paths
