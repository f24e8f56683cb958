"""Metrics of live trials: stored when the trial ends (runtime on a fake clock), recomputed for older trials."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from server import trial_metrics
from server.clock import FakeClock
from server.models import EventRow, Sample, Trial, TrialMetricsRow
from tests.server.helpers import session_runtime
from tests.server.test_runtime import DT_S, TWO_DRIVES, _runtime, _start
from tgld.metrics import TrialMetrics
from tgld.scenario import load_scenario


def _two_live_trials(engine) -> None:
    scenario = dataclasses.replace(load_scenario(), timeout_s=3.0)
    clock = FakeClock()
    rt, writer = _runtime(engine, clock, scenario=scenario)
    _start(rt)
    rt.run(until_s=3.0 + 0.5 * DT_S)
    assert rt.phase == "pull_over"
    rt.run(until_s=30.0)
    assert rt.request_next()
    rt.page_ready()
    rt.run(until_s=clock.now() + 30.0)
    assert rt.phase == "done"
    writer.flush()


def test_a_live_trial_gets_its_metrics_when_it_ends(engine) -> None:
    _two_live_trials(engine)
    with Session(engine) as db:
        trials = db.scalars(select(Trial).order_by(Trial.index)).all()
        assert len(trials) == 2
        for t in trials:
            row = db.get(TrialMetricsRow, t.id)
            assert row is not None, "stored by the trial-end hook, without a recompute"
            assert set(row.metrics) == {f.name for f in dataclasses.fields(TrialMetrics)}
            end = db.scalar(select(EventRow.tick).where(EventRow.trial_id == t.id, EventRow.kind == "end"))
            assert row.end_tick == end, "the metrics stop at the drive's end"
            assert t.ticks > end, "the pull-over ran on after it and is not counted"
            m = trial_metrics.metric_values(row.metrics)
            hv = db.execute(
                select(Sample.t_s, Sample.speed_mps)
                .where(Sample.trial_id == t.id, Sample.role == "hv", Sample.tick <= end)
                .order_by(Sample.tick)
            ).all()
            t_s = np.array([r[0] for r in hv])
            v = np.array([r[1] for r in hv])
            inside = (t_s >= m["window_start_s"] - 1e-9) & (t_s <= m["window_end_s"] + 1e-9)
            assert m["avg_speed_hv_mps"] == pytest.approx(float(v[inside].mean()))
            assert m["window_end_s"] == pytest.approx(end * DT_S)
            assert m["collision"] is False
            assert row.final_p_j == pytest.approx(0.5), "constant trust"


def test_a_live_trial_with_the_online_estimator_stores_the_parts_of_its_raw_p_j(engine) -> None:
    """m and u of the final raw p_j reach trial_metrics from the stored decisions, and give it back."""
    from tgld.trust import load_default_estimator
    from tgld.trust.estimator import combine_evidence

    scenario = dataclasses.replace(load_scenario(), timeout_s=9.0)  # the blinker is on from about 4.3 s
    clock = FakeClock()
    rt, writer = session_runtime(
        engine, clock, steps=TWO_DRIVES[:1] + TWO_DRIVES[2:], scenario=scenario, trust_factory=load_default_estimator
    )
    _start(rt)
    rt.run(until_s=9.0 + 0.5 * DT_S)
    assert rt.phase == "pull_over"
    writer.flush()
    lam = load_default_estimator(0.5).config.steadiness_weight
    with Session(engine) as db:
        (row,) = db.scalars(select(TrialMetricsRow)).all()
    assert row.final_trust_updates is not None and row.final_trust_updates > 0, "the interaction was reached"
    m, u = row.final_trust_evidence_mean, row.final_trust_steadiness
    assert m is not None and u is not None and 0.0 <= m <= 1.0 and 0.0 <= u <= 1.0
    assert row.final_p_j_raw == pytest.approx(float(combine_evidence(m, u, lam)), abs=1e-12)


def test_a_live_trial_with_constant_trust_records_no_parts(engine) -> None:
    _two_live_trials(engine)
    with Session(engine) as db:
        for row in db.scalars(select(TrialMetricsRow)):
            assert (row.final_trust_evidence_mean, row.final_trust_steadiness, row.final_trust_updates) == (
                None,
                None,
                None,
            )


def test_recompute_fills_trials_stored_before_and_replaces_stale_rows(engine) -> None:
    _two_live_trials(engine)
    with Session(engine) as db:
        first = db.scalars(select(TrialMetricsRow)).all()
        before = {r.trial_id: dict(r.metrics) for r in first}
        db.execute(delete(TrialMetricsRow))
        db.commit()
    report = trial_metrics.recompute(engine, dataclasses.replace(load_scenario(), timeout_s=3.0), only_missing=True)
    assert report.computed == 2 and report.failed == ()
    with Session(engine) as db:
        after = {r.trial_id: dict(r.metrics) for r in db.scalars(select(TrialMetricsRow))}
    assert after == before, "a recompute from the stored rows gives what the trial-end hook stored"
    assert trial_metrics.recompute(engine, load_scenario(), only_missing=True).computed == 0
    assert trial_metrics.recompute(engine, load_scenario(), study="no-such-study").computed == 0


def test_rows_stored_before_the_lane_change_window_are_not_read_as_it(engine) -> None:
    """A metrics row of the old code held the blinker-window minima under the headline names: the
    export moves them to the ``_from_blinker`` columns, leaves the lane-change minima empty (not
    available), the analysis says so, and a recompute from the stored ticks fills them."""
    from server.analysis_source import database_trials
    from server.models import Study
    from tgld.analysis import prepare_trials

    _two_live_trials(engine)
    new = {f.name for f in dataclasses.fields(TrialMetrics)} - {
        "min_thw_from_blinker_s",
        "min_distance_from_blinker_m",
        "lane_change_start_s",
        "lane_change_end_s",
    }
    with Session(engine) as db:
        rows = db.scalars(select(TrialMetricsRow)).all()
        current = {r.trial_id: trial_metrics.metric_values(r.metrics) for r in rows}
        for r in rows:  # what the old code stored: its headline minima were the blinker-window ones
            old = {k: v for k, v in r.metrics.items() if k in new}
            old["min_thw_s"] = r.metrics["min_thw_from_blinker_s"]
            old["min_distance_m"] = r.metrics["min_distance_from_blinker_m"]
            r.metrics = old
        db.commit()
        study = db.scalar(select(Study.name))
    assert trial_metrics.stale_window_count(engine) == 2
    rows_db = database_trials(engine, study)
    assert len(rows_db) == 2
    for row in rows_db:
        assert row["min_thw_s"] is None and row["min_distance_m"] is None, "not available, never the old value"
        was = current[row["trial_id"]]
        assert row["min_distance_from_blinker_m"] == was["min_distance_from_blinker_m"]
        assert row["min_thw_from_blinker_s"] == was["min_thw_from_blinker_s"]
    prepared = prepare_trials(
        [*rows_db, *({**r, "controller": "tgld" if r["controller"] != "tgld" else "baseline"} for r in rows_db)],
        source="db",
    )
    assert any("no lane-change safety minima" in n and "--recompute-metrics" in n for n in prepared.notes)
    report = trial_metrics.recompute(engine, dataclasses.replace(load_scenario(), timeout_s=3.0))
    assert report.computed == 2 and trial_metrics.stale_window_count(engine) == 0
    with Session(engine) as db:
        after = {r.trial_id: trial_metrics.metric_values(r.metrics) for r in db.scalars(select(TrialMetricsRow))}
    enc = trial_metrics.encode_value
    assert {t: {k: enc(v) for k, v in m.items()} for t, m in after.items()} == {
        t: {k: enc(v) for k, v in m.items()} for t, m in current.items()
    }


def test_non_finite_metrics_round_trip_through_json() -> None:
    for v in (math.inf, -math.inf):
        assert trial_metrics.decode_value(trial_metrics.encode_value(v)) == v
    assert math.isnan(trial_metrics.decode_value(trial_metrics.encode_value(math.nan)))
    assert trial_metrics.decode_value(trial_metrics.encode_value("5|4")) == "5|4"
