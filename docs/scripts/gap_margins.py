"""Per-candidate gap margins of TGLD decisions at two constant trust levels (docs/controller.md, "Round 5").

Usage: python docs/scripts/gap_margins.py LOW_DIR HIGH_DIR [LOW_DIR HIGH_DIR ...]

Each pair is two `tgld simulate --controllers tgld --trust constant --trust-value P
--decision-detail all` folders of the same study (seed, participants, trials), P = 0.1 (LOW) and
0.9 (HIGH). Trials pair by trial_id; decisions pair by tick while the two trials are still the same
trajectory (up to and including the first tick whose command differs: that decision is still
made from the same state).

For every on-ramp decision (one with candidates) it takes the best coalition value (eq. 1) among
the candidates of the HV's gap (the gap whose follower is HV1, "AV2|HV1") and among the other
gaps' candidates, and their margin (HV's gap minus the others; -inf when no candidate of a group
is feasible, counted apart). It prints distributions (median [p10, p90]) of both values, of the
margin at each level and of its change between levels, at the trial's first decision, at the
first decision with the blinker on and over the first 2 s after the blinker, split by the gap the
trial ends in at LOW. It decomposes the change of the HV's gap's best value into the recorded
parts of eq. (1) and eq. (8), with k_trust and xi_1 = xi_2 = 0.5 (the defaults; k_trust is read
from the record):

- E[U_SV] without the trust reward, under the mixture response (u_sv - k_trust U_trust): only its
  safety part depends on the response, since U_eff and U_com are per action;
- the HV's term p_j (E[U_HV] - E_nc[U_HV]) = value - u_sv;
- k_trust xi_1 U_trust,1 and k_trust xi_2 U_trust,2;
- the argmax switch (the HV gap's best action at HIGH is not LOW's best), and feasibility (that
  action infeasible at LOW, or the HV gap's feasible set different);

once over the HV gap's best candidate, and once over its lane-change candidates only (the only
ones whose response depends on p_j since round 4). It checks that the HV gap's keep candidates
change only through U_trust,2, and counts the trials in which any candidate's value changes.

Finally, what a change of the HV gap's value between LOW and HIGH would need to be for the
first-decision aim to flip in 20 % of trials. Reads only; writes nothing.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

QUANTITIES = ("value", "feasible", "u_sv", "u_trust1", "u_trust2", "u_fv")
XI_1 = XI_2 = 0.5  # SvWeights defaults (tgld/payoffs.py)
WINDOW_S = 2.0  # "the first 2 s after the blinker"
FLIP_SHARE = 0.2  # issue 10's target: the gap taken differs in >= 20 % of trials


class Run(NamedTuple):
    """One simulate folder, reduced to what the margins need."""

    cand: pd.DataFrame
    """Per (trial_id, tick, candidate_gap, candidate_action): the recorded quantities."""
    dec: pd.DataFrame
    """Per (trial_id, tick): t_s, blinker, the command, k_trust."""
    gap_taken: pd.Series
    """Per trial_id: the gap the trial ended in."""


def load(folder: Path) -> Run:
    """Read decisions.csv (long format) and trials.csv of one folder."""
    cols = [
        "trial_id",
        "t_s",
        "tick",
        "chosen_action",
        "chosen_gap",
        "accel_mps2",
        "lane_change",
        "blinker",
        "candidate_action",
        "candidate_gap",
        "quantity",
        "value",
    ]
    d = pd.read_csv(folder / "decisions.csv", usecols=cols, low_memory=False)
    key = ["trial_id", "tick"]
    dec = d.groupby(key, sort=True)[
        ["t_s", "blinker", "chosen_action", "chosen_gap", "accel_mps2", "lane_change"]
    ].first()
    kt = d[d.quantity == "k_trust"].set_index(key)["value"]
    dec["k_trust"] = kt.reindex(dec.index)
    c = d[d.candidate_gap.notna() & d.quantity.isin(QUANTITIES)]
    cand = c.set_index([*key, "candidate_gap", "candidate_action", "quantity"])["value"].unstack("quantity")
    trials = pd.read_csv(folder / "trials.csv")
    gap_taken = trials.set_index("trial_id")["gap_taken"].fillna("none")
    return Run(cand, dec, gap_taken)


def best_by_group(cand: pd.DataFrame) -> pd.DataFrame:
    """Best value among the HV gap's candidates and among the other gaps', and the margin."""
    is_hv = cand.index.get_level_values("candidate_gap").str.endswith("|HV1")
    v = cand["value"]
    key = ["trial_id", "tick"]
    hv = v[is_hv].groupby(level=key).max()
    other = v[~is_hv].groupby(level=key).max()
    # E[U_HV] of the HV gap's best candidate: what eq. (1) as printed, p_j * u_j, would weigh
    vh = v[is_hv]
    vh = vh[np.isfinite(vh)]
    star = vh.groupby(level=key).idxmax()
    hv_u_fv = pd.Series(cand["u_fv"].reindex(list(star.to_numpy())).to_numpy(), index=star.index)
    out = pd.DataFrame({"best_hv": hv, "best_other": other, "hv_u_fv": hv_u_fv})
    out["margin"] = out.best_hv - out.best_other
    return out


def diverged_at(lo: pd.DataFrame, hi: pd.DataFrame) -> pd.Series:
    """Per trial: the first tick whose command differs between the levels (inf if none)."""
    cols = ["chosen_action", "chosen_gap", "accel_mps2", "lane_change"]
    j = lo[cols].add_suffix("_lo").join(hi[cols].add_suffix("_hi"), how="inner")
    diff = np.zeros(len(j), dtype=bool)
    for c in cols:
        a, b = j[f"{c}_lo"], j[f"{c}_hi"]
        diff |= ~((a == b) | (a.isna() & b.isna())).to_numpy()
    ticks = pd.Series(j.index.get_level_values("tick"), index=j.index)
    first = ticks[diff].groupby(level="trial_id").min()
    trials = j.index.get_level_values("trial_id").unique()
    return first.reindex(trials).fillna(math.inf)


def _hv_rows(cand: pd.DataFrame, only_left: bool) -> pd.DataFrame:
    keep = cand.index.get_level_values("candidate_gap").str.endswith("|HV1")
    if only_left:
        keep &= cand.index.get_level_values("candidate_action").str.endswith("c=left")
    return cand[keep]


def hv_decomposition(lo: Run, hi: Run, idx: pd.MultiIndex, only_left: bool = False) -> pd.DataFrame:
    """The HV gap's best-value change LOW -> HIGH split into the parts of eqs. (1), (5), (8).

    ``only_left``: among the HV gap's lane-change candidates only (the only ones whose value
    depends on p_j since round 4, when one of them is feasible)."""
    clo, chi = _hv_rows(lo.cand, only_left), _hv_rows(hi.cand, only_left)
    key = ["trial_id", "tick"]
    rows = []
    for k in idx:
        try:
            a_lo, a_hi = clo.loc[k], chi.loc[k]
        except KeyError:
            continue
        kt = float(hi.dec.at[k, "k_trust"])
        f_lo = a_lo["feasible"].fillna(0).to_numpy() > 0
        f_hi = a_hi["feasible"].fillna(0).to_numpy() > 0
        if not f_hi.any():
            continue
        star = a_hi["value"].idxmax()  # HIGH's best (gap, action) in the HV gap
        best_lo = a_lo["value"].max()
        rec = {
            "star_is_left": str(star[-1]).endswith("c=left"),
            "trial_id": k[0],
            "tick": k[1],
            "d_best_hv": float(a_hi["value"].max() - best_lo),
            "feasible_set_differs": bool((f_lo != f_hi).any()),
            "star_infeasible_lo": not bool(a_lo.loc[star, "feasible"] > 0),
        }
        if not rec["star_infeasible_lo"]:

            def parts(r: pd.Series, kt: float = kt) -> tuple[float, float, float, float]:
                t1 = kt * XI_1 * r["u_trust1"]
                t2 = kt * XI_2 * r["u_trust2"]
                return r["u_sv"] - t1 - t2, r["value"] - r["u_sv"], t1, t2

            p_lo, p_hi = parts(a_lo.loc[star]), parts(a_hi.loc[star])
            rec["d_e_u_sv"] = p_hi[0] - p_lo[0]
            rec["d_hv_term"] = p_hi[1] - p_lo[1]
            rec["d_trust1"] = p_hi[2] - p_lo[2]
            rec["d_trust2"] = p_hi[3] - p_lo[3]
            rec["hv_term_hi"] = p_hi[1]
            rec["switch"] = float(best_lo - a_lo.loc[star, "value"])  # >= 0: LOW preferred another action
        rows.append(rec)
    return pd.DataFrame(rows).set_index(key) if rows else pd.DataFrame()


def keep_change(lo: Run, hi: Run, idx: pd.MultiIndex) -> tuple[int, int, float, float]:
    """Over the paired decisions: feasible keep candidates of the HV gap, how many changed value
    between the levels by more than 1e-12, and the largest change."""

    def keeps(c: pd.DataFrame) -> pd.Series:
        g = c.index.get_level_values("candidate_gap").str.endswith("|HV1")
        a = c.index.get_level_values("candidate_action").str.endswith("c=keep")
        return c.loc[g & a, "value"]

    klo, khi = keeps(lo.cand), keeps(hi.cand)
    j = pd.DataFrame({"lo": klo, "hi": khi}).dropna()
    j = j[j.index.droplevel(["candidate_gap", "candidate_action"]).isin(idx)]
    j = j[np.isfinite(j.lo) & np.isfinite(j.hi)]
    d = (j.hi - j.lo).abs()
    # what is left of the change once U_trust,2 (the observer's softmax over all actions) is removed
    u2 = pd.DataFrame({"lo": u2_of(lo.cand), "hi": u2_of(hi.cand)}).reindex(j.index)
    kt = hi.dec["k_trust"].reindex(j.index.droplevel(["candidate_gap", "candidate_action"])).to_numpy()
    rest = ((j.hi - j.lo) - kt * XI_2 * (u2.hi - u2.lo)).abs()
    return len(j), int((d > 1e-12).sum()), float(d.max()) if len(d) else 0.0, float(rest.max()) if len(d) else 0.0


def u2_of(c: pd.DataFrame) -> pd.Series:
    """U_trust,2 of the HV gap's keep candidates."""
    g = c.index.get_level_values("candidate_gap").str.endswith("|HV1")
    a = c.index.get_level_values("candidate_action").str.endswith("c=keep")
    return c.loc[g & a, "u_trust2"]


