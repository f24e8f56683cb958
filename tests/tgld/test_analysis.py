"""The paper's analysis: group summaries, the paired Wilcoxon ablation, the CLI and figures."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from scipy import stats

from server.cli import main
from tgld.analysis import METRICS, analyse, describe, group_summary, paired, paired_wilcoxon, parse_trials


def trial(controller, participant, k, group="D-H", **metrics):
    row = {
        "participant": participant,
        "participant_index": int(participant[1:]),
        "trial": k,
        "controller": controller,
        "group": group,
        "style": group[0],
        "trust_group": group[-1],
        "end_reason": "merged",
        "collision": False,
        "merge_completed": True,
        "merge_time_s": 10.0,
    }
    for m in METRICS:
        row[m] = metrics.get(m, 1.0)
    return row


def test_describe_by_hand_and_inf_handling():
    d = describe([1.0, 2.0, 3.0, 4.0, math.inf])
    assert d["n"] == 5 and d["n_finite"] == 4 and d["n_inf"] == 1
    assert d["median"] == pytest.approx(2.5)
    assert d["q1"] == pytest.approx(1.75) and d["q3"] == pytest.approx(3.25)
    assert d["iqr"] == pytest.approx(1.5)
    assert math.isnan(describe([math.inf])["median"])


def test_group_summary_rows():
    t = [trial("tgld", "S001", 0, "D-H", min_thw_s=2.0), trial("tgld", "S002", 0, "A-L", min_thw_s=4.0)]
    rows = {(r["group"], r["metric"]): r for r in group_summary(t)}
    assert rows[("D-H", "min_thw_s")]["median"] == 2.0
    assert rows[("A-L", "min_thw_s")]["median"] == 4.0
    assert rows[("all", "min_thw_s")]["median"] == 3.0
    assert rows[("D-L", "min_thw_s")]["n"] == 0


def test_pairs_on_participant_and_trial_regardless_of_row_order():
    t = [
        trial("baseline", "S002", 1, avg_speed_sv_mps=5.0),
        trial("tgld", "S001", 0, avg_speed_sv_mps=1.0),
        trial("tgld", "S002", 1, avg_speed_sv_mps=6.0),
        trial("baseline", "S001", 0, avg_speed_sv_mps=2.0),
        trial("tgld", "S003", 0, avg_speed_sv_mps=9.0),  # no partner: not paired
    ]
    a, b, keys = paired(t, "avg_speed_sv_mps", "tgld", "baseline")
    assert keys == [("S001", 0), ("S002", 1)]
    assert list(a) == [1.0, 6.0] and list(b) == [2.0, 5.0]


def test_wilcoxon_matches_scipy_and_drops_nonfinite_pairs():
    rng = np.random.default_rng(0)
    xa = rng.normal(13.0, 1.0, 20)
    xb = xa - rng.normal(0.8, 0.5, 20)
    t = []
    for i in range(20):
        t.append(trial("tgld", f"S{i:03d}", 0, min_thw_s=float(xa[i])))
        t.append(trial("baseline", f"S{i:03d}", 0, min_thw_s=float(xb[i])))
    t.append(trial("tgld", "S999", 0, min_thw_s=math.inf))
    t.append(trial("baseline", "S999", 0, min_thw_s=1.0))
    res = paired_wilcoxon(t, "min_thw_s")
    ref = stats.wilcoxon(xa, xb)
    assert res["n_pairs"] == 20 and res["n_dropped_nonfinite"] == 1
    assert res["p_value"] == pytest.approx(ref.pvalue)
    assert res["statistic"] == pytest.approx(ref.statistic)
    assert res["median_diff"] == pytest.approx(float(np.median(xa - xb)))
    assert res["p_value"] < 0.001


def test_wilcoxon_with_identical_sides_reports_instead_of_failing():
    t = [trial(c, f"S{i:03d}", 0, max_jerk_sv_mps3=2.0) for i in range(5) for c in ("tgld", "baseline")]
    res = paired_wilcoxon(t, "max_jerk_sv_mps3")
    assert math.isnan(res["p_value"]) and res["note"] == "all differences zero"


def test_parse_trials_types_csv_strings():
    row = {k: str(v) for k, v in trial("tgld", "S001", 0).items()}
    row["min_thw_s"] = "inf"
    row["collision"] = "False"
    (t,) = parse_trials([row])
    assert t["min_thw_s"] == math.inf and t["collision"] is False and t["trial"] == 0


def test_analyze_cli_writes_tables_json_and_figures(tmp_path):
    rng = np.random.default_rng(1)
    rows = []
    for i in range(12):
        g = ("D-H", "D-L", "A-H", "A-L")[i % 4]
        for c in ("tgld", "baseline"):
            m = {k: float(rng.uniform(1.0, 15.0)) for k in METRICS}
            if i == 0:
                m["min_thw_s"] = math.inf
            rows.append(trial(c, f"S{i:03d}", 0, g, **m))
    with open(tmp_path / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    assert main(["analyze", str(tmp_path)]) == 0
    out = tmp_path / "analysis"
    for name in ("groups.csv", "outcomes.csv", "wilcoxon.csv", "summary.json"):
        assert (out / name).stat().st_size > 0
    for name in ("fig4_safety.png", "fig5_efficiency.png", "fig6_comfort.png", "fig7_ablation.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_trials"] == 24
    thw = next(r for r in summary["wilcoxon_tgld_vs_baseline"] if r["metric"] == "min_thw_s")
    assert thw["n_pairs"] == 11 and thw["n_dropped_nonfinite"] == 1
    assert analyse(parse_trials(rows))["outcomes"][0]["trials"] == 12


def test_analyze_cli_reports_a_missing_file(tmp_path, capsys):
    assert main(["analyze", str(tmp_path)]) == 2
    assert "cannot read" in capsys.readouterr().err
