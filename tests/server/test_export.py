"""The export as a researcher loads it: one trials schema with simulate, tidy cells, no formulas, zip, filters."""

from __future__ import annotations

import csv
import datetime as dt
import io
import math
import zipfile
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from sqlalchemy import Engine, insert, select, update
from sqlalchemy.orm import Session

from questionnaires import load_protocol
from server import crud, export, study
from server.db import make_sessionmaker, session_scope
from server.models import (
    Decision,
    EventRow,
    InputMessage,
    Participant,
    Response,
    Sample,
    SessionRow,
    Study,
    TickTiming,
    Trial,
    TrialMetricsRow,
)
from server.tidy import FORMULA_PREFIXES, guard_text, iso_utc, split_action, split_quantity, tidy_decision_row
from server.trial_metrics import METRIC_FIELDS, encode_value
from tests.server.test_api import AUTH, _new_session

EVIL = ('=HYPERLINK("http://x","y")', "+1+1", "-2+3", "@SUM(A1)", "\tx", "\rx")


def _session(db: Session, code: str, study_name: str) -> SessionRow:
    return study.create_session(
        db=db, participant_code=code, study_name=study_name, protocol=load_protocol(), default_gamma=0.5
    )


def _trial(conn, tid: str, sid: int, *, seed: int = 2**62 + 7, evil: str = "") -> None:
    t0 = dt.datetime(2026, 12, 1, 9, 30, tzinfo=dt.UTC)
    conn.execute(
        insert(Trial).values(
            id=tid,
            session_id=sid,
            index=1,
            condition="tgld",
            controller="tgld",
            gamma=0.3,
            trust_model="constant",
            seed=seed,
            status="completed",
            end_reason=evil or "merged",
            started_at=t0,
            ended_at=t0 + dt.timedelta(seconds=30),
            sim_hz=60.0,
            ticks=3,
            kind="trial",
            block=1,
            trial_in_block=2,
            step_index=5,
            step_key="trial:b1:t2",
            attempt=1,
            gamma_source="scale",
            style_label="defensive",
            trust_score_normalised=0.8,
            trust_group="high",
        )
    )
    for tick in range(2):
        for vid, role in (("SV", "sv"), ("HV", "hv"), (evil or "AV1", "av")):
            conn.execute(
                insert(Sample).values(
                    trial_id=tid,
                    tick=tick,
                    t_s=tick / 60,
                    vid=vid,
                    role=role,
                    x_m=10.0 * tick,
                    y_m=-1.75,
                    speed_mps=20.0,
                    accel_mps2=-0.5,
                    jerk_mps3=-1.0,
                    heading_rad=0.0,
                    lane=1,
                    target_lane=1,
                    blinker=0,
                )
            )
    conn.execute(
        insert(EventRow).values(
            trial_id=tid, tick=1, t_s=1 / 60, kind="end", vid=None, detail=evil or "merged", unix_ms=1.0
        )
    )
    conn.execute(insert(TickTiming).values(trial_id=tid, tick=1, lateness_ms=-0.2, work_ms=1.0, missed_deadlines=0))
    conn.execute(
        insert(Decision).values(
            trial_id=tid,
            tick=1,
            t_s=1 / 60,
            p_j=0.5,
            gamma=0.3,
            controller="tgld",
            chosen_action="a=+1.0,c=left",
            chosen_gap="HV|AV1",
            accel_mps2=1.0,
            lane_change=True,
            blinker=1,
            override=evil,
            rows=[
                ["", "", "p_fv_a=-1.0", 0.25],
                ["", "", "p_fv_a=+1.0", 0.75],
                ["", "", "p_j_raw", 0.61],
                ["", "", "trust_evidence_mean", 0.25],
                ["", "", "trust_steadiness", 0.7],
                ["", "", "trust_updates", 40.0],
                ["a=+0.0,c=keep", "HV|AV1", "u_total", 1.5],
                ["a=-1.0,c=keep", evil or "HV|AV1", "u_total", None],
            ],
        )
    )
    conn.execute(
        insert(Decision).values(
            trial_id=tid,
            tick=2,
            t_s=2 / 60,
            p_j=0.5,
            gamma=0.3,
            controller="tgld",
            chosen_action="follow",
            chosen_gap="",
            accel_mps2=0.0,
            lane_change=False,
            blinker=0,
            override="",
            rows=[["", "", "", None]],
        )
    )
    conn.execute(
        insert(InputMessage).values(
            session_id=sid,
            trial_id=tid,
            recv_unix_ms=1000.0,
            client_ts_ms=990.0,
            seq=1,
            held=[evil or "ArrowUp"],
            throttle=None,
            brake=None,
            applied_tick=1,
            applied_unix_ms=1001.0,
            raw="{}",
        )
    )
    metrics = {k: encode_value(v) for k, v in {f: 1.0 for f in METRIC_FIELDS}.items()}
    metrics |= {
        "min_thw_s": "inf",
        "merge_time_s": "nan",
        "collision": False,
        "merge_completed": True,
        "gap_taken": evil or "HV|AV1",
    }
    conn.execute(
        insert(TrialMetricsRow).values(
            trial_id=tid,
            metrics=metrics,
            final_p_j=0.5,
            final_p_j_raw=0.61,
            final_trust_evidence_mean=0.25,
            final_trust_steadiness=0.7,
            final_trust_updates=40,
            end_tick=1,
            computed_at=t0,
        )
    )