def any_change(lo: Run, hi: Run, idx: pd.MultiIndex) -> tuple[pd.Index, float]:
    """Over the paired decisions: the trials in which any candidate's value changed by more than
    1e-9 between the levels, and the largest |change| at the trial's first decision (tick 0)."""
    j = pd.DataFrame({"lo": lo.cand["value"], "hi": hi.cand["value"]}).dropna()
    j = j[j.index.droplevel(["candidate_gap", "candidate_action"]).isin(idx)]
    d = j.hi - j.lo
    both_inf = np.isinf(j.lo) & np.isinf(j.hi) & (np.sign(j.lo) == np.sign(j.hi))
    changed = ~both_inf & ~(d.abs() <= 1e-9)
    first = (j.index.get_level_values("tick") == 0) & ~both_inf
    return j[changed].index.get_level_values("trial_id").unique(), float(d[first].abs().max())


def q(x: pd.Series) -> str:
    """median [p10, p90] of the finite values, with the count of infinite ones."""
    x = pd.to_numeric(x, errors="coerce").dropna()
    fin = x[np.isfinite(x)]
    n_inf = len(x) - len(fin)
    if fin.empty:
        return f"– (n = 0, {n_inf} inf)"
    p10, p50, p90 = np.percentile(fin, [10, 50, 90])
    s = f"{p50:+.3f} [{p10:+.3f}, {p90:+.3f}] (n = {len(fin)}"
    return s + (f", {n_inf} ±inf)" if n_inf else ")")


