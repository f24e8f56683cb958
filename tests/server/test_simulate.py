"""``tgld simulate`` writes the contract's files, the same bytes for the same seed."""

from __future__ import annotations

import csv
import hashlib
import json

import pytest

from server.cli import main


def _digest(d):
    return {
        p.relative_to(d).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(d.rglob("*"))
        if p.is_file()
    }


def test_simulate_twice_with_one_seed_gives_identical_files(tmp_path, capsys):
    args = [
        "simulate",
        "--participants",
        "2",
        "--trials-per-condition",
        "1",
        "--controllers",
        "gap_acceptance",
        "--seed",
        "4",
        "--no-progress",
        "--trust",
        "constant",
    ]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b"), "--jobs", "2"]) == 0
    # The wall time is printed (issue 11's speed target), never written into the folder.
    assert "simulated 2 trials in " in capsys.readouterr().out
    da, db = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert set(da) >= {
        "trials.csv",
        "samples.csv",
        "decisions.csv",
        "events.csv",
        "summary.json",
        "figures/trajectories_trial0.png",
        "figures/speed_by_group.png",
    }
    assert da == db
    rows = list(csv.DictReader(open(tmp_path / "a" / "trials.csv")))
    assert len(rows) == 2 and {r["group"][0] for r in rows} == {"D", "A"}
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["controllers"]["gap_acceptance"]["trials"] == 2


def test_trials_csv_holds_the_parts_of_the_raw_p_j_with_the_online_estimator(tmp_path):
    """m and u of final_p_j_raw are in trials.csv, in [0, 1], and give it back with the estimator's lambda."""
    from tgld.trust import load_default_estimator
    from tgld.trust.estimator import combine_evidence

    args = ["simulate", "--participants", "2", "--trials-per-condition", "1", "--controllers", "gap_acceptance"]
    assert main([*args, "--seed", "5", "--no-progress", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "trials.csv")))
    assert len(rows) == 2
    lam = load_default_estimator(0.5).config.steadiness_weight
    for r in rows:
        m, u, n = (
            float(r["final_trust_evidence_mean"]),
            float(r["final_trust_steadiness"]),
            int(r["final_trust_updates"]),
        )
        assert 0.0 <= m <= 1.0 and 0.0 <= u <= 1.0 and n > 0
        assert float(r["final_p_j_raw"]) == pytest.approx(float(combine_evidence(m, u, lam)), abs=1e-12)
    dictionary = {d["column"] for d in csv.DictReader(open(tmp_path / "dictionary.csv")) if d["table"] == "trials"}
    assert {"final_trust_evidence_mean", "final_trust_steadiness", "final_trust_updates"} <= dictionary


def test_a_different_seed_gives_different_trials(tmp_path):
    base = [
        "simulate",
        "--participants",
        "1",
        "--trials-per-condition",
        "1",
        "--controllers",
        "gap_acceptance",
        "--no-progress",
        "--trust",
        "constant",
    ]
    main([*base, "--seed", "1", "--out", str(tmp_path / "a")])
    main([*base, "--seed", "2", "--out", str(tmp_path / "b")])
    assert (tmp_path / "a" / "trials.csv").read_bytes() != (tmp_path / "b" / "trials.csv").read_bytes()


def test_bad_arguments_are_refused(tmp_path, capsys):
    assert (
        main(
            [
                "simulate",
                "--participants",
                "0",
                "--out",
                str(tmp_path),
                "--controllers",
                "gap_acceptance",
                "--trust",
                "constant",
            ]
        )
        == 2
    )
    assert main(["simulate", "--out", str(tmp_path), "--controllers", "nope"]) == 2
    assert "unknown controller" in capsys.readouterr().err


def test_a_tgld_option_changes_the_model_and_is_recorded(tmp_path, capsys):
    base = [
        "simulate",
        "--participants",
        "3",
        "--trials-per-condition",
        "1",
        "--controllers",
        "tgld",
        "--seed",
        "1400",
        "--no-progress",
        "--trust",
        "constant",
        "--trust-value",
        "0.9",
    ]
    assert main([*base, "--out", str(tmp_path / "shipped")]) == 0
    # Round 4's model (docs/controller.md, "Round 6": the options' old values).
    round4 = ["--tgld-option", "coalition_value=hv_disagreement", "--tgld-option", "hv_coop_on=lane_change"]
    assert main([*base, *round4, "--out", str(tmp_path / "round4")]) == 0
    shipped = json.loads((tmp_path / "shipped" / "summary.json").read_text())
    old = json.loads((tmp_path / "round4" / "summary.json").read_text())
    assert "tgld_options" not in shipped
    assert old["tgld_options"] == {"coalition_value": "hv_disagreement", "hv_coop_on": "lane_change"}
    decisions = [(tmp_path / d / "decisions.csv").read_bytes() for d in ("shipped", "round4")]
    assert decisions[0] != decisions[1]


def test_a_bad_tgld_option_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "x"
    args = ["simulate", "--participants", "1", "--no-progress", "--out", str(out)]
    assert main([*args, "--tgld-option", "coalition_value=bogus"]) == 2
    assert "not one of" in capsys.readouterr().err
    assert not out.exists()
