"""``metrics_from_samples``: a trial's stored samples (every tick) give exactly the metrics ``run_trial`` gave."""

from __future__ import annotations

import math

import pytest

from tgld.drivers import make_driver
from tgld.episode import SAMPLE_COLUMNS
from tgld.sample_metrics import StoredDecision, StoredEvent, metrics_from_samples
from tgld.scenario import load_scenario
from tgld.study import make_participants, run_trial, trial_seed


def _same(a: object, b: object) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("controller", ["tgld", "baseline", "gap_acceptance"])
def test_stored_samples_give_the_simulated_metrics(controller: str) -> None:
    sc = load_scenario()
    dt = sc.rates.dt_s
    participants = make_participants(4, 3)
    merged = 0
    for p in participants:
        res = run_trial(sc, controller, make_driver(p.gamma, p.trust), trial_seed(3, p.index, 0), sample_every=1)
        cols = {c: [r[c] for r in res.samples] for c in SAMPLE_COLUMNS}
        events = [StoredEvent(round(e.t_s / dt), e.t_s, e.kind, e.vid) for e in res.events]
        first: dict[int, StoredDecision] = {}
        for r in res.decisions:
            first.setdefault(r["tick"], StoredDecision(r["tick"], r["p_j"], None))
        got = metrics_from_samples(
            cols,
            events,
            list(first.values()),
            lengths_m={v.vid: v.length_m for v in sc.vehicles},
            lane_center_y_m=sc.road.lane_center_y_m,
            merge_start_m=sc.road.merge_start_m,
        )
        want = res.metrics.as_row()
        for k, v in got.metrics.as_row().items():
            assert _same(v, want[k]), (controller, p.index, k, v, want[k])
        merged += got.metrics.merge_completed
        # Constant trust: every decision's p_j is the estimator's p_j at the merge.
        assert got.final_p_j == pytest.approx(res.final_p_j)
        assert math.isnan(got.final_p_j_raw)
        assert not got.final_trust_evidence.recorded and not res.final_trust_evidence.recorded
        assert got.end_tick == res.ticks
    assert merged > 0, "some trials merge, so the gap taken and the merge facts are compared too"


def test_samples_after_the_end_tick_do_not_count() -> None:
    sc = load_scenario()
    p = make_participants(1, 0)[0]
    res = run_trial(sc, "baseline", make_driver(p.gamma, p.trust), trial_seed(0, 0, 0), sample_every=1)
    cols = {c: [r[c] for r in res.samples] for c in SAMPLE_COLUMNS}
    cut = res.ticks // 2
    kw = {
        "lengths_m": {v.vid: v.length_m for v in sc.vehicles},
        "lane_center_y_m": sc.road.lane_center_y_m,
        "merge_start_m": sc.road.merge_start_m,
    }
    half = metrics_from_samples(cols, [], [], end_tick=cut, **kw)
    assert half.end_tick == cut
    assert half.metrics.window_end_s == pytest.approx(cut * sc.rates.dt_s)
    with pytest.raises(ValueError, match="no SV"):
        metrics_from_samples(
            {c: [v for v, role in zip(cols[c], cols["role"], strict=True) if role != "sv"] for c in cols}, [], [], **kw
        )
