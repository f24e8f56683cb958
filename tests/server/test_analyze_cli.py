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


def _parts_folder(folder: Path, *, target_of: str, n_trials: int = 160) -> Path:
    """A trials.csv whose trust_latent is a known function of u (``target_of="u"``) or of m (``"m"``) alone."""
    import numpy as np

    from tgld.trust.estimator import combine_evidence

    rng = np.random.default_rng(11)
    m, u = rng.uniform(0.0, 1.0, n_trials), rng.uniform(0.2, 0.95, n_trials)
    target = (u - 0.2) / 0.75 if target_of == "u" else m**2
    folder.mkdir()
    with open(folder / "trials.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "trial_id",
                "final_p_j_raw",
                "final_trust_evidence_mean",
                "final_trust_steadiness",
                "final_trust_updates",
                "trust_latent",
            ]
        )
        for i in range(n_trials):
            raw = float(combine_evidence(m[i], u[i], 4.0))
            w.writerow([i, repr(raw), repr(float(m[i])), repr(float(u[i])), 100, repr(float(target[i]))])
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
    # The shipped choice fits on final_p_j_raw as it is, with the shipped lambda.
    assert main(["calibrate-trust", str(folder), "--target", "trust_latent", "--out", str(out)]) == 0
    assert load_calibration(out).meta.steadiness_weight == 4.0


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
    assert "must be auto, shipped or a finite number >= 0" in capsys.readouterr().err
