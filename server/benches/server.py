"""``tgld bench server``: N concurrent headless sessions over real websockets, timed.

For each N the bench starts ``tgld serve`` (no views) as a child process on
127.0.0.1, a free port and a fresh SQLite file in a temporary folder;
creates N sessions through the admin API; drives each over its own
websocket with a synthetic driver (the held-key set changes every 0.2-0.6 s,
plus the page's 10 Hz heartbeat), for ``seconds``; then stops the server
with SIGINT (so it flushes), and reads the figures from the database it
wrote:

- tick lateness (start minus deadline) p50, p99 and max, and the deadlines
  dropped by the catch-up policy;
- key-to-state latency: from a key change's client timestamp to the start
  of the first tick that applied it (client and server share this host's
  clock), p50 and p99, with the tick period for comparison.

The bench only stops the child it started, by its PID; every wait is
bounded.

With ``--views`` each session draws its viser view to the page's four
view clients (main view and three mirrors); ``--mirror-hz`` runs each N
once per mirror setting (a rate, or ``off``: the main view only), side by
side in one run, and prints their ratios. Besides lateness, the server's
CPU time per session (its process tree, from /proc) is printed: on a shared
machine it is less noisy than a p99.

The synthetic participants are in ``server.benches._server_clients``, the
/proc figures in ``server.benches._proc_stats``. Over 400 lines on purpose:
the child server's start and stop and the figures read back from its
database are one measurement and change together.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.benches._proc_stats import tree_cpu_s, tree_memory
from server.benches._server_clients import MAIN_VIEW_ONLY, VIEW_ROLES, drive, drive_late

logger = logging.getLogger(__name__)

HELP = "N concurrent headless sessions over real websockets: tick lateness and key-to-state latency."

STARTUP_TIMEOUT_S = 60.0
"""Longest wait for the child server to answer /healthz [s]."""
START_PER_SESSION_S = 15.0
"""Added to ``STARTUP_TIMEOUT_S`` per session for the wait until every session drives: N worker
processes warm up side by side on 2 cores (16 of them under load take more than a minute)."""
SHUTDOWN_TIMEOUT_S = 90.0
"""Longest wait for the child to flush and exit after SIGINT [s]."""
MAX_SESSIONS = 64
"""Refuse larger N: this is a 2-core machine."""
MAX_SECONDS = 600.0
"""Refuse longer runs."""


@dataclass(frozen=True, slots=True)
class BenchRow:
    """Figures for one N."""

    n_sessions: int
    session_workers: str
    """``process`` (a worker process per session) or ``thread`` (session threads in the web process)."""
    churn: bool
    """One more session joined halfway through the timed part (``--churn``)."""
    views: bool
    """Each session drew its viser view at the render rate, to four clients that take every message (the page's
    main view and its three mirrors, through the app's token-checked proxy) (``--views``)."""
    view_messages: int
    """Messages the view clients received."""
    rate_hz: float
    seconds: float
    ticks: int
    ticks_per_session_per_s: float
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    missed_deadlines: int
    work_p50_ms: float
    work_p99_ms: float
    key_changes: int
    key_to_state_p50_ms: float
    key_to_state_p99_ms: float
    key_to_state_max_ms: float
    transit_p99_ms: float
    """Client timestamp to server receipt, p99 [ms] (network stack and both processes' scheduling)."""
    recv_to_tick_p99_ms: float
    """Server receipt to the start of the applying tick, p99 [ms] (bounded by one tick plus lateness)."""
    tick_period_ms: float
    inputs_stored: int
    inputs_sent: int
    load_avg_1min: float
    """The machine's 1-minute load average when the run ended (other work skews the figures)."""
    rss_mb: float
    """Resident memory of the server and its worker processes at the end of the timed part [MB]."""
    web_rss_mb: float = float("nan")
    """The web process's resident memory [MB]."""
    web_pss_mb: float = float("nan")
    """The web process's proportional set size (shared pages divided among their sharers) [MB]."""
    worker_rss_mb: float = float("nan")
    """Mean resident memory of a session worker process [MB] (nan with thread workers)."""
    worker_pss_mb: float = float("nan")
    """Mean proportional set size of a session worker process [MB]: what one more session costs."""
    pss_mb: float = float("nan")
    """Proportional set size of the server and its workers [MB]: their real share of the machine's memory."""
    samples_stored: int = 0
    """Sample rows stored (one per vehicle per tick, every trial of the run)."""
    samples_expected: int = 0
    """Ticks x vehicles summed over the trials: (ticks + 1, tick 0 included) x the trial's vehicles."""
    cpu_pct_per_session: float = float("nan")
    """CPU time of the server and its workers during the timed part, per session, in % of one core."""
    mirrors: str = "-"
    """The mirrors of ``--views``: their drawing rate ("10 Hz"), "off" (no mirror clients) or "-" (no views)."""

    @property
    def samples_lost(self) -> int:
        return self.samples_expected - self.samples_stored


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pick_conditions() -> tuple[str, ...]:
    """tgld/baseline when the TGLD controller exists, else the rule-based controller."""
    from tgld.controllers import make_controller
    from tgld.errors import ParameterError

    try:
        make_controller("tgld")
        make_controller("baseline")
    except ParameterError:
        return ("gap_acceptance",)
    return ("tgld", "baseline")


BENCH_ANSWERS: dict[str, dict[str, object]] = {
    "consent": {"agree": True},
    "demographics": {"age_years": 30, "gender": "prefer_not_to_say", "years_licensed": 10, "annual_mileage_km": 10000},
}
"""Answers the bench gives to the pages before the first drive (likert pages get the scale's midpoint)."""


def write_bench_protocol(path: Path, conditions: tuple[str, ...]) -> Path:
    """The default protocol with the bench's conditions: practice on the first, then many trials each."""
    import yaml

    from questionnaires import DEFAULT_PROTOCOL_PATH

    data = yaml.safe_load(DEFAULT_PROTOCOL_PATH.read_text())
    for page in data["sequence"]:
        if page["kind"] == "practice":
            page["condition"] = conditions[0]
    data["blocks"]["conditions"] = list(conditions)
    data["blocks"]["trials_per_condition"] = 50
    data["blocks"]["order"]["scheme"] = "ab_ba" if len(conditions) == 2 else "fixed"
    path.write_text(yaml.safe_dump(data))
    return path


def answer_until_drive(base: str, token: str) -> None:
    """Answer every page of the session up to its first drive, through the participant API."""
    import httpx

    while True:
        r = httpx.get(f"{base}/api/p/{token}/step", timeout=10.0)
        r.raise_for_status()  # a refused step is the server's failure, not a page to answer
        step = r.json()
        if step["kind"] not in ("consent", "questionnaire"):
            return
        ins = step["instrument"]
        answers = dict(BENCH_ANSWERS.get(ins["id"], {}))
        for item in ins["items"]:
            if item["type"] == "likert":
                answers[item["id"]] = ins["scale"]["min"] + (ins["scale"]["points"] - 1) // 2
        r = httpx.post(f"{base}/api/p/{token}/steps/{step['index']}/answers", json={"answers": answers}, timeout=10.0)
        r.raise_for_status()


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _wait_healthy(base: str, proc: subprocess.Popen) -> None:
    import httpx

    t_end = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"the bench server exited early with code {proc.returncode}")
        try:
            if httpx.get(f"{base}/healthz", timeout=1.0).status_code == 200:
                return
        except httpx.TransportError:
            pass  # not listening yet
        time.sleep(0.1)
    raise TimeoutError(f"the bench server did not answer /healthz within {STARTUP_TIMEOUT_S} s")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=SHUTDOWN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        logger.error("bench server %d did not stop after SIGINT; killing it", proc.pid)
        proc.kill()
        proc.wait(timeout=SHUTDOWN_TIMEOUT_S)


