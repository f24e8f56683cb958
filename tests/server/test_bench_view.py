"""``tgld bench view``: one real SessionView with headless viser clients, per mirror setting."""

from __future__ import annotations

import pytest

from server.benches.server import parse_mirror_settings
from server.benches.view import measure


def test_the_view_bench_draws_the_mirrors_at_their_rate_and_counts_the_cpu() -> None:
    at_60, at_10, off = measure(parse_mirror_settings("60,10,off"), frames=60)  # 1 s at the 60 Hz render rate
    assert (at_60.mirrors, at_10.mirrors, off.mirrors) == ("60 Hz", "10 Hz", "off")
    assert at_60.client_drawings == 4 * 60, "main view and three mirrors at every update"
    # Each mirror at its first update, then at the start of each 0.1 s slot of world time (t = 1/60 .. 1 s:
    # ten slot starts in its own phase, web_ui.view.MIRROR_PHASES).
    assert at_10.client_drawings == 60 + 3 * (1 + 10), "the mirrors at 10 Hz of world time"
    assert off.client_drawings == 60, "the main view alone"
    assert all(r.cpu_ms_per_update > 0.0 for r in (at_60, at_10, off))
    assert at_60.cpu_pct_at_render_rate == pytest.approx(at_60.cpu_ms_per_update * 6.0)
    # The whole view (render thread plus viser's loop, from /proc in clock ticks of 10 ms) holds the
    # render thread's share: at least most of it, whatever the tick rounding.
    for r in (at_60, at_10, off):
        assert r.view_cpu_ms_per_update >= 0.5 * r.cpu_ms_per_update > 0.0, r


def test_thread_cpu_reads_one_threads_own_time() -> None:
    import threading
    import time

    from server.benches.view import thread_cpu_s

    spun, done = threading.Event(), threading.Event()

    def spin() -> None:
        end = time.thread_time() + 0.3
        while time.thread_time() < end:
            pass
        spun.set()
        done.wait(30.0)

    t = threading.Thread(target=spin)
    t.start()
    assert spun.wait(30.0)
    assert t.native_id is not None
    busy_s = thread_cpu_s(t.native_id)
    done.set()
    t.join()
    assert 0.25 <= busy_s <= 0.5, busy_s  # 0.3 s of its own CPU, in /proc's 10 ms ticks; not this thread's