@pytest.fixture
def dataset(engine: Engine) -> Engine:
    """Three studies: pilot (P001), a demo study, and a legacy study whose name and code are formulas."""
    with session_scope(make_sessionmaker(engine)) as db:
        pilot = _session(db, "P001", "pilot")
        demo = _session(db, "demo", "demo")
        legacy = _session(db, "L001", "legacy")
        db.add(
            Response(
                session_id=pilot.id,
                step_index=2,
                instrument="dbq_aggressive_violations",
                answers={"q1": 3},
                scores={"total": 3.0, "normalised": 0.4, "n_items": 1},
                step_key="dbq",
            )
        )
        db.add(
            Response(
                session_id=legacy.id,
                step_index=1,
                instrument="demographics",
                answers={"free": EVIL[0], "other": EVIL[2]},
                scores={},
                step_key="demographics",
            )
        )
        ids = pilot.id, demo.id, legacy.id
    with engine.begin() as conn:
        # Rows stored before names were checked: a study and a code that are formulas.
        legacy_study = conn.execute(update(Study).where(Study.name == "legacy").values(name=EVIL[0]))
        assert legacy_study.rowcount == 1
        conn.execute(update(Participant).where(Participant.code == "L001").values(code=EVIL[2]))
        _trial(conn, "a" * 32, ids[0])
        _trial(conn, "b" * 32, ids[1])
        _trial(conn, "c" * 32, ids[2], evil=EVIL[3])
    return engine


def _csv(engine: Engine, name: str, f: export.ExportFilter | None = None) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO("".join(export.iter_csv(engine, name, f or export.ExportFilter())))))


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def test_no_exported_text_cell_starts_a_formula_in_any_table_or_format(dataset: Engine, tmp_path: Path) -> None:
    f = export.ExportFilter(include_demo=True)
    export.write_all(dataset, tmp_path, f)
    seen_guarded = set()
    for name in export.table_names():
        with (tmp_path / f"{name}.csv").open(newline="") as fh:
            for row in csv.reader(fh):
                for cell in row:
                    if cell.startswith(FORMULA_PREFIXES):
                        assert _is_number(cell), (name, cell)
                    if cell.startswith("'"):
                        seen_guarded.add(cell[1:])
        table = pq.read_table(tmp_path / f"{name}.parquet")
        for fld in table.schema:
            if str(fld.type) == "string":
                for v in table.column(fld.name).to_pylist():
                    assert v is None or not v.startswith(FORMULA_PREFIXES), (name, fld.name, v)
    assert {EVIL[0], EVIL[2], EVIL[3]} <= seen_guarded, "study, code, and free text all reach the export, guarded"
    assert guard_text("ok") == "ok" and guard_text("-x") == "'-x" and guard_text("") == ""


