"""``tgld analyze`` and ``tgld calibrate-trust`` on folders: the files, the same tables for a
simulate folder and a live-shaped one, and one readable line for bad input."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from server.cli import main
from tgld.figures import FIGURES
from tgld.trust.calibration import load_calibration

TABLES = ("outcomes", "groups", "wilcoxon", "trust_vs_reported", "trust_trajectories", "pj_over_time")


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    """A small synthetic study (3 participants x 1 trial x tgld, baseline, gap_acceptance; constant trust)."""
    out = tmp_path_factory.mktemp("sim") / "sim"
    assert (
        main(
            [
                "simulate",
                "--participants",
                "3",
                "--trials-per-condition",
                "1",
                "--seed",
                "5",
                "--out",
                str(out),
                "--controllers",
                "tgld,baseline,gap_acceptance",
                "--no-progress",
                "--trust",
                "constant",
                "--sample-every",
                "30",
            ]
        )
        == 0
    )
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _write(path: Path, rows: list[dict[str, str]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_analyze_a_simulate_folder_writes_every_table_and_figure(sim, capsys) -> None:
    assert main(["analyze", str(sim), "--bootstrap", "100"]) == 0
    out = capsys.readouterr().out
    assert "tgld vs gap_acceptance" in out and "tgld vs baseline" in out
    # The synthetic participants answer the trust checklist (tgld.responses), so reported trust exists.
    assert "trust_score" in out and "no trust_score column" not in out
    a = sim / "analysis"
    for name in TABLES:
        assert (a / f"{name}.csv").stat().st_size > 0, name
    for name in FIGURES:
        assert (a / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"<svg" in (a / f"{name}.svg").read_bytes()[:400]
    summary = json.loads((a / "summary.json").read_text())
    assert summary["pairing"] == "trial" and summary["n_trials"] == 9
    assert {(r["a"], r["b"]) for r in summary["wilcoxon"]} == {("tgld", "baseline"), ("tgld", "gap_acceptance")}
    assert all(r["n_pairs"] + r["n_dropped_nonfinite"] == 3 for r in summary["wilcoxon"])
    assert len(_rows(a / "pj_over_time.csv")) > 9, "p_j at every decision from decisions.csv"


def test_a_live_shaped_folder_gives_the_same_tables_and_columns(sim, tmp_path) -> None:
    # The trials of the simulate folder as the live export writes them: the live-only columns added,
    # questionnaire scores present, the simulate-only columns absent, one practice drive more.
    live = []
    for i, r in enumerate(_rows(sim / "trials.csv")):
        row = {k: v for k, v in r.items() if k not in ("participant_index", "trust_latent", "ticks")}
        row.update(
            study="pilot",
            session_id=r["participant_index"],
            attempt="1",
            status="completed",
            kind="trial",
            started_at=f"2026-01-01T10:{i:02d}:00Z",
            trust_score=r["trust_latent"],
        )
        live.append(row)
    live.append({**live[0], "trial_id": "practice", "kind": "practice", "controller": "gap_acceptance"})
    _write(tmp_path / "export" / "trials.csv", live)
    shutil.copy(sim / "decisions.csv", tmp_path / "export" / "decisions.csv")
    assert main(["analyze", str(sim), "--out", str(tmp_path / "a_sim"), "--no-figures", "--bootstrap", "100"]) == 0
    assert main(["analyze", str(tmp_path / "export"), "--no-figures", "--bootstrap", "100"]) == 0
    for name in TABLES:
        s, e = _rows(tmp_path / "a_sim" / f"{name}.csv"), _rows(tmp_path / "export" / "analysis" / f"{name}.csv")
        assert list(s[0]) == list(e[0]), name
    s = _rows(tmp_path / "a_sim" / "groups.csv")
    e = _rows(tmp_path / "export" / "analysis" / "groups.csv")
    assert s == e, "the same trials give the same group table whichever path they come by"
    w = _rows(tmp_path / "export" / "analysis" / "wilcoxon.csv")
    assert {r["pairing"] for r in w} == {"participant_median"}
    t = [r for r in _rows(tmp_path / "export" / "analysis" / "trust_vs_reported.csv") if r["controller"] == "all"]
    assert t[0]["target"] == "trust_score" and int(t[0]["n"]) == 9


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "give DIR"),
        (["--database-url", "sqlite://"], "needs --study"),
        (["--study", "x"], "--study needs --database-url"),
    ],
)
def test_analyze_argument_errors_are_one_line(args, message, capsys) -> None:
    assert main(["analyze", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_analyze_bad_input_is_one_readable_line(sim, tmp_path, capsys) -> None:
    rows = _rows(sim / "trials.csv")
    cases = {
        "missing": ([{k: v for k, v in r.items() if k != "avg_speed_sv_mps"} for r in rows], "lacks column(s)"),
        "one": ([r for r in rows if r["controller"] == "tgld"], "one condition only"),
        "no_tgld": ([r for r in rows if r["controller"] != "tgld"], "no tgld trials"),
    }
    for name, (data, message) in cases.items():
        _write(tmp_path / name / "trials.csv", data)
        assert main(["analyze", str(tmp_path / name), "--no-figures"]) == 2, name
        err = capsys.readouterr().err
        assert message in err and err.startswith("tgld analyze: error:") and err.count("\n") == 1, err
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "trials.csv").write_text(",".join(rows[0]) + "\n")
    assert main(["analyze", str(tmp_path / "empty")]) == 2
    assert "holds no trials" in capsys.readouterr().err
    assert main(["analyze", str(tmp_path / "nowhere")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_calibrate_trust_writes_the_fit_with_its_metadata(sim, tmp_path, capsys) -> None:
    out = tmp_path / "cal.json"
    # The default target is the questionnaire score, which synthetic participants now give too.
    assert main(["calibrate-trust", str(sim), "--out", str(out)]) == 2
    assert "at least 20 needed" in capsys.readouterr().err
    assert (
        main(["calibrate-trust", str(sim), "--target", "trust_latent", "--raw-column", "final_p_j", "--out", str(out)])
        == 2
    )
    assert "at least 20 needed" in capsys.readouterr().err
    assert (
        main(
            [
                "calibrate-trust",
                str(sim),
                "--target",
                "trust_latent",
                "--raw-column",
                "final_p_j",
                "--n-min",
                "5",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    cal = load_calibration(out)
    assert cal.meta.n == 9 and cal.meta.target == "trust_latent" and str(sim) in cal.meta.source
    assert cal.meta.fitted_at.endswith("Z") and cal.meta.rmse >= 0.0
    assert f"wrote {out}" in capsys.readouterr().out


def _parts_folder(
    folder: Path,
    *,
    target_of: str,
    n_trials: int = 160,
    lam: float | list[float] = 4.0,
    participants: list[str] | None = None,
    updates: list[int] | None = None,
) -> Path:
    """A trials.csv whose trust_latent is a known function of u (``target_of="u"``) or of m (``"m"``) alone,
    its final_p_j_raw the evidence of lambda ``lam`` (one for all trials, or one per trial); with a
    ``participant`` column when ``participants`` names each trial's, and n = ``updates`` (100 by default)."""
    import numpy as np

    from tgld.trust.estimator import evidence_of_trials

    rng = np.random.default_rng(11)
    m, u = rng.uniform(0.0, 1.0, n_trials), rng.uniform(0.2, 0.95, n_trials)
    target = (u - 0.2) / 0.75 if target_of == "u" else m**2
    n = np.array(updates if updates is not None else [100] * n_trials)
    lams = lam if isinstance(lam, list) else [lam] * n_trials
    m, u = np.where(n > 0, m, 0.5), np.where(n > 0, u, 0.5)  # the estimator's parts before any update
    folder.mkdir()
    with open(folder / "trials.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        who = ["participant"] if participants is not None else []
        w.writerow(
            [
                "trial_id",
                *who,
                "final_p_j_raw",
                "final_trust_evidence_mean",
                "final_trust_steadiness",
                "final_trust_updates",
                "trust_latent",
            ]
        )
        for i in range(n_trials):
            raw = float(evidence_of_trials(m[i], u[i], n[i], lams[i]))
            name = [participants[i]] if participants is not None else []
            w.writerow([i, *name, repr(raw), repr(float(m[i])), repr(float(u[i])), int(n[i]), repr(float(target[i]))])
    return folder


def _chosen_lambda(out: str) -> float:
    (line,) = [ln for ln in out.splitlines() if ln.startswith("lambda = ")]
    return float(line.removeprefix("lambda = "))


def test_calibrate_trust_auto_lets_the_data_choose_the_steadiness_weight(tmp_path, capsys) -> None:
    from tgld.trust.evaluate import STEADINESS_WEIGHT_GRID

    chosen = {}
    for target_of in ("u", "m"):
        folder = _parts_folder(tmp_path / target_of, target_of=target_of)
        out = tmp_path / f"cal_{target_of}.json"
        args = ["calibrate-trust", str(folder), "--target", "trust_latent", "--steadiness-weight", "auto"]
        assert main([*args, "--out", str(out)]) == 0
        printed = capsys.readouterr().out
        scored = [ln for ln in printed.splitlines() if ln.strip().startswith("lambda ") and "Spearman rho" in ln]
        assert len(scored) == len(STEADINESS_WEIGHT_GRID), "every grid value scored"
        chosen[target_of] = _chosen_lambda(printed)
        assert load_calibration(out).meta.steadiness_weight == chosen[target_of]
        assert "no participant column: folds by position" in printed and "(by position)" in printed
    assert chosen["u"] > 0.0, "a target of the steadiness needs it"
    assert chosen["m"] < chosen["u"], "a target of eq. (15)'s mean alone needs less of it"


def test_calibrate_trust_with_a_lambda_recomputes_the_evidence_and_the_estimator_runs_with_it(tmp_path, capsys) -> None:
    from tgld.trust import load_default_estimator, make_trust_model

    folder = _parts_folder(tmp_path / "u", target_of="u")
    out = tmp_path / "cal.json"
    args = ["calibrate-trust", str(folder), "--target", "trust_latent", "--steadiness-weight", "0.5"]
    assert main([*args, "--out", str(out)]) == 0
    assert "lambda 0.5" in capsys.readouterr().out
    cal = load_calibration(out)
    assert cal.meta.steadiness_weight == 0.5 and "lambda 0.5" in cal.meta.source
    est = load_default_estimator(0.5, calibration=cal)
    assert est.config.steadiness_weight == 0.5 and est.with_gamma(0.3).config.steadiness_weight == 0.5
    # The shipped calibration keeps the shipped lambda; an explicit config of another lambda stays an error.
    assert load_default_estimator(0.5).config.steadiness_weight == 4.0
    assert make_trust_model("mc_lstm", 0.5).config.steadiness_weight == 4.0
    from tgld.errors import ParameterError
    from tgld.trust import TrustConfig

    with pytest.raises(ParameterError, match="steadiness weight"):
        load_default_estimator(0.5, config=TrustConfig(), calibration=cal)
    # The default (recorded) fits on final_p_j_raw as it is, with the lambda that made it: 4 here.
    assert main(["calibrate-trust", str(folder), "--target", "trust_latent", "--out", str(out)]) == 0
    assert load_calibration(out).meta.steadiness_weight == 4.0
    assert "lambda = 4" in capsys.readouterr().out


def test_calibrate_trust_without_the_parts_is_a_clear_error(sim, tmp_path, capsys) -> None:
    old = tmp_path / "old"
    old.mkdir()
    with open(sim / "trials.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    keep = [c for c in rows[0] if not c.startswith("final_trust_")]
    with open(old / "trials.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, keep, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    base = ["calibrate-trust", "--target", "trust_latent", "--out", str(tmp_path / "c.json")]
    assert main([*base, str(old), "--steadiness-weight", "auto"]) == 2
    err = capsys.readouterr().err
    assert "final_trust_evidence_mean, final_trust_steadiness, final_trust_updates" in err and "older data" in err
    # The sim's trials ran with constant trust: the columns are there, their values are not.
    assert main([*base, str(sim), "--steadiness-weight", "1"]) == 2
    assert "have no final_trust_evidence_mean" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*base, str(sim), "--steadiness-weight", "-1"])
    assert "must be auto, recorded or a finite number >= 0" in capsys.readouterr().err
    # The default records lambda 0 for such data, and says why.
    assert main([*base, str(old), "--n-min", "5"]) == 0
    printed = capsys.readouterr().out
    assert "no trial records final_trust_evidence_mean" in printed and "rounds 4-5" in printed
    assert "lambda = 0" in printed.splitlines()
    assert load_calibration(tmp_path / "c.json").meta.steadiness_weight == 0.0


def test_calibrate_trust_records_the_lambda_that_produced_the_raw_values(tmp_path, capsys) -> None:
    """Data recorded after a refitted calibration of lambda 0.5 was installed: the fit records 0.5, not 4."""
    folder = _parts_folder(tmp_path / "half", target_of="u", lam=0.5)
    out = tmp_path / "cal.json"
    assert main(["calibrate-trust", str(folder), "--target", "trust_latent", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "lambda = 0.5" in printed.splitlines() and "inferred from the parts" in printed
    assert load_calibration(out).meta.steadiness_weight == 0.5
    # shipped, the deprecated alias, behaves the same and says so.
    args = ["calibrate-trust", str(folder), "--target", "trust_latent", "--steadiness-weight", "shipped"]
    assert main([*args, "--out", str(out)]) == 0
    assert "shipped is deprecated" in capsys.readouterr().out
    assert load_calibration(out).meta.steadiness_weight == 0.5
    # final_p_j holds data from before any calibration existed: lambda 0.
    rows = _rows(folder / "trials.csv")
    _write(tmp_path / "early" / "trials.csv", [{**r, "final_p_j": r["final_trust_evidence_mean"]} for r in rows])
    args = ["calibrate-trust", str(tmp_path / "early"), "--target", "trust_latent", "--raw-column", "final_p_j"]
    assert main([*args, "--out", str(out)]) == 0
    assert "lambda = 0" in capsys.readouterr().out.splitlines()
    assert load_calibration(out).meta.steadiness_weight == 0.0


def test_calibrate_trust_of_trials_recorded_with_different_lambdas_is_a_clear_error(tmp_path, capsys) -> None:
    folder = _parts_folder(tmp_path / "mixed", target_of="u", lam=[4.0] * 100 + [0.5] * 60)
    out = tmp_path / "cal.json"
    assert main(["calibrate-trust", str(folder), "--target", "trust_latent", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "recorded with different lambda values: 0.5 (60 trials), 4 (100 trials)" in err, err
    assert "--steadiness-weight auto or a number" in err and err.count("\n") == 1
    assert not out.exists()
    # A number recomputes e from the parts with one lambda, so it fits.
    assert (
        main(
            ["calibrate-trust", str(folder), "--target", "trust_latent", "--steadiness-weight", "1", "--out", str(out)]
        )
        == 0
    )


def test_calibrate_trust_leaves_out_trials_without_interaction(tmp_path, capsys) -> None:
    updates = [0] * 7 + [100] * 153
    folder = _parts_folder(tmp_path / "idle", target_of="u", updates=updates)
    out = tmp_path / "cal.json"
    for mode in ("recorded", "auto", "2"):
        args = ["calibrate-trust", str(folder), "--target", "trust_latent", "--steadiness-weight", mode]
        assert main([*args, "--out", str(out)]) == 0
        printed = capsys.readouterr().out
        assert "left out 7 finished trials with no interaction update" in printed, mode
        assert "fitted on 153 of 160 finished trials" in printed, mode
        assert load_calibration(out).meta.n == 153


def test_calibrate_trust_auto_never_splits_a_participant_across_folds(tmp_path, capsys, monkeypatch) -> None:
    from server.cli.commands import calibrate_trust

    # Four trials per participant in a row: folds by position (i % 2) would put each one on both sides.
    participants = [f"P{i // 4:02d}" for i in range(160)]
    folder = _parts_folder(tmp_path / "live", target_of="u", participants=participants)
    seen = {}
    real = calibrate_trust.choose_steadiness_weight

    def spy(*args, fold_of=None, **kwargs):
        seen["fold_of"] = fold_of
        return real(*args, fold_of=fold_of, **kwargs)

    monkeypatch.setattr(calibrate_trust, "choose_steadiness_weight", spy)
    args = ["calibrate-trust", str(folder), "--target", "trust_latent", "--steadiness-weight", "auto"]
    assert main([*args, "--out", str(tmp_path / "cal.json")]) == 0
    assert "(by participant)" in capsys.readouterr().out
    folds = seen["fold_of"]
    assert folds is not None and sorted(set(folds.tolist())) == [0, 1]
    for p in set(participants):
        assert len({int(f) for f, q in zip(folds, participants, strict=True) if q == p}) == 1, p
    assert 60 <= int((folds == 0).sum()) <= 100, "the participants share the folds"
    # One participant cannot be cross-validated by participant: a clear error.
    one = _parts_folder(tmp_path / "one", target_of="u", participants=["P00"] * 160)
    assert main(["calibrate-trust", str(one), *args[2:], "--out", str(tmp_path / "c1.json")]) == 2
    assert "at least 2 participants, got 1" in capsys.readouterr().err