@dataclass(frozen=True, slots=True)
class MirrorSetting:
    """The mirrors of a ``--views`` run: drawn at ``rate_hz`` (None: the server's default,
    ``web_ui.view.MIRROR_HZ``), or not opened at all (``on`` False: the page's main view only)."""

    rate_hz: float | None
    on: bool = True

    @property
    def label(self) -> str:
        if not self.on:
            return "off"
        return "default" if self.rate_hz is None else f"{self.rate_hz:g} Hz"


def parse_mirror_settings(text: str) -> tuple[MirrorSetting, ...]:
    """``--mirror-hz``: comma-separated rates [Hz] and/or ``off``, e.g. ``60,10,off``."""
    out = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        if part == "off":
            out.append(MirrorSetting(None, on=False))
            continue
        try:
            rate = float(part)
        except ValueError:
            raise ValueError(f"--mirror-hz takes rates [Hz] and 'off', got {part!r}") from None
        if not 0.0 < rate <= 240.0:
            raise ValueError(f"a mirror rate must be in (0, 240] Hz, got {rate:g}")
        out.append(MirrorSetting(rate))
    if not out:
        raise ValueError("--mirror-hz names no setting")
    return tuple(out)


@dataclass(frozen=True, slots=True)
class SampleCounts:
    """Sample rows of a run: stored, and expected from the trials' own tick counts."""

    stored: int
    expected: int
    """Per trial, (ticks + 1) x the vehicles its samples name (tick 0 is stored at the start)."""


