"""The live-server bench end to end: a real uvicorn child, real websockets, figures read back from its DB."""

from __future__ import annotations

import math

import pytest

from server.benches.server import run_bench


@pytest.mark.slow
def test_bench_server_measures_one_session(capsys) -> None:
    proc, thread = run_bench((1,), seconds=3.0, rate_hz=60.0, conditions=("gap_acceptance",))
    assert (proc.session_workers, thread.session_workers) == ("process", "thread")
    for row in (proc, thread):
        _check_row(row)
    assert proc.rss_mb > thread.rss_mb > 0.0, "a worker process adds its own memory"
    assert proc.worker_pss_mb > 0.0 and math.isnan(thread.worker_pss_mb)
    out = capsys.readouterr().out
    assert "conditions: gap_acceptance" in out and "N=1: key-to-state p99 thread/process" in out


def _check_row(row) -> None:
    assert row.n_sessions == 1
    assert 50.0 <= row.ticks_per_session_per_s <= 62.0, "about 60 ticks per simulated second"
    assert row.inputs_stored == row.inputs_sent > 20, "every message sent was stored"
    assert row.samples_expected > 0 and row.samples_lost == 0, "stored samples = ticks x vehicles"
    assert row.key_changes > 0 and not math.isnan(row.key_to_state_p50_ms)
    assert 0.0 <= row.recv_to_tick_p99_ms <= row.tick_period_ms + max(row.lateness_max_ms, 0.0) + 1.0


def test_bench_refuses_unbounded_runs() -> None:
    with pytest.raises(ValueError, match="seconds"):
        run_bench((1,), seconds=10_000.0)
    with pytest.raises(ValueError, match="N"):
        run_bench((0,), seconds=1.0)
    with pytest.raises(ValueError, match="process and/or thread"):
        run_bench((1,), seconds=1.0, session_workers=("fork",))


@pytest.mark.slow
def test_bench_churn_adds_a_session_halfway_and_views_draw() -> None:
    (row,) = run_bench(
        (1,),
        seconds=4.0,
        rate_hz=60.0,
        conditions=("gap_acceptance",),
        session_workers=("thread",),
        churn=True,
        views=True,
    )
    assert row.churn and row.views
    assert row.view_messages > 60, "the headless viser clients got the scene as it moved"
    # The late session's ticks land in the timed part too: more than one session's worth per second.
    assert row.ticks_per_session_per_s > 70.0, row
