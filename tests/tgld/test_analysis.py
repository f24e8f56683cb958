"""The paper's analysis: checks of the input, group summaries, both pairings of the Wilcoxon test,
online against reported trust, trajectories and the calibration pairs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from tgld.analysis import (
    METRICS,
    AnalysisInputError,
    BootstrapParams,
    Pairing,
    ablation,
    analyse,
    calibration_evidence,
    describe,
    group_summary,
    online_vs_reported,
    paired,
    paired_wilcoxon,
    pairing_for,
    parse_trials,
    pj_over_time,
    prepare_trials,
    recorded_evidence,
    spearman_ci,
    spearman_rows,
    trust_trajectories,
)


def trial(controller, participant, k, group="D-H", **extra):
    row = {
        "trial_id": f"{participant}-{controller}-{k}",
        "participant": participant,
        "trial": k,
        "controller": controller,
        "group": group,
        "style": group[0],
        "trust_group": group[-1],
        "end_reason": "merged",
        "collision": False,
        "merge_completed": True,
        "merge_time_s": 10.0,
        "lane_change_start_s": 5.0,
    }
    for m in METRICS:
        row[m] = extra.pop(m, 1.0)
    row.update(extra)
    return row


def test_describe_by_hand_and_inf_handling():
    d = describe([1.0, 2.0, 3.0, 4.0, math.inf])
    assert d["n"] == 5 and d["n_finite"] == 4 and d["n_inf"] == 1
    assert d["median"] == pytest.approx(2.5)
    assert d["q1"] == pytest.approx(1.75) and d["q3"] == pytest.approx(3.25)
    assert d["iqr"] == pytest.approx(1.5)
    assert math.isnan(describe([math.inf])["median"])


def test_group_summary_rows_and_normal_groups_only_when_present():
    t = [trial("tgld", "S001", 0, "D-H", min_thw_s=2.0), trial("tgld", "S002", 0, "A-L", min_thw_s=4.0)]
    rows = {(r["group"], r["metric"]): r for r in group_summary(t)}
    assert rows[("D-H", "min_thw_s")]["median"] == 2.0
    assert rows[("A-L", "min_thw_s")]["median"] == 4.0
    assert rows[("all", "min_thw_s")]["median"] == 3.0
    assert rows[("D-L", "min_thw_s")]["n"] == 0
    assert not any(g.startswith("N-") for g, _ in rows)
    t.append(trial("tgld", "S003", 0, "N-H", min_thw_s=9.0))
    rows = {(r["group"], r["metric"]): r for r in group_summary(t)}
    assert rows[("N-H", "min_thw_s")]["median"] == 9.0 and rows[("N-L", "min_thw_s")]["n"] == 0
    assert rows[("all", "min_thw_s")]["n"] == 3


def test_trial_pairing_matches_participant_and_trial_regardless_of_row_order():
    t = [
        trial("baseline", "S002", 1, avg_speed_sv_mps=5.0),
        trial("tgld", "S001", 0, avg_speed_sv_mps=1.0),
        trial("tgld", "S002", 1, avg_speed_sv_mps=6.0),
        trial("baseline", "S001", 0, avg_speed_sv_mps=2.0),
        trial("tgld", "S003", 0, avg_speed_sv_mps=9.0),  # no partner: not paired
    ]
    pv = paired(t, "avg_speed_sv_mps", "tgld", "baseline", Pairing.TRIAL)
    assert pv.keys == ("S001/0", "S002/1") and pv.n_unmatched == 1
    assert list(pv.a) == [1.0, 6.0] and list(pv.b) == [2.0, 5.0]


def test_participant_pairing_takes_each_participants_median_per_condition():
    # S001 drove tgld 3 times and the baseline twice (a repeat); S002 has an inf in one tgld trial.
    t = [
        trial("tgld", "S001", 0, min_thw_s=1.0),
        trial("tgld", "S001", 1, min_thw_s=5.0),
        trial("tgld", "S001", 2, min_thw_s=2.0),
        trial("baseline", "S001", 0, min_thw_s=4.0),
        trial("baseline", "S001", 1, min_thw_s=6.0),
        trial("tgld", "S002", 0, min_thw_s=math.inf),
        trial("tgld", "S002", 1, min_thw_s=3.0),
        trial("baseline", "S002", 0, min_thw_s=1.0),
        trial("baseline", "S003", 0, min_thw_s=1.0),  # one condition only: unmatched
    ]
    pv = paired(t, "min_thw_s", "tgld", "baseline", Pairing.PARTICIPANT_MEDIAN)
    assert pv.keys == ("S001", "S002") and pv.n_unmatched == 1
    assert list(pv.a) == [2.0, 3.0], "medians over the finite values"
    assert list(pv.b) == [5.0, 1.0]
    res = paired_wilcoxon(t, "min_thw_s", pairing=Pairing.PARTICIPANT_MEDIAN)
    assert res["n_pairs"] == 2 and res["pairing"] == "participant_median" and res["n_unmatched"] == 1


def test_pairing_is_chosen_by_the_live_only_column():
    assert pairing_for(["trial_id", "participant", "trust_latent"]) is Pairing.TRIAL
    assert pairing_for(["trial_id", "participant", "session_id"]) is Pairing.PARTICIPANT_MEDIAN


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


def test_ablation_compares_tgld_with_every_other_controller():
    t = [
        trial(c, f"S{i:03d}", 0, min_thw_s=float(i + j))
        for i in range(6)
        for j, c in enumerate(("tgld", "baseline", "static_trust", "tgld_no_reward"))
    ]
    rows = ablation(t, Pairing.TRIAL)
    assert {(r["a"], r["b"]) for r in rows} == {("tgld", b) for b in ("baseline", "static_trust", "tgld_no_reward")}
    assert len(rows) == 3 * len(METRICS)


def test_parse_trials_types_csv_strings_and_database_values():
    row = {k: str(v) for k, v in trial("tgld", "S001", 0).items()}
    row["min_thw_s"] = "inf"
    row["collision"] = "False"
    row["trust_score"] = ""
    (t,) = parse_trials([row])
    assert t["min_thw_s"] == math.inf and t["collision"] is False and t["trial"] == 0
    assert math.isnan(t["trust_score"])
    (d,) = parse_trials([{**trial("tgld", "S001", 0), "trust_score": None, "seed": 2**62 + 1, "collision": True}])
    assert math.isnan(d["trust_score"]) and d["seed"] == str(2**62 + 1) and d["collision"] is True


def two_conditions(n: int = 4) -> list[dict]:
    return [trial(c, f"S{i:03d}", 0) for i in range(n) for c in ("tgld", "baseline")]


def test_rows_from_before_the_lane_change_window_keep_their_minima_under_the_blinker_names():
    """Old trials.csv / exports (no lane_change_start_s) held the blinker-window minima as min_thw_s and
    min_distance_m: they are not read as the lane-change minima (Sec. III-C), and not lost."""
    old = [{k: v for k, v in r.items() if k != "lane_change_start_s"} for r in two_conditions()]
    old[0]["min_distance_m"] = 12.5
    p = prepare_trials(old, source="old.csv")
    t = p.trials[0]
    assert math.isnan(t["min_distance_m"]) and math.isnan(t["min_thw_s"])
    assert t["min_distance_from_blinker_m"] == 12.5 and t["min_thw_from_blinker_s"] == 1.0
    assert any("predates the lane-change safety window" in n for n in p.notes)
    a = analyse(p, np.random.default_rng(0))
    assert any("predates" in n for n in a.notes)
    g = {(r["controller"], r["group"], r["metric"]): r for r in a.group_table}
    assert g[("tgld", "all", "min_distance_from_blinker_m")]["min"] == 1.0
    assert g[("tgld", "all", "min_distance_m")]["n_finite"] == 0
    # A current row keeps its headline minima, and the blinker columns are summarised beside them.
    cur = [{**r, "min_thw_from_blinker_s": 0.5, "min_distance_from_blinker_m": 9.0} for r in two_conditions()]
    p2 = prepare_trials(cur, source="new.csv")
    assert p2.trials[0]["min_distance_m"] == 1.0 and not p2.notes
    g2 = {(r["controller"], r["group"], r["metric"]): r for r in analyse(p2, np.random.default_rng(0)).group_table}
    assert g2[("tgld", "all", "min_distance_from_blinker_m")]["median"] == 9.0


def test_prepare_refuses_bad_input_with_a_readable_message():
    with pytest.raises(AnalysisInputError, match="holds no trials"):
        prepare_trials([], source="x")
    rows = [{k: v for k, v in r.items() if k != "min_thw_s"} for r in two_conditions()]
    with pytest.raises(AnalysisInputError, match="lacks column.*min_thw_s"):
        prepare_trials(rows, source="x")
    rows = [{k: v for k, v in r.items() if k not in ("group", "trust_group")} for r in two_conditions()]
    with pytest.raises(AnalysisInputError, match="group"):
        prepare_trials(rows, source="x")
    with pytest.raises(AnalysisInputError, match="one condition only"):
        prepare_trials([trial("tgld", "S001", 0), trial("tgld", "S002", 0)], source="x")
    with pytest.raises(AnalysisInputError, match="no tgld trials"):
        prepare_trials([trial("baseline", "S001", 0), trial("gap_acceptance", "S001", 0)], source="x")
    rows = [{**r, "status": "interrupted"} for r in two_conditions()]
    with pytest.raises(AnalysisInputError, match="no finished trials"):
        prepare_trials(rows, source="x")


def test_prepare_leaves_out_practice_and_unfinished_drives_and_derives_the_group():
    rows = [{**r, "kind": "trial", "status": "completed", "session_id": "1"} for r in two_conditions()]
    rows.append({**trial("gap_acceptance", "S000", 0), "kind": "practice", "status": "completed", "session_id": "1"})
    rows.append({**trial("tgld", "S000", 1), "kind": "trial", "status": "interrupted", "session_id": "1"})
    for r in rows:
        del r["group"]
    p = prepare_trials(rows, source="x")
    assert p.n_left_out == 2 and len(p.trials) == 8
    assert p.pairing is Pairing.PARTICIPANT_MEDIAN
    assert {t["group"] for t in p.trials} == {"D-H"}


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=3, max_size=30))
def test_vectorised_spearman_equals_scipy(pairs):
    x = np.array([[p[0] for p in pairs]])
    y = np.array([[p[1] for p in pairs]])
    ours = spearman_rows(x, y)[0]
    if np.all(x == x[0, 0]) or np.all(y == y[0, 0]):
        assert np.isnan(ours)
        return
    ref = stats.spearmanr(x[0], y[0]).statistic
    if np.isnan(ref):
        assert np.isnan(ours)
    else:
        assert ours == pytest.approx(ref, abs=1e-9)


def test_spearman_interval_is_seeded_and_brackets_rho():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, 40)
    y = x + rng.normal(0, 0.2, 40)
    a = spearman_ci(x, y, np.random.default_rng(7), BootstrapParams(500))
    b = spearman_ci(x, y, np.random.default_rng(7), BootstrapParams(500))
    assert a == b
    rho, p, lo, hi = a
    assert rho == pytest.approx(stats.spearmanr(x, y).statistic)
    assert lo < rho < hi and 0.5 < rho and p < 0.001
    assert all(math.isnan(v) for v in spearman_ci(x[:2], y[:2], rng, BootstrapParams(10)))


def test_online_vs_reported_per_controller_and_a_note_without_scores():
    t = [trial(c, f"S{i:03d}", 0, final_p_j=i / 10, trust_score=i / 9) for i in range(8) for c in ("tgld", "baseline")]
    rows = {r["controller"]: r for r in online_vs_reported(t, np.random.default_rng(0))}
    assert set(rows) == {"tgld", "baseline", "all"}
    assert rows["all"]["n"] == 16 and rows["tgld"]["rho"] == pytest.approx(1.0)
    (only,) = online_vs_reported([trial("tgld", "S001", 0, final_p_j=0.4)], np.random.default_rng(0))
    assert only["n"] == 0 and "no trust_score column" in only["note"]
    constant = [trial(c, f"S{i:03d}", 0, final_p_j=0.5, trust_score=i / 9) for i in range(5) for c in ("tgld",)]
    assert online_vs_reported(constant, np.random.default_rng(0))[0]["note"] == "one side is constant"


def test_trajectories_follow_the_start_time_and_pj_over_time_keeps_one_point_per_decision():
    t = [
        trial("tgld", "S001", 0, started_at="2026-01-01T10:05:00Z", final_p_j=0.2, trust_score=0.3),
        trial("baseline", "S001", 0, started_at="2026-01-01T10:00:00Z", final_p_j=0.1, trust_score=0.4),
    ]
    traj = trust_trajectories(t)
    assert [(r["seq"], r["controller"]) for r in traj] == [(0, "baseline"), (1, "tgld")]
    decisions = [
        {"trial_id": "S001-tgld-0", "tick": "6", "t_s": "0.1", "p_j": "0.5", "quantity": "a"},
        {"trial_id": "S001-tgld-0", "tick": "6", "t_s": "0.1", "p_j": "0.5", "quantity": "b"},
        {"trial_id": "S001-tgld-0", "tick": "0", "t_s": "0.0", "p_j": "0.4", "quantity": "a"},
        {"trial_id": "other", "tick": "0", "t_s": "0.0", "p_j": "0.9", "quantity": "a"},
    ]
    series = pj_over_time(decisions, traj)
    assert [(r["seq"], r["t_s"], r["p_j"]) for r in series] == [(1, 0.0, 0.4), (1, 0.1, 0.5)]


def test_analyse_makes_every_table_and_says_what_it_could_not_compute():
    t = [
        trial(c, f"S{i:03d}", k, final_p_j=0.1 * i, trust_latent=0.1 * i + 0.01 * k)
        for i in range(5)
        for k in range(2)
        for c in ("tgld", "baseline")
    ]
    a = analyse(prepare_trials(t, source="x"), np.random.default_rng(0), bootstrap=BootstrapParams(50))
    assert set(a.tables()) == {
        "outcomes",
        "groups",
        "wilcoxon",
        "trust_vs_reported",
        "trust_trajectories",
        "pj_over_time",
        "paper_fidelity",
    }
    # The paper's values beside ours (tgld.fidelity), one row per paper value, for the TGLD trials.
    assert a.fidelity and all({"group", "metric", "paper", "median", "within_tolerance"} <= set(r) for r in a.fidelity)
    assert a.pairing is Pairing.TRIAL and a.n_trials == 20
    assert any("no trust_score" in n for n in a.notes) and any("no decisions" in n for n in a.notes)
    latent = [r for r in a.trust_latent if r["controller"] == "all"]
    assert latent and latent[0]["rho"] > 0.9


def test_recorded_evidence_keeps_finished_trials_with_both_values():
    """(Formerly ``calibration_pairs``'s test: ``recorded_evidence`` replaced it in ``tgld calibrate-trust``.)"""
    rows = [
        {"trial_id": "1", "final_p_j_raw": "0.2", "trust_score": "0.4", "kind": "trial", "status": "completed"},
        {"trial_id": "2", "final_p_j_raw": "0.3", "trust_score": "", "kind": "trial", "status": "completed"},
        {"trial_id": "3", "final_p_j_raw": "0.3", "trust_score": "0.5", "kind": "trial", "status": "interrupted"},
        {"trial_id": "4", "final_p_j_raw": "0.3", "trust_score": "0.5", "kind": "practice", "status": "completed"},
    ]
    p = recorded_evidence(rows, source="x")
    assert list(p.raw) == [0.2] and list(p.target) == [0.4] and p.n_trials == 2
    with pytest.raises(AnalysisInputError, match="trust_latent"):
        recorded_evidence([{"trial_id": "1", "final_p_j_raw": 0.1, "trust_latent": 0.2}], source="x")
    with pytest.raises(AnalysisInputError, match="none of its 1 finished"):
        recorded_evidence(rows[1:2], source="x")


def _evidence_rows(lams, *, n_updates=100, seed=3):
    """Finished trials whose final_p_j_raw is e = (m + lambda u) / (1 + lambda) of their parts, one lambda per row."""
    from tgld.trust.estimator import combine_evidence

    rng = np.random.default_rng(seed)
    rows = []
    for i, lam in enumerate(lams):
        m, u = float(rng.uniform(0.0, 0.6)), float(rng.uniform(0.3, 0.95))
        rows.append(
            {
                "trial_id": str(i),
                "participant": f"P{i // 4}",
                "final_p_j_raw": repr(float(combine_evidence(m, u, lam))),
                "final_trust_evidence_mean": repr(m),
                "final_trust_steadiness": repr(u),
                "final_trust_updates": str(n_updates),
                "trust_score": repr(float(rng.uniform())),
            }
        )
    return rows


def test_recorded_evidence_infers_the_lambda_that_made_the_raw_values():
    rec = recorded_evidence(_evidence_rows([0.5] * 30), source="x")
    assert rec.steadiness_weight == 0.5 and rec.raw.size == 30 and rec.n_idle == 0 and rec.note is None
    assert "of 30 of 30 trials" in rec.basis
    assert recorded_evidence(_evidence_rows([0.0] * 10), source="x").steadiness_weight == 0.0
    assert recorded_evidence(_evidence_rows([4.0] * 10), source="x").steadiness_weight == 4.0


def test_recorded_evidence_of_trials_with_different_lambdas_is_a_clear_error():
    with pytest.raises(AnalysisInputError, match=r"different lambda values: 0\.5 \(10 trials\), 4 \(5 trials\)") as e:
        recorded_evidence(_evidence_rows([0.5] * 10 + [4.0] * 5), source="x")
    assert "--steadiness-weight auto or a number" in str(e.value)
    # Trials without parts (recorded by trust rounds 4-5, raw m) count as lambda 0 beside the others.
    rows = _evidence_rows([4.0] * 5)
    rows[0] = {**rows[0], "final_trust_evidence_mean": "", "final_trust_steadiness": "", "final_trust_updates": ""}
    with pytest.raises(AnalysisInputError, match=r"0 \(1 trials\), 4 \(4 trials\); the 1 trials without parts"):
        recorded_evidence(rows, source="x")


def test_recorded_evidence_without_parts_records_lambda_zero_with_a_note():
    rows = [{k: v for k, v in r.items() if not k.startswith("final_trust_")} for r in _evidence_rows([0.0] * 8)]
    rec = recorded_evidence(rows, source="x")
    assert rec.steadiness_weight == 0.0 and rec.raw.size == 8
    assert rec.note is not None and "rounds 4-5" in rec.note and "recording lambda 0" in rec.note
    # Columns present but empty (trials stored before migration 0008, or a constant trust model): the same.
    empty = [{**r, "final_trust_updates": ""} for r in _evidence_rows([0.0] * 8)]
    assert recorded_evidence(empty, source="x").note is not None
    # final_p_j (before any calibration existed) is lambda 0 whatever the parts.
    rec = recorded_evidence(_evidence_rows([4.0] * 8), source="x", raw_column="final_p_j_raw")
    assert rec.steadiness_weight == 4.0
    rows = [{**r, "final_p_j": r["final_trust_evidence_mean"]} for r in _evidence_rows([4.0] * 8)]
    rec = recorded_evidence(rows, source="x", raw_column="final_p_j")
    assert rec.steadiness_weight == 0.0 and rec.note is None and "final_p_j" in rec.basis


def test_recorded_evidence_when_no_trial_tells_lambda():
    # u = e in every trial: e = m means lambda 0; e != m fits no lambda.
    rows = _evidence_rows([0.0] * 6)
    same = [{**r, "final_trust_steadiness": r["final_p_j_raw"]} for r in rows]
    rec = recorded_evidence(same, source="x")
    assert rec.steadiness_weight == 0.0 and "e = m in all 6" in rec.basis
    bad = [{**r, "final_trust_evidence_mean": "0.9"} for r in same]
    with pytest.raises(AnalysisInputError, match="not \\(m \\+ lambda u\\) / \\(1 \\+ lambda\\) of its parts"):
        recorded_evidence(bad, source="x")


def test_trials_without_interaction_are_left_out_of_the_fit_where_n_is_known():
    rows = _evidence_rows([0.5] * 12)
    for r in rows[:3]:
        r.update(final_p_j_raw="0.5", final_trust_evidence_mean="0.5", final_trust_steadiness="0.5")
        r["final_trust_updates"] = "0"
    rec = recorded_evidence(rows, source="x")
    assert rec.n_idle == 3 and rec.raw.size == 9 and rec.n_trials == 12 and rec.steadiness_weight == 0.5
    ev = calibration_evidence(rows, source="x")
    assert ev.n_idle == 3 and ev.n_updates.size == 9 and bool(np.all(ev.n_updates > 0))
    assert ev.participant == tuple(r["participant"] for r in rows[3:])
    # n unknown (no parts): such trials stay.
    bare = [{k: v for k, v in r.items() if not k.startswith("final_trust_")} for r in rows]
    assert recorded_evidence(bare, source="x").raw.size == 12
    with pytest.raises(AnalysisInputError, match="3 have n = 0"):
        calibration_evidence(rows[:3], source="x")
    no_names = [{k: v for k, v in r.items() if k != "participant"} for r in rows]
    assert calibration_evidence(no_names, source="x").participant is None
