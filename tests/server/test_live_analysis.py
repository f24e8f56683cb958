"""End to end: a short live study through the real app and a headless client, exported, analysed.

``tgld analyze`` on the export gives the same tables, with the same columns, as on a simulate
folder; the database path (``--database-url --study``) gives the same numbers as the export path;
the admin analysis routes serve the same tables.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.cli import main
from tests.server.live_study import AUTH, LiveParticipant, run_live_study, study_settings

pytestmark = pytest.mark.slow

PARTICIPANTS = (
    LiveParticipant("P001", "low", ("high", "low")),
    LiveParticipant("P002", "high", ("low", "high")),
    LiveParticipant("P003", "low", ("mid", "high")),
)
TABLES = ("outcomes", "groups", "wilcoxon", "trust_vs_reported", "trust_trajectories", "pj_over_time")


def _read(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="", encoding="utf-8") as f:
        r = csv.DictReader(f)
        return list(r.fieldnames or []), list(r)


@pytest.fixture(scope="module")
def live(tmp_path_factory) -> tuple[Path, str]:
    tmp = tmp_path_factory.mktemp("live")
    db_url = f"sqlite:///{tmp / 'tgld.db'}"
    run_live_study(tmp, db_url, PARTICIPANTS)
    return tmp, db_url


def test_a_live_study_analyses_like_a_simulated_one_on_every_path(live, tmp_path, capsys) -> None:
    tmp, db_url = live
    exp = tmp_path / "export"
    assert main(["export", "--out", str(exp), "--database-url", db_url]) == 0
    assert main(["analyze", str(exp), "--bootstrap", "200"]) == 0
    assert (
        main(
            [
                "analyze",
                "--database-url",
                db_url,
                "--study",
                "pilot",
                "--out",
                str(tmp_path / "db"),
                "--bootstrap",
                "200",
            ]
        )
        == 0
    )
    sim = tmp_path / "sim"
    assert (
        main(
            [
                "simulate",
                "--participants",
                "2",
                "--trials-per-condition",
                "1",
                "--seed",
                "5",
                "--out",
                str(sim),
                "--no-progress",
                "--trust",
                "constant",
            ]
        )
        == 0
    )
    assert main(["analyze", str(sim), "--bootstrap", "200", "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "paired within participants" in out and "paired on (participant, trial)" in out

    # The zip a researcher downloads analyses the same: the export's own files, in one.
    zipped = tmp_path / "pilot.zip"
    assert main(["export", "--out", str(zipped), "--zip", "--database-url", db_url, "--study", "pilot"]) == 0
    assert (
        main(["analyze", str(zipped), "--out", str(tmp_path / "from_zip"), "--no-figures", "--bootstrap", "200"]) == 0
    )
    for name in TABLES:
        live_cols, live_rows = _read(exp / "analysis" / f"{name}.csv")
        sim_cols, sim_rows = _read(sim / "analysis" / f"{name}.csv")
        assert live_cols == sim_cols, name
        assert live_rows and sim_rows, name
        # The database path reads the export's rows: the same numbers, to the last digit.
        assert (exp / "analysis" / f"{name}.csv").read_text() == (tmp_path / "db" / f"{name}.csv").read_text(), name
        assert (exp / "analysis" / f"{name}.csv").read_text() == (tmp_path / "from_zip" / f"{name}.csv").read_text()
    live_summary = json.loads((exp / "analysis" / "summary.json").read_text())
    db_summary = json.loads((tmp_path / "db" / "summary.json").read_text())
    assert {k: v for k, v in live_summary.items() if k != "source"} == {
        k: v for k, v in db_summary.items() if k != "source"
    }
    assert live_summary["pairing"] == "participant_median"
    assert live_summary["n_trials"] == 6 and live_summary["n_left_out"] == 3, "three practice drives left out"
    wil = [r for r in live_summary["wilcoxon"] if r["metric"] == "avg_speed_sv_mps"]
    assert [(r["a"], r["b"], r["n_pairs"] + r["n_dropped_nonfinite"]) for r in wil] == [("tgld", "baseline", 3)]
    traj = _read(exp / "analysis" / "trust_trajectories.csv")[1]
    assert [r["participant"] for r in traj] == ["P001", "P001", "P002", "P002", "P003", "P003"]
    assert [round(float(r["trust_score"]), 2) for r in traj] == [0.81, 0.17, 0.17, 0.81, 0.5, 0.81]
    # calibrate-trust reads the same rows; the constant trust model gives one value (0.5, its raw value
    # too), so a flat map at the mean score.
    cal = tmp_path / "cal.json"
    assert (
        main(
            [
                "calibrate-trust",
                "--database-url",
                db_url,
                "--study",
                "pilot",
                "--n-min",
                "3",
                "--raw-column",
                "final_p_j",
                "--out",
                str(cal),
            ]
        )
        == 0
    )
    from tgld.trust.calibration import load_calibration

    c = load_calibration(cal)
    assert c.meta.n == 6 and c.meta.target == "trust_score" and "pilot" in c.meta.source
    assert c.knots_trust[0] == c.knots_trust[-1] == pytest.approx(sum(float(r["trust_score"]) for r in traj) / 6), (
        "no monotone signal: the mean score"
    )
    for name in ("fig4_safety", "trust_scatter", "pj_over_time"):
        assert (exp / "analysis" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert b"<svg" in (exp / "analysis" / f"{name}.svg").read_bytes()[:400]


def test_the_admin_analysis_routes_serve_the_same_tables(live, tmp_path) -> None:
    tmp, db_url = live
    from server.app import create_app
    from server.clock import FakeClock

    assert (
        main(["analyze", "--database-url", db_url, "--study", "pilot", "--out", str(tmp_path / "db"), "--no-figures"])
        == 0
    )
    settings = study_settings(tmp_path, db_url, timeout_s=4.0, trials_per_condition=1)
    with TestClient(create_app(settings, clock_factory=FakeClock, autostart_runtimes=False)) as c:
        assert c.get("/api/admin/analysis/studies").status_code == 401
        refused = c.get("/admin/analysis", follow_redirects=False)  # a page without a login goes to the login
        assert refused.status_code == 303 and refused.headers["location"].startswith("/login")
        assert c.get("/admin/analysis", auth=AUTH).status_code == 200
        assert c.get("/api/admin/analysis/studies", auth=AUTH).json() == {"studies": ["pilot"]}
        body = c.get("/api/admin/analysis/studies/pilot", auth=AUTH).json()
        assert body["ok"] and body["n_trials"] == 6 and "within participants" in body["pairing"]
        assert "pj_over_time" in body["table_names"] and "pj_over_time" not in body["tables"]
        for name in ("groups", "wilcoxon", "trust_vs_reported", "pj_over_time"):
            r = c.get(f"/api/admin/analysis/studies/pilot/tables/{name}.csv", auth=AUTH)
            assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
            assert r.text == (tmp_path / "db" / f"{name}.csv").read_text(), name
        for fmt, magic in (("png", b"\x89PNG"), ("svg", b"<?xml")):
            r = c.get(f"/api/admin/analysis/studies/pilot/figures/fig5_efficiency.{fmt}", auth=AUTH)
            assert r.status_code == 200 and r.content.startswith(magic), fmt
        r = c.get("/api/admin/analysis/studies/pilot/figures/trust_scatter.csv", auth=AUTH)
        assert r.status_code == 200 and len(list(csv.DictReader(io.StringIO(r.text)))) == 6
        assert c.get("/api/admin/analysis/studies/pilot/figures/nope.png", auth=AUTH).status_code == 404
        assert c.get("/api/admin/analysis/studies/pilot/figures/fig4_safety.gif", auth=AUTH).status_code == 404
        empty = c.get("/api/admin/analysis/studies/nobody", auth=AUTH).json()
        assert not empty["ok"] and "has no trials" in empty["message"]
        r = c.get("/api/admin/analysis/studies/nobody/figures/fig4_safety.png", auth=AUTH)
        assert r.status_code == 422 and "has no trials" in r.json()["detail"]