def main(argv: list[str]) -> None:
    if len(argv) < 2 or len(argv) % 2:
        print(__doc__)
        raise SystemExit(2)
    frames, decomp, first_rows = [], [], []
    decomp_left: list[pd.DataFrame] = []
    keep_invariance: list[tuple[int, int, float, float]] = []
    for lo_dir, hi_dir in zip(argv[::2], argv[1::2], strict=True):
        lo, hi = load(Path(lo_dir)), load(Path(hi_dir))
        tag = Path(lo_dir).name
        div = diverged_at(lo.dec, hi.dec)
        m = best_by_group(lo.cand).add_suffix("_lo").join(best_by_group(hi.cand).add_suffix("_hi"), how="inner")
        m = m.join(lo.dec[["t_s", "blinker"]])
        tid = m.index.get_level_values("trial_id")
        tick = m.index.get_level_values("tick")
        m = m[tick <= div.reindex(tid).to_numpy()]  # same trajectory at both levels
        tid = m.index.get_level_values("trial_id")
        m["d_margin"] = m.margin_hi - m.margin_lo
        m["d_best_hv"] = m.best_hv_hi - m.best_hv_lo
        m["d_best_other"] = m.best_other_hi - m.best_other_lo
        m["gap_lo"] = lo.gap_taken.reindex(tid).to_numpy()
        m["gap_hi"] = hi.gap_taken.reindex(tid).to_numpy()
        # windows: first decision, first with the blinker on, first 2 s after the blinker
        t_blink = m[m.blinker > 0].groupby(level="trial_id").t_s.min()
        tb = t_blink.reindex(tid).to_numpy()
        first_tick = m.groupby(level="trial_id").t_s.transform("min").to_numpy()
        m["first"] = m.t_s.to_numpy() == first_tick
        m["first_blink"] = m.t_s.to_numpy() == tb
        m["window"] = (m.t_s.to_numpy() >= tb - 1e-9) & (m.t_s.to_numpy() <= tb + WINDOW_S + 1e-9)
        m["aim_hv_lo"] = lo.dec.chosen_gap.reindex(m.index).str.endswith("|HV1").to_numpy()
        m["run"] = tag
        frames.append(m)
        sel = m.index[m["first"] | m["window"]]
        dd = hv_decomposition(lo, hi, sel)
        if not dd.empty:
            dd["run"] = tag
            dd = dd.join(m[["gap_lo", "first", "first_blink", "window"]])
            decomp.append(dd)
        dl = hv_decomposition(lo, hi, m.index, only_left=True)  # every paired decision
        if not dl.empty:
            dl["run"] = tag
            dl = dl.join(m[["gap_lo", "first", "first_blink", "window", "margin_lo", "best_other_lo", "t_s"]])
            dl["t_blink"] = t_blink.reindex(dl.index.get_level_values("trial_id")).to_numpy()
            decomp_left.append(dl)
        keep_invariance.append(keep_change(lo, hi, m.index))
        trials_changed, d_first = any_change(lo, hi, m.index)
        ends_elsewhere = lo.gap_taken[~lo.gap_taken.astype(str).str.endswith("|HV1")].index
        print(
            f"{tag}: largest |value change| of any candidate at tick 0: {d_first:.1e}; trials ending elsewhere "
            f"in which any candidate's value changed by > 1e-9: {len(ends_elsewhere.intersection(trials_changed))} "
            f"of {len(ends_elsewhere)}"
        )
        fr = m[m["first"]].copy()
        fr["diverged_tick"] = div.reindex(fr.index.get_level_values("trial_id")).to_numpy()
        first_rows.append(fr)
        print(
            f"{tag}: {lo.gap_taken.size} trials; gap differs in {(lo.gap_taken != hi.gap_taken.reindex(lo.gap_taken.index)).sum()}; "
            f"paired decisions on the same trajectory {len(m)}; trials never diverging {(div == math.inf).sum()}"
        )
    allm = pd.concat(frames)
    alld = pd.concat(decomp) if decomp else pd.DataFrame()
    first = pd.concat(first_rows)

    groups = [("all", None), ("ends in the HV's gap", True), ("ends elsewhere", False)]

    def split(df: pd.DataFrame, flag: bool | None) -> pd.DataFrame:
        if flag is None:
            return df
        in_hv = df.gap_lo.astype(str).str.endswith("|HV1")
        return df[in_hv == flag]

    print("\n## Values and margins (margin = best HV-gap value - best other-gap value; + favours the HV's gap)\n")
    for wname in ("first", "first_blink", "window"):
        print(f"\n### {wname}\n")
        print(
            "| group | trials | best_hv @0.1 | best_other @0.1 | margin @0.1 | margin @0.9 | Δmargin | Δbest_hv | Δbest_other |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for gname, flag in groups:
            s = split(allm[allm[wname]], flag)
            n_tr = s.groupby(["run", s.index.get_level_values("trial_id")]).ngroups
            print(
                f"| {gname} | {n_tr} | {q(s.best_hv_lo)} | {q(s.best_other_lo)} | {q(s.margin_lo)} | {q(s.margin_hi)} | "
                f"{q(s.d_margin)} | {q(s.d_best_hv)} | {q(s.d_best_other)} |"
            )
    if not alld.empty:
        print("\n## Decomposition of the HV gap's best-value change (0.9 - 0.1), action = 0.9's best in the HV gap\n")
        for wname in ("first", "window"):
            print(f"\n### {wname}\n")
            print(
                "| group | n | Δbest_hv | ΔE[U_SV] (mixture) | Δ p_j(E[U_HV]-E_nc[U_HV]) | Δ k ξ1 U_trust,1 | "
                "Δ k ξ2 U_trust,2 | argmax switch | HV term @0.9 | feasible set differs | best@0.9 infeasible @0.1 |"
            )
            print("|---|---|---|---|---|---|---|---|---|---|---|")
            for gname, flag in groups:
                s = split(alld[alld[wname]], flag)
                print(
                    f"| {gname} | {len(s)} | {q(s.d_best_hv)} | {q(s.d_e_u_sv)} | {q(s.d_hv_term)} | {q(s.d_trust1)} | "
                    f"{q(s.d_trust2)} | {q(s.switch)} | {q(s.hv_term_hi)} | {int(s.feasible_set_differs.sum())} | "
                    f"{int(s.star_infeasible_lo.sum())} |"
                )

    n_k = sum(x[0] for x in keep_invariance)
    n_kc = sum(x[1] for x in keep_invariance)
    d_k = max(x[2] for x in keep_invariance)
    r_k = max(x[3] for x in keep_invariance)
    print(
        f"\nHV gap keep candidates (feasible, paired): {n_k}; value changed 0.1 -> 0.9: {n_kc}; "
        f"largest |change| {d_k:.2e}; largest |change| not from k xi_2 U_trust,2: {r_k:.2e}"
    )
    if decomp_left:
        dl = pd.concat(decomp_left)
        print("\n## HV gap's lane-change candidates, paired decisions where one is feasible at 0.9\n")
        print(
            f"decisions: {len(dl)} (trials {dl.groupby(['run', dl.index.get_level_values('trial_id')]).ngroups}); "
            f"in the window {int(dl.window.sum())}, at the first decision {int(dl['first'].sum())}"
        )
        print(
            "| group | n | Δbest left | ΔE[U_SV] (mixture) | Δ HV term | Δ k ξ1 U_trust,1 | Δ k ξ2 U_trust,2 | switch | HV term @0.9 | margin @0.1 (all candidates) |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for gname, flag in groups:
            s = split(dl, flag)
            print(
                f"| {gname} | {len(s)} | {q(s.d_best_hv)} | {q(s.d_e_u_sv)} | {q(s.d_hv_term)} | {q(s.d_trust1)} | "
                f"{q(s.d_trust2)} | {q(s.switch)} | {q(s.hv_term_hi)} | {q(s.margin_lo)} |"
            )

        per = dl.groupby(["run", dl.index.get_level_values("trial_id")])
        lag = per.t_s.min() - per.t_blink.first()
        ends = per.gap_lo.first().astype(str)
        for gname, flag in groups[1:]:
            sel = ends.str.endswith("|HV1") == flag
            print(
                f"- {gname}: {int(sel.sum())} trials with a feasible lane change into the HV gap; "
                f"first one {q(lag[sel])} s after the blinker"
            )

    print("\n## Does the first decision's aim set the gap?\n")
    gap_hv = first.gap_lo.astype(str).str.endswith("|HV1")
    aim_hv = first.margin_lo > 0
    print(f"first decision aims at the HV gap (margin > 0) and the trial ends there: {int((aim_hv & gap_hv).sum())}")
    print(f"aims at the HV gap, ends elsewhere: {int((aim_hv & ~gap_hv).sum())}")
    print(f"aims elsewhere, ends in the HV gap: {int((~aim_hv & gap_hv).sum())}")
    print(f"aims elsewhere, ends elsewhere: {int((~aim_hv & ~gap_hv).sum())}")
    wb = allm[allm["window"]]
    per_trial = wb.groupby(["run", wb.index.get_level_values("trial_id")])
    ends_hv = per_trial.gap_lo.first().astype(str).str.endswith("|HV1")
    ever_hv = per_trial.margin_lo.max() > 0
    print(
        f"trials ending elsewhere whose 2 s window ever favours the HV gap: {int((ever_hv & ~ends_hv).sum())} of {int((~ends_hv).sum())}"
    )

    print("\n## What a flip in 20 % of trials needs (base: p_j = 0.1)\n")
    fb = allm[allm["first_blink"]]
    print(
        f"(0.9 - 0.1) * E[U_HV] of the HV gap's best candidate, eq. (1) as printed (p_j u_j): first decision "
        f"{q(0.8 * first.hv_u_fv_lo)}; first with the blinker {q(0.8 * fb.hv_u_fv_lo)}"
    )
    for wname, fr in (("first decision", first), ("first decision with the blinker on", fb)):
        lit = (fr.margin_lo < 0) & (-fr.margin_lo < 0.8 * fr.hv_u_fv_lo)
        print(
            f"- {wname}: a shift of 0.8 E[U_HV] (that candidate's) would overturn {int(lit.sum())} of {len(fr)} trials' aim"
        )
        n = len(fr)
        need_n = math.ceil(FLIP_SHARE * n)
        if need_n == 0:  # no trial has this decision (e.g. no blinker decision on the paired trajectory)
            print(f"- {wname}: no trials")
            continue
        up = np.sort(-fr.margin_lo[fr.margin_lo < 0].to_numpy())
        down = np.sort(fr.margin_lo[fr.margin_lo > 0].to_numpy())
        x_up = up[need_n - 1] if up.size >= need_n else math.inf
        x_down = down[need_n - 1] if down.size >= need_n else math.inf
        print(
            f"- {wname}: {need_n} of {n} trials; raise the HV gap at 0.9 by X = {x_up:.3f} ({up.size} aim elsewhere); "
            f"or lower it at 0.1 by {x_down:.3f} ({down.size} aim at it); +X at 0.9 and -X at 0.1 from today, {np.sort(np.abs(fr.margin_lo))[need_n - 1]:.3f}; "
            f"measured Δmargin {q(fr.d_margin)}"
        )
    n = len(first)
    need_n = math.ceil(FLIP_SHARE * n)
    # Raise the HV gap at 0.9: trials aiming elsewhere at 0.1 flip when the shift exceeds -margin_lo.
    need_up = np.sort(-first.margin_lo[first.margin_lo < 0].to_numpy())
    need_down = np.sort(first.margin_lo[first.margin_lo > 0].to_numpy())
    both = np.sort(np.abs(first.margin_lo.to_numpy()))
    for name, arr in (
        ("raise the HV gap at 0.9 (elsewhere -> HV gap)", need_up),
        ("lower it at 0.1 (HV gap -> elsewhere)", need_down),
    ):
        fin = arr[np.isfinite(arr)]
        x = fin[need_n - 1] if fin.size >= need_n else math.inf
        print(f"- {name}: {arr.size} candidates, {need_n} of {n} needed; shift needed X = {x:.3f} (first decision)")
    print(f"- +X at 0.9 and -X at 0.1 from today (|margin| at the first decision): X = {both[need_n - 1]:.3f}")
    wmin = per_trial.margin_lo.apply(lambda s: s.abs().min())
    wmin = np.sort(wmin.to_numpy())
    if wmin.size >= need_n:
        print(f"- least |margin| over the 2 s window, 20th-percentile trial: {wmin[need_n - 1]:.3f}")
    print(
        f"- measured Δmargin at the first decision: {q(first.d_margin)}; |Δmargin| max {first.d_margin.abs().max():.4f}"
    )
    print(f"- measured Δmargin over the window: {q(wb.d_margin)}; |Δ| max {wb.d_margin.abs().max():.4f}")


if __name__ == "__main__":
    main(sys.argv[1:])