@pytest.mark.parametrize(
    "field,value",
    [("study", EVIL[0]), ("participant_code", EVIL[2]), ("participant_code", "@x"), ("study", "+s"), ("study", "a b")],
)
def test_study_names_and_codes_that_could_start_a_formula_are_refused(client, field: str, value: str) -> None:
    body = {"participant_code": "P1", "study": "pilot"} | {field: value}
    r = client.post("/api/admin/sessions", json=body, auth=AUTH)
    assert r.status_code == 422, r.text
    assert field in r.text
    with pytest.raises(ValueError, match="starting with a letter or a digit"):
        crud.check_name("study name", value)


def test_trials_use_simulates_names_and_codes_and_add_live_columns(dataset: Engine) -> None:
    rows = _csv(dataset, "trials", export.ExportFilter(study="pilot"))
    assert len(rows) == 1
    r = rows[0]
    assert (r["participant"], r["style"], r["trust_group"], r["group"], r["trial"]) == ("P001", "D", "H", "D-H", "1")
    assert r["seed"] == str(2**62 + 7), "63-bit seeds are exact strings"
    assert r["min_thw_s"] == "inf" and r["merge_time_s"] == "nan" and r["merge_completed"] == "1"
    assert r["final_p_j_raw"] == "0.61" and r["metrics_computed"] == "1"
    assert (r["final_trust_evidence_mean"], r["final_trust_steadiness"], r["final_trust_updates"]) == (
        "0.25",
        "0.7",
        "40",
    )
    assert r["style_score"] == "0.4", "the style scale's normalised score"
    assert r["condition_order"] in ("AB", "BA") and r["study"] == "pilot" and r["demo"] == "0"
    assert r["started_at"] == "2026-12-01T09:30:00.000000Z" and r["ended_at"].endswith("Z")


def test_trials_columns_contain_simulates(tmp_path: Path) -> None:
    from server.cli.commands.simulate import simulate
    from tgld.scenario import load_scenario

    out = tmp_path / "sim"
    simulate(
        load_scenario(),
        out=out,
        participants=2,
        trials_per_condition=1,
        controllers=("baseline",),
        seed=0,
        progress=False,
        trust="constant",
    )
    with (out / "trials.csv").open() as fh:
        sim_rows = list(csv.DictReader(fh))
    sim_cols = set(sim_rows[0])
    live_cols = {c.name for c in export.TRIAL_COLUMNS}
    assert sim_cols - export.SIMULATE_ONLY <= live_cols, sorted(sim_cols - export.SIMULATE_ONLY - live_cols)
    for r in sim_rows:
        assert r["style"] in export.STYLE_CODES.values() and r["trust_group"] in export.TRUST_GROUP_CODES.values()
        assert r["group"] == f"{r['style']}-{r['trust_group']}"
    assert export.write_simulate_dictionary(out) == [], "every simulate column is described"
    with (out / "dictionary.csv").open() as fh:
        d = list(csv.DictReader(fh))
    assert tuple(d[0]) == export.DICTIONARY_COLUMNS
    assert {(x["table"], x["column"]) for x in d} >= {("trials", c) for c in sim_cols}
    assert all(x["type"] in export.TYPES and x["column_description"] for x in d)


