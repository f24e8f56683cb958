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
from tests.server.test_runtime import DT_S, _runtime, _start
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


def test_non_finite_metrics_round_trip_through_json() -> None:
    for v in (math.inf, -math.inf):
        assert trial_metrics.decode_value(trial_metrics.encode_value(v)) == v
    assert math.isnan(trial_metrics.decode_value(trial_metrics.encode_value(math.nan)))
    assert trial_metrics.decode_value(trial_metrics.encode_value("5|4")) == "5|4"