def sample_counts(conn: Any) -> SampleCounts:
    """The sample accounting of the database ``conn`` reads (a SQLAlchemy connection or session).

    ``trials.ticks`` is the trial's last tick, its pull-over included: a server stopped during a
    pull-over must still store it (it once did not, and ``lost`` read negative).
    """
    from sqlalchemy import func, select

    from server.models import Sample, Trial

    per_trial = conn.execute(
        select(Trial.ticks, func.count(Sample.id), func.count(func.distinct(Sample.vid)))
        .join(Sample, Sample.trial_id == Trial.id)
        .group_by(Trial.id)
    ).all()
    return SampleCounts(
        stored=sum(n for _ticks, n, _v in per_trial),
        expected=sum(((ticks or 0) + 1) * vehicles for ticks, _n, vehicles in per_trial),
    )


def bench_one(
    n_sessions: int,
    *,
    seconds: float,
    rate_hz: float,
    workdir: Path,
    conditions: tuple[str, ...] | None = None,
    session_workers: str = "process",
    churn: bool = False,
    views: bool = False,
    mirror: MirrorSetting | None = None,
) -> BenchRow:
    """Run one N and read its figures from the database the server wrote. ``mirror`` (with ``views``):
    the mirrors' rate or none (None: the server's default rate)."""
    import httpx
    from sqlalchemy import create_engine, select

    from server.models import InputMessage, TickTiming, Trial, as_utc

    port = _free_port()
    mirror = mirror or MirrorSetting(None)
    run_name = f"bench_{session_workers}_{n_sessions}" + (f"_{mirror.label.replace(' ', '')}" if views else "")
    db_path = workdir / f"{run_name}.db"
    password = secrets.token_urlsafe(18)
    env = {
        **os.environ,
        "TGLD_DATABASE_URL": f"sqlite:///{db_path}",
        "TGLD_HOST": "127.0.0.1",
        "TGLD_PORT": str(port),
        "TGLD_ADMIN_PASSWORD": password,
        "TGLD_ENABLE_VIEW": "true" if views else "false",
        # No spare workers: a spare started while the others drive would load the CPU being measured.
        "TGLD_WORKER_SPARES": "0",
        "TGLD_SESSION_WORKERS": session_workers,
        "TGLD_SIM_HZ": str(rate_hz),
        "TGLD_PROTOCOL_PATH": str(
            write_bench_protocol(workdir / "bench_protocol.yaml", conditions or _pick_conditions())
        ),
    }
    # The decision and trust rates must divide the sim rate; keep the scenario's 10 Hz where they do.
    if rate_hz % 10.0:
        env["TGLD_DECISION_HZ"] = env["TGLD_TRUST_HZ"] = str(rate_hz)
    if views and mirror.rate_hz is not None:
        env["TGLD_MIRROR_HZ"] = str(mirror.rate_hz)
    view_roles = (VIEW_ROLES if mirror.on else MAIN_VIEW_ONLY) if views else ()
    serve_args = ["serve"] if views else ["serve", "--no-view"]
    cmd = [sys.executable, "-c", f"import sys; from server.cli import main; sys.exit(main({serve_args!r}))"]
    log_path = workdir / f"{run_name}.log"
    base = f"http://127.0.0.1:{port}"
    counters = {"sent": 0}
    with log_path.open("w") as log:
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            _wait_healthy(base, proc)
            tokens = []
            with httpx.Client(base_url=base, timeout=10.0) as admin:  # keeps the login's session cookie
                login = admin.post("/api/auth/login", json={"username": "admin", "password": password})
                login.raise_for_status()
                csrf = {"X-CSRF-Token": login.json()["csrf_token"]}  # server.auth: every POST needs it
                for i in range(n_sessions + (1 if churn else 0)):
                    r = admin.post(
                        "/api/admin/sessions", json={"participant_code": f"B{i:03d}", "study": "bench"}, headers=csrf
                    )
                    r.raise_for_status()
                    tokens.append(r.json()["token"])
                    answer_until_drive(base, tokens[-1])

            start_s = STARTUP_TIMEOUT_S + START_PER_SESSION_S * n_sessions

            cpu: dict[str, float] = {}

            async def drive_all() -> None:
                barrier, started = asyncio.Barrier(n_sessions), asyncio.Event()
                url = f"ws://127.0.0.1:{port}/ws/p/{{}}"
                drivers = [
                    drive(url.format(t), seconds, i, counters, barrier, started, start_s, view_roles)
                    for i, t in enumerate(tokens[:n_sessions])
                ]
                if churn:
                    late = drive_late(
                        url.format(tokens[-1]), seconds, n_sessions, counters, started, start_s, view_roles
                    )
                    drivers.append(late)

                async def cpu_at_start() -> None:
                    await started.wait()
                    cpu["t0_s"], cpu["cpu0_s"] = time.monotonic(), tree_cpu_s(proc.pid)

                timer = asyncio.create_task(cpu_at_start())
                await asyncio.wait_for(asyncio.gather(*drivers), timeout=seconds + 2 * start_s + 30.0)
                cpu["t1_s"], cpu["cpu1_s"] = time.monotonic(), tree_cpu_s(proc.pid)
                timer.cancel()

            asyncio.run(drive_all())
            memory = tree_memory(proc.pid)
            # The session workers by the server's own account (the tree also holds multiprocessing's helpers).
            worker_pids = {w["pid"] for w in httpx.get(f"{base}/healthz", timeout=10.0).json().get("workers", [])}
        finally:
            _stop(proc)

    eng = create_engine(f"sqlite:///{db_path}")
    try:
        with eng.connect() as c:
            timing = c.execute(
                select(
                    TickTiming.lateness_ms,
                    TickTiming.work_ms,
                    TickTiming.missed_deadlines,
                    TickTiming.tick,
                    Trial.started_at,
                ).join(Trial, Trial.id == TickTiming.trial_id)
            ).all()
            inputs = c.execute(
                select(
                    InputMessage.session_id,
                    InputMessage.seq,
                    InputMessage.held,
                    InputMessage.client_ts_ms,
                    InputMessage.recv_unix_ms,
                    InputMessage.applied_unix_ms,
                ).order_by(InputMessage.session_id, InputMessage.seq)
            ).all()
            samples = sample_counts(c)
    finally:
        eng.dispose()
    # Only the ticks of the timed part count: before it, other sessions' workers were still starting;
    # after it, the server shuts down.
    t0_s = counters.get("t_start_unix_ms", 0) / 1e3
    timing = [t for t in timing if t0_s <= as_utc(t.started_at).timestamp() + t.tick / rate_hz < t0_s + seconds]
    lateness = [t.lateness_ms for t in timing]
    work = [t.work_ms for t in timing]
    k2s: list[float] = []
    transit: list[float] = []
    recv_to_tick: list[float] = []
    prev: dict[int, list[str]] = {}
    for row in inputs:
        changed = prev.get(row.session_id) != row.held
        prev[row.session_id] = row.held
        in_window = row.client_ts_ms is not None and t0_s <= row.client_ts_ms / 1e3 < t0_s + seconds
        if changed and in_window and row.applied_unix_ms is not None:
            k2s.append(row.applied_unix_ms - row.client_ts_ms)
            transit.append(row.recv_unix_ms - row.client_ts_ms)
            recv_to_tick.append(row.applied_unix_ms - row.recv_unix_ms)
    return BenchRow(
        n_sessions=n_sessions,
        session_workers=session_workers,
        churn=churn,
        views=views,
        mirrors=mirror.label if views else "-",
        view_messages=counters.get("view_messages", 0),
        rate_hz=rate_hz,
        seconds=seconds,
        ticks=len(timing),
        ticks_per_session_per_s=len(timing) / n_sessions / seconds,
        lateness_p50_ms=_pct(lateness, 50),
        lateness_p99_ms=_pct(lateness, 99),
        lateness_max_ms=max(lateness) if lateness else float("nan"),
        missed_deadlines=sum(t.missed_deadlines for t in timing),
        work_p50_ms=_pct(work, 50),
        work_p99_ms=_pct(work, 99),
        key_changes=len(k2s),
        key_to_state_p50_ms=_pct(k2s, 50),
        key_to_state_p99_ms=_pct(k2s, 99),
        key_to_state_max_ms=max(k2s) if k2s else float("nan"),
        transit_p99_ms=_pct(transit, 99),
        recv_to_tick_p99_ms=_pct(recv_to_tick, 99),
        tick_period_ms=1e3 / rate_hz,
        inputs_stored=len(inputs),
        inputs_sent=counters["sent"],
        load_avg_1min=os.getloadavg()[0],
        rss_mb=sum(m.rss_kb for m in memory) / 1024,
        web_rss_mb=memory[0].rss_kb / 1024 if memory else float("nan"),
        web_pss_mb=memory[0].pss_kb / 1024 if memory else float("nan"),
        worker_rss_mb=_mean_mb([m.rss_kb for m in memory if m.pid in worker_pids]),
        worker_pss_mb=_mean_mb([m.pss_kb for m in memory if m.pid in worker_pids]),
        pss_mb=sum(m.pss_kb for m in memory) / 1024,
        samples_stored=samples.stored,
        samples_expected=samples.expected,
        cpu_pct_per_session=(
            100.0 * (cpu["cpu1_s"] - cpu["cpu0_s"]) / (cpu["t1_s"] - cpu["t0_s"]) / n_sessions
            if "cpu0_s" in cpu and cpu["t1_s"] > cpu["t0_s"]
            else float("nan")
        ),
    )