def test_timestamps_are_utc_with_z_on_every_table(dataset: Engine) -> None:
    stamps = [c.name for t in export.TABLES.values() for c in t.columns if c.type == "timestamp"]
    assert stamps
    for name, t in export.TABLES.items():
        cols = [c.name for c in t.columns if c.type == "timestamp"]
        for r in _csv(dataset, name, export.ExportFilter(include_demo=True)):
            for c in cols:
                assert r[c] == "" or (r[c].endswith("Z") and "+" not in r[c]), (name, c, r[c])
    naive = dt.datetime(2026, 1, 2, 3, 4, 5)
    assert iso_utc(naive) == iso_utc(naive.replace(tzinfo=dt.UTC)) == "2026-01-02T03:04:05.000000Z"
    assert iso_utc(dt.datetime(2026, 1, 2, 4, 4, 5, tzinfo=dt.timezone(dt.timedelta(hours=1)))).endswith(
        "03:04:05.000000Z"
    )


def test_decisions_are_tidy(dataset: Engine) -> None:
    f = export.ExportFilter(study="pilot")
    decisions = _csv(dataset, "decisions", f)
    assert [(d["chosen_action"], d["chosen_option_accel_mps2"], d["chosen_option_lane"]) for d in decisions] == [
        ("game", "1", "left"),
        ("follow", "", ""),
    ]
    assert decisions[0]["decision_id"] and decisions[0]["lane_change"] == "1"
    values = _csv(dataset, "decision_values", f)
    assert all(v["quantity"] for v in values), "no empty quantity: a decision without quantities has its own row"
    assert len(values) == 8
    parts = {v["quantity"]: v["value"] for v in values if v["quantity"].startswith("trust_")}
    assert parts == {"trust_evidence_mean": "0.25", "trust_steadiness": "0.7", "trust_updates": "40"}
    resp = [
        (v["quantity"], float(v["response_accel_mps2"]), float(v["value"])) for v in values if v["response_accel_mps2"]
    ]
    assert resp == [("p_fv", -1.0, 0.25), ("p_fv", 1.0, 0.75)]
    cand = [
        (v["candidate_action"], float(v["candidate_option_accel_mps2"]), v["candidate_option_lane"])
        for v in values
        if v["candidate_action"]
    ]
    assert cand == [("game", 0.0, "keep"), ("game", -1.0, "keep")]
    assert all("=" not in v["quantity"] and "=" not in v["candidate_action"] for v in values)


def test_split_labels_and_the_simulate_row_function() -> None:
    assert split_action("a=-2.5,c=keep") == ("game", -2.5, "keep") and split_action("merge") == ("merge", None, None)
    assert split_quantity("p_fv_a=+0.0") == ("p_fv", 0.0) and split_quantity("u_total") == ("u_total", None)
    base = {
        "t_s": 0.1,
        "tick": 6,
        "controller": "tgld",
        "p_j": 0.5,
        "gamma": 0.3,
        "chosen_action": "a=+1.0,c=left",
        "chosen_gap": "g",
        "accel_mps2": 1.0,
        "lane_change": 1,
        "blinker": 1,
        "override": "",
        "candidate_action": "",
        "candidate_gap": "",
        "quantity": "p_fv_a=-1.0",
        "value": 0.2,
    }
    row = tidy_decision_row(base)
    assert row is not None and (row["quantity"], row["response_accel_mps2"], row["chosen_action"]) == (
        "p_fv",
        -1.0,
        "game",
    )
    assert tidy_decision_row(base | {"quantity": "", "value": math.nan}) is None


def test_demo_studies_are_flagged_and_left_out_unless_asked(dataset: Engine) -> None:
    default = {r["study"] for r in _csv(dataset, "sessions")}
    assert "demo" not in default and "pilot" in default
    everything = _csv(dataset, "sessions", export.ExportFilter(include_demo=True))
    assert {r["study"]: r["demo"] for r in everything}["demo"] == "1"
    for name in export.TABLES:
        rows = _csv(dataset, name, export.ExportFilter(study="pilot"))
        assert {r["study"] for r in rows} <= {"pilot"}, name
    assert len(_csv(dataset, "samples", export.ExportFilter(study="pilot"))) == 6
    assert len(_csv(dataset, "samples", export.ExportFilter(include_demo=True))) == 18


