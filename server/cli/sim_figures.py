"""The first figures of ``tgld simulate``: one trial's trajectories, and speeds by group and controller."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

# The paper's role colours (Fig. 3): SV orange, HV blue, other AV purple, LV green.
ROLE_COLOURS = {"sv": "tab:orange", "hv": "tab:blue", "av": "tab:purple", "lv": "tab:green"}
# PNG metadata carries the matplotlib version only, so equal inputs give equal bytes.
_PNG_META = {"Software": None}


def write_first_figures(fig_dir: Path, trial_rows: list[dict], first_samples: list[dict]) -> list[Path]:
    """Write ``trajectories_trial0.png`` and ``speed_by_group.png``; returns their paths."""
    paths = []
    fig, (ax_x, ax_y) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    vids = sorted({r["vid"] for r in first_samples})
    for vid in vids:
        rs = [r for r in first_samples if r["vid"] == vid]
        c = ROLE_COLOURS.get(rs[0]["role"], "k")
        ax_x.plot([r["t_s"] for r in rs], [r["x_m"] for r in rs], color=c, label=f"{vid} ({rs[0]['role']})")
        ax_y.plot([r["t_s"] for r in rs], [r["y_m"] for r in rs], color=c)
    ax_x.set_ylabel("x [m]")
    ax_y.set_ylabel("y [m]")
    ax_y.set_xlabel("t [s]")
    ax_x.legend(fontsize=8)
    if trial_rows:
        r0 = trial_rows[0]
        ax_x.set_title(f"Trial 0: {r0['participant']} ({r0['group']}), controller {r0['controller']}")
    fig.tight_layout()
    p = fig_dir / "trajectories_trial0.png"
    fig.savefig(p, dpi=100, metadata=_PNG_META)
    plt.close(fig)
    paths.append(p)

    groups = ["D-H", "D-L", "A-H", "A-L"]
    controllers = sorted({r["controller"] for r in trial_rows})
    fig, ax = plt.subplots(figsize=(8, 4))
    data, labels = [], []
    for g in groups:
        for c in controllers:
            vals = [
                r["avg_speed_sv_mps"]
                for r in trial_rows
                if r["group"] == g and r["controller"] == c and math.isfinite(r["avg_speed_sv_mps"])
            ]
            if vals:
                data.append(vals)
                labels.append(f"{g}\n{c}")
    if data:
        ax.boxplot(data, tick_labels=labels)
    ax.set_ylabel("SV average speed [m/s]")
    ax.set_title("SV average speed by group and controller")
    fig.tight_layout()
    p = fig_dir / "speed_by_group.png"
    fig.savefig(p, dpi=100, metadata=_PNG_META)
    plt.close(fig)
    paths.append(p)
    return paths