def _mean_mb(kbs: list[int]) -> float:
    return sum(kbs) / len(kbs) / 1024 if kbs else float("nan")


def run_bench(
    n_sessions_list: tuple[int, ...] = (1, 2, 4, 8),
    seconds: float = 10.0,
    rate_hz: float = 60.0,
    conditions: tuple[str, ...] | None = None,
    session_workers: tuple[str, ...] = ("process", "thread"),
    churn: bool = False,
    views: bool = False,
    mirrors: tuple[MirrorSetting, ...] = (MirrorSetting(None),),
) -> list[BenchRow]:
    """Bench every N with each way of running the session loops (and with ``views``, each mirror setting),
    side by side; print a table; return the rows."""
    if not 0.0 < seconds <= MAX_SECONDS:
        raise ValueError(f"seconds must be in (0, {MAX_SECONDS}], got {seconds}")
    if any(not 1 <= n <= MAX_SESSIONS for n in n_sessions_list):
        raise ValueError(f"every N must be in 1..{MAX_SESSIONS}, got {n_sessions_list}")
    if not session_workers or set(session_workers) - {"process", "thread"}:
        raise ValueError(f"session workers must be process and/or thread, got {session_workers}")
    if not mirrors:
        raise ValueError("name at least one mirror setting")
    rows = []
    with tempfile.TemporaryDirectory(prefix="tgld-bench-") as tmp:
        for n in n_sessions_list:
            for workers in session_workers:
                for mirror in mirrors if views else mirrors[:1]:
                    row = bench_one(
                        n,
                        seconds=seconds,
                        rate_hz=rate_hz,
                        workdir=Path(tmp),
                        conditions=conditions,
                        session_workers=workers,
                        churn=churn,
                        views=views,
                        mirror=mirror,
                    )
                    rows.append(row)
                    _print_row(row, header=len(rows) == 1)
    print("ms throughout; ticks/s per session; k2s = key-to-state (client key change -> first tick applying it),")
    print("  split into =net99 (client -> server receipt) and +tick99 (receipt -> tick); load = 1-min load average;")
    print(
        "  rss = resident memory of the server and its workers; workers: process = one per session, thread = in-process;"
    )
    print("  +1 = --churn: one more session loads and starts its drive halfway through the timed part;")
    print("  +v = --views: every session draws its viser view, to 4 clients (main + 3 mirrors) through the proxy;")
    print("  mirrors = the mirrors' drawing rate of --views (off: the main view's client only);")
    print("  cpu%/s = CPU time of the server and its workers in the timed part per session, % of one core;")
    print("  pss = proportional set size (shared pages split among sharers); wkr = mean per worker process;")
    print("  lost = samples expected (ticks x vehicles per trial) minus stored, target 0")
    by: dict[tuple[int, str], BenchRow] = {}
    for r in rows:  # the first mirror setting of each
        by.setdefault((r.n_sessions, r.session_workers), r)
    for n in n_sessions_list:
        for workers in session_workers:
            _print_mirror_ratios([r for r in rows if r.n_sessions == n and r.session_workers == workers])
    for n in n_sessions_list:
        if (n, "process") in by and (n, "thread") in by:
            t, pr = by[(n, "thread")], by[(n, "process")]
            print(
                f"N={n}: key-to-state p99 thread/process = {t.key_to_state_p99_ms / pr.key_to_state_p99_ms:.2f}x, "
                f"lateness p99 thread/process = {t.lateness_p99_ms / pr.lateness_p99_ms:.2f}x"
            )
    print(
        f"conditions: {', '.join(conditions or _pick_conditions())}; key-to-state target p99 <= "
        f"{1e3 / rate_hz:.1f} ms (one tick) + 10 ms; lateness target p99 <= 5 ms at 8 sessions"
    )
    return rows