def test_the_zip_holds_every_table_as_csv_and_parquet_with_the_dictionary(dataset: Engine, tmp_path: Path) -> None:
    path = tmp_path / "pilot.zip"
    export.write_zip(dataset, path, export.ExportFilter(study="pilot"))
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        assert names == {export.README_NAME} | {
            f"{t}.{ext}" for t in export.table_names() for ext in ("csv", "parquet")
        }
        for t in export.table_names():
            n_csv = len(list(csv.DictReader(io.StringIO(zf.read(f"{t}.csv").decode()))))
            table = pq.read_table(io.BytesIO(zf.read(f"{t}.parquet")))
            assert table.num_rows == n_csv, t
            assert table.schema.names == list(export.header(t)), t
        trials = pq.read_table(io.BytesIO(zf.read("trials.parquet"))).to_pylist()
    assert trials[0]["seed"] == str(2**62 + 7) and trials[0]["started_at"].tzinfo is not None
    assert trials[0]["collision"] is False and trials[0]["min_thw_s"] == math.inf


def test_the_zip_route_needs_the_admin_and_knows_the_study(client) -> None:
    _new_session(client, "P7")
    assert client.get("/api/admin/export.zip").status_code == 401
    assert client.get("/api/admin/export.zip?study=nope", auth=AUTH).status_code == 404
    r = client.get("/api/admin/export.zip?study=pilot", auth=AUTH)
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    assert 'filename="pilot-export.zip"' in r.headers["content-disposition"]
    with zipfile.ZipFile(io.BytesIO(r.content)) as zf:
        sessions = list(csv.DictReader(io.StringIO(zf.read("sessions.csv").decode())))
    assert [s["participant"] for s in sessions] == ["P7"]


def test_export_cli_zip_study_and_recompute(
    dataset: Engine, db_url: str, tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    from server.cli import main

    monkeypatch.setenv("TGLD_DATABASE_URL", db_url)
    with Session(dataset) as db:
        db.query(TrialMetricsRow).delete()
        db.commit()
    assert main(["export", "--out", str(tmp_path), "--study", "pilot", "--zip", "--recompute-metrics"]) == 0
    out = capsys.readouterr().out
    # The fixture's trials have three vehicles and two ticks: too little for the metrics, and said so.
    assert "metrics recomputed for" in out and (tmp_path / "pilot-export.zip").exists()
    assert main(["export", "--out", str(tmp_path / "x"), "--study", "nope"]) == 2
    assert "no study 'nope'" in capsys.readouterr().err


def test_export_cli_notes_metrics_stored_before_the_lane_change_window(
    dataset: Engine, db_url: str, tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An old metrics row (no lane_change_start_s key): its headline minima were over the blinker
    window, so the export moves them to the _from_blinker columns, leaves the headline empty, and
    the CLI says how many trials need --recompute-metrics."""
    from server.cli import main

    monkeypatch.setenv("TGLD_DATABASE_URL", db_url)
    with Session(dataset) as db:
        rows = db.scalars(select(TrialMetricsRow)).all()
        new = ("min_thw_from_blinker_s", "min_distance_from_blinker_m", "lane_change_start_s", "lane_change_end_s")
        for row in rows:
            old = {k: v for k, v in row.metrics.items() if k not in new}
            old["min_distance_m"] = 12.5
            row.metrics = old
        db.commit()
    assert main(["export", "--out", str(tmp_path), "--study", "pilot", "--no-parquet"]) == 0
    assert f"{len(rows)} trials' metrics predate the lane-change safety window" in capsys.readouterr().out
    with open(tmp_path / "trials.csv", newline="", encoding="utf-8") as f:
        (r,) = list(csv.DictReader(f))
    assert r["min_distance_m"] == "" and r["min_thw_s"] == "" and r["lane_change_start_s"] == ""
    assert r["min_distance_from_blinker_m"] == "12.5" and r["min_thw_from_blinker_s"] == "inf"
