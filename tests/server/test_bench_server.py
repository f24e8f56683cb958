"""The live-server bench end to end: a real uvicorn child, real websockets, figures read back from its DB."""

from __future__ import annotations

import math

import pytest

from server.benches._proc_stats import tree_cpu_s
from server.benches.server import MirrorSetting, parse_mirror_settings, run_bench, sample_counts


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


def test_a_shutdown_during_the_pull_over_keeps_the_sample_accounting(engine) -> None:
    """The bench's ``lost`` once read -208: a server stopped while a drive pulled over left the trial's
    ``ticks`` at the drive's end, though the pull-over's samples were stored."""
    import dataclasses

    from sqlalchemy import func, select
    from sqlalchemy.orm import Session

    from questionnaires import Step
    from server.clock import FakeClock
    from server.models import Sample, Trial
    from server.runtime.params import RuntimeParams
    from tests.server.helpers import session_runtime
    from tgld.scenario import load_scenario

    steps = [Step(0, "trial", "trial:b1:t1", condition="gap_acceptance", block=1, trial=1), Step(1, "end", "end")]
    clock = FakeClock()
    scenario = dataclasses.replace(load_scenario(), timeout_s=2.0)
    rt, writer = session_runtime(engine, clock, steps=steps, scenario=scenario, params=RuntimeParams())
    rt.connect()
    rt.page_ready()
    rt.run(until_s=3.0)
    assert rt.phase == "pull_over", "the drive ended at 2 s; the HV is still braking at 3 s"
    rt.stop()
    writer.flush()
    with Session(engine) as db:
        counts = sample_counts(db)
        (trial,) = db.scalars(select(Trial)).all()
        last_tick = db.scalar(select(func.max(Sample.tick)))
    assert trial.ticks == last_tick > 2.0 * 60, "the trial's ticks include its pull-over"
    assert counts.expected == counts.stored > 0, "lost = 0"


def test_mirror_settings_parse_rates_and_off_and_refuse_the_rest() -> None:
    assert parse_mirror_settings("60, 10,off") == (
        MirrorSetting(60.0),
        MirrorSetting(10.0),
        MirrorSetting(None, on=False),
    )
    assert [m.label for m in parse_mirror_settings("60,off")] == ["60 Hz", "off"]
    for bad in ("fast", "0", "-5", "500", " , "):
        with pytest.raises(ValueError, match="mirror"):
            parse_mirror_settings(bad)


def test_tree_cpu_counts_this_process_work() -> None:
    import os
    import time

    before = tree_cpu_s(os.getpid())
    t_end = time.process_time() + 0.2
    while time.process_time() < t_end:
        pass  # 0.2 s of CPU work
    assert tree_cpu_s(os.getpid()) - before >= 0.1


@pytest.mark.slow
def test_mirror_settings_run_side_by_side_with_views(capsys) -> None:
    on, off = run_bench(
        (1,),
        seconds=4.0,
        conditions=("gap_acceptance",),
        session_workers=("thread",),
        views=True,
        mirrors=parse_mirror_settings("10,off"),
    )
    assert (on.mirrors, off.mirrors) == ("10 Hz", "off")
    assert on.view_messages > off.view_messages > 60, "the mirrors' clients get messages too"
    assert on.samples_lost == off.samples_lost == 0
    assert on.cpu_pct_per_session > 0.0 and off.cpu_pct_per_session > 0.0
    out = capsys.readouterr().out
    assert "N=1 thread: mirrors off / 10 Hz: lateness p99" in out