def _print_mirror_ratios(rows: list[BenchRow]) -> None:
    """Each mirror setting's lateness p99 and CPU beside the first setting's (rows of one N and one way)."""
    if len(rows) < 2:
        return
    first = rows[0]
    for r in rows[1:]:
        print(
            f"N={r.n_sessions} {r.session_workers}: mirrors {r.mirrors} / {first.mirrors}: lateness p99 "
            f"{r.lateness_p99_ms:.2f} / {first.lateness_p99_ms:.2f} ms = {r.lateness_p99_ms / first.lateness_p99_ms:.2f}x, "
            f"cpu per session {r.cpu_pct_per_session:.1f} / {first.cpu_pct_per_session:.1f} % = "
            f"{r.cpu_pct_per_session / first.cpu_pct_per_session:.2f}x, view messages "
            f"{r.view_messages} / {first.view_messages} (load {r.load_avg_1min:.2f} / {first.load_avg_1min:.2f})"
        )


def _print_row(r: BenchRow, header: bool) -> None:
    if header:
        print(
            f"{'workers':>10} {'N':>3} {'ticks/s':>8} {'late p50':>9} {'p99':>7} {'max':>7} {'missed':>6} {'work p50':>9} "
            f"{'p99':>6} {'k2s n':>6} {'k2s p50':>8} {'p99':>7} {'max':>7} {'=net99':>7} {'+tick99':>7} {'load':>5} {'rss MB':>7} "
            f"{'pss MB':>7} {'web pss':>7} {'wkr pss':>7} {'wkr rss':>7} {'lost':>5} {'mirrors':>8} {'cpu%/s':>6}"
        )
    label = r.session_workers + ("+1" if r.churn else "") + ("+v" if r.views else "")
    print(
        f"{label:>10} {r.n_sessions:>3} {r.ticks_per_session_per_s:>8.1f} {r.lateness_p50_ms:>9.2f} {r.lateness_p99_ms:>7.2f} "
        f"{r.lateness_max_ms:>7.2f} {r.missed_deadlines:>6d} {r.work_p50_ms:>9.2f} {r.work_p99_ms:>6.2f} "
        f"{r.key_changes:>6d} {r.key_to_state_p50_ms:>8.2f} {r.key_to_state_p99_ms:>7.2f} "
        f"{r.key_to_state_max_ms:>7.2f} {r.transit_p99_ms:>7.2f} {r.recv_to_tick_p99_ms:>7.2f} "
        f"{r.load_avg_1min:>5.2f} {r.rss_mb:>7.0f} {r.pss_mb:>7.0f} {r.web_pss_mb:>7.0f} {r.worker_pss_mb:>7.0f} "
        f"{r.worker_rss_mb:>7.0f} {r.samples_lost:>5d} {r.mirrors:>8} {r.cpu_pct_per_session:>6.1f}",
        flush=True,
    )


def register(parser: argparse.ArgumentParser) -> None:
    """Options of ``tgld bench server``."""
    parser.add_argument("--sessions", default="1,2,4,8", help="comma-separated session counts (default 1,2,4,8)")
    parser.add_argument(
        "--seconds", "--duration-s", type=float, default=10.0, help="driving time per count [s] (default 10, max 600)"
    )
    parser.add_argument("--rate-hz", type=float, default=60.0, help="simulation rate [Hz] (default 60)")
    parser.add_argument("--conditions", help="comma-separated SV controllers (default tgld,baseline when available)")
    parser.add_argument(
        "--workers",
        default="process,thread",
        help="comma-separated ways to run the session loops, benched side by side (default process,thread)",
    )
    parser.add_argument(
        "--churn",
        action="store_true",
        help="one more session joins halfway through each run (its load and start while N drive)",
    )
    parser.add_argument(
        "--views",
        action="store_true",
        help="every session draws its viser view at the render rate (four headless clients, main view and mirrors,"
        " take it through the app's proxy)",
    )
    parser.add_argument(
        "--mirror-hz",
        default="",
        help="with --views: comma-separated mirror settings run side by side, each a drawing rate [Hz] or 'off'"
        " (no mirror clients), e.g. 60,10,off (default: the server's rate, web_ui.view.MIRROR_HZ)",
    )
    parser.add_argument("--json", type=Path, help="also write the rows as JSON here")


def run(args: argparse.Namespace) -> int:
    """Run the bench from parsed arguments."""
    counts = tuple(int(x) for x in args.sessions.split(",") if x.strip())
    conditions = tuple(c.strip() for c in args.conditions.split(",")) if args.conditions else None
    workers = tuple(w.strip() for w in args.workers.split(",") if w.strip())
    rows = run_bench(
        counts,
        seconds=args.seconds,
        rate_hz=args.rate_hz,
        conditions=conditions,
        session_workers=workers,
        churn=args.churn,
        views=args.views,
        mirrors=parse_mirror_settings(args.mirror_hz) if args.mirror_hz else (MirrorSetting(None),),
    )
    if args.json is not None:
        args.json.write_text(json.dumps([{**asdict(r), "samples_lost": r.samples_lost} for r in rows], indent=2))
    return 0
