"""``tgld bench`` with no name: every benchmark, one after another, into ONE markdown report.

Over 400 lines on purpose: it is one concern, the report (its sections run in turn, their figures
beside their targets, the markdown), and its records and its rendering change together with each section.

Sections: ``sim`` (beside highway-env merge-v0), ``controller``, ``trust``, ``server`` and
``export``, each measured through its module's typed ``measure`` (``run_bench`` for the server),
never by parsing printed output. Every figure stands beside its target and a verdict. The
machine's load (1-minute load average before and after each section, the core count) is in the
report, because this machine may be shared and the latencies are the scheduler's as much as ours.

Choices where the issue is silent: each section's sizes are the defaults of its own ``tgld bench
NAME`` (``ReportSizes``); a failing section is reported as failed and the others still run (the
command then exits 1); the CPU affinity is restored after each section (``sim`` and ``controller``
pin the process to one core, and the server and export children would inherit it); the report's
console output is one line per section, and the HTTP client's per-request log lines are silenced.

This module is the runner, not a benchmark: ``tgld bench``'s sub-command list leaves it out.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import io
import logging
import os
import platform
import re
import subprocess
import sys
import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from server.benches import Figure, at_most

HELP = "Run every benchmark (sim, controller, trust, server, export) into one markdown report."

SECTIONS = ("sim", "controller", "trust", "server", "export")
DEFAULT_OUT = Path("out/bench/report.md")
ANSI_ESCAPE = re.compile(r"\x1b\[[0-9;]*m")
"""Terminal colour codes (gymnasium colours its warnings): not for a markdown file."""
QUIET_LOGGERS = ("httpx", "httpcore", "websockets")
"""Client libraries that log every request at INFO: silenced while the report runs."""


@dataclass(frozen=True, slots=True)
class ReportSizes:
    """How much each section measures: by default what its own ``tgld bench NAME`` does."""

    sim_seconds: float = 5.0
    controller_episodes: int = 12
    controller_repeats: int = 5
    trust_updates: int = 2000
    trust_rho_trials: int = 200
    trust_rmse_trials: int = 100
    trust_style_trials: int = 300
    trust_ablation: bool = True
    server_sessions: tuple[int, ...] = (1, 2, 4, 8)
    server_seconds: float = 10.0
    server_workers: tuple[str, ...] = ("process", "thread")
    export_rows: int = 1_000_000

    @classmethod
    def tiny(cls) -> ReportSizes:
        """A smoke run of every section in well under a minute (figures too small to mean much)."""
        return cls(
            sim_seconds=0.2,
            controller_episodes=1,
            controller_repeats=1,
            trust_updates=40,
            trust_rho_trials=3,
            trust_rmse_trials=1,
            trust_style_trials=3,
            trust_ablation=False,
            server_sessions=(1,),
            server_seconds=1.5,
            server_workers=("thread",),
            export_rows=400,
        )


@dataclass(frozen=True, slots=True)
class Section:
    """One benchmark's part of the report."""

    name: str
    figures: tuple[Figure, ...]
    wall_s: float
    load_before: float
    load_after: float
    detail: str = ""
    """Extra markdown under the figures (a table of every server run, the confusion matrix)."""
    error: str = ""
    """Why the section, or part of it, failed (the figures it did measure are kept)."""


@dataclass(frozen=True, slots=True)
class Report:
    """Every section, and where and when it was measured."""

    started_utc: dt.datetime
    sizes: ReportSizes
    sections: tuple[Section, ...]
    cpu_count: int
    machine: str
    commit: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)
    """Each distinct warning raised while measuring."""

    @property
    def failed(self) -> bool:
        return any(s.error for s in self.sections)

    def all_figures(self) -> tuple[Figure, ...]:
        return tuple(f for s in self.sections for f in s.figures)


# --- the sections ---------------------------------------------------------------------------------------


class SectionFailed(RuntimeError):
    """A section measured nothing; the message says why."""


class PartlyFailed(RuntimeError):
    """A section measured some of its figures: they are kept, beside why the rest failed."""

    def __init__(self, figures: tuple[Figure, ...], detail: str, why: str) -> None:
        super().__init__(why)
        self.figures, self.detail = figures, detail


def describe_error(e: BaseException) -> str:
    """The exception and the innermost frame it was raised in (a bare ``TimeoutError`` says too little)."""
    text = traceback.format_exception_only(type(e), e)[-1].strip()
    frames = traceback.extract_tb(e.__traceback__)
    if frames:
        f = frames[-1]
        text += f" (at {Path(f.filename).name}:{f.lineno} in {f.name})"
    return text


def _sim(sizes: ReportSizes) -> tuple[tuple[Figure, ...], str]:
    from server.benches import sim

    r = sim.measure(sizes.sim_seconds)
    return r.figures(), f"{r.pinning}; {r.seconds:g} s of wall time per figure."


def _controller(sizes: ReportSizes) -> tuple[tuple[Figure, ...], str]:
    from server.benches import controller

    r = controller.measure(sizes.controller_episodes, sizes.controller_repeats)
    return r.figures(), f"{r.pinning}; decisions sampled from {r.episodes} episodes, replayed x{r.repeats}."


def _trust(sizes: ReportSizes) -> tuple[tuple[Figure, ...], str]:
    from server.benches import trust

    r = trust.measure(
        updates=sizes.trust_updates,
        rho_trials=sizes.trust_rho_trials,
        rmse_trials=sizes.trust_rmse_trials,
        style_trials=sizes.trust_style_trials,
        ablation=sizes.trust_ablation,
    )
    detail = ""
    if r.style is not None:
        detail = f"Style classifier, held-out trials {r.style.trials.start}-{r.style.trials.stop - 1}:\n\n```\n{r.style.confusion}\n```"
    return r.figures(), detail


def _server(sizes: ReportSizes) -> tuple[tuple[Figure, ...], str]:
    from server.benches.server import run_bench

    # One run_bench per (N, workers), so that a run that fails (a bounded wait ran out on a busy machine)
    # costs only its own figures; the section then reports the failures beside the runs that completed.
    rows = []
    failures: list[str] = []
    for n in sizes.server_sessions:
        for workers in sizes.server_workers:
            try:
                with contextlib.redirect_stdout(io.StringIO()):  # run_bench prints its own table
                    rows += run_bench((n,), seconds=sizes.server_seconds, session_workers=(workers,))
            except Exception as e:  # noqa: BLE001 - recorded, and the next run goes on
                failures.append(f"{workers}, N={n}: {describe_error(e)}")
    if failures and not rows:
        raise SectionFailed("; ".join(failures))
    figures: list[Figure] = []
    for r in rows:
        label = f"{r.session_workers}, N={r.n_sessions}"
        note = f"load {r.load_avg_1min:.2f}"
        k2s_target = r.tick_period_ms + 10.0
        if r.n_sessions == 8:
            figures.append(at_most(f"tick lateness p99 ({label})", r.lateness_p99_ms, "ms", 5.0, note))
        else:
            figures.append(Figure(f"tick lateness p99 ({label})", r.lateness_p99_ms, "ms", note=note))
        figures.append(at_most(f"key-to-state p99 ({label})", r.key_to_state_p99_ms, "ms", k2s_target))
        figures.append(
            at_most(f"inputs lost ({label})", float(r.inputs_sent - r.inputs_stored), "", 0.0, f"{r.inputs_sent} sent")
        )
        figures.append(Figure(f"resident memory, server + workers ({label})", r.rss_mb, "MB"))
    by = {(r.n_sessions, r.session_workers): r for r in rows}
    for n in sizes.server_sessions:
        t, p = by.get((n, "thread")), by.get((n, "process"))
        if t is not None and p is not None and p.key_to_state_p99_ms > 0:
            figures.append(
                Figure(
                    f"key-to-state p99 ratio thread / process, N={n}",
                    t.key_to_state_p99_ms / p.key_to_state_p99_ms,
                    "x",
                )
            )
    head = "| workers | N | ticks/s/session | lateness p50 / p99 / max ms | missed | k2s p50 / p99 ms | inputs sent / stored | RSS MB | load |"
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        lines.append(
            f"| {r.session_workers} | {r.n_sessions} | {r.ticks_per_session_per_s:.1f} | "
            f"{r.lateness_p50_ms:.2f} / {r.lateness_p99_ms:.2f} / {r.lateness_max_ms:.2f} | {r.missed_deadlines} | "
            f"{r.key_to_state_p50_ms:.2f} / {r.key_to_state_p99_ms:.2f} | {r.inputs_sent} / {r.inputs_stored} | "
            f"{r.rss_mb:.0f} | {r.load_avg_1min:.2f} |"
        )
    detail = (
        f"Every run: {sizes.server_seconds:g} s of synthetic driving over real websockets at 60 Hz, headless, "
        "a fresh `tgld serve` child on SQLite.\n\n" + "\n".join(lines)
    )
    if failures:
        raise PartlyFailed(tuple(figures), detail, "; ".join(failures))
    return tuple(figures), detail


def _export(sizes: ReportSizes) -> tuple[tuple[Figure, ...], str]:
    from server.benches import export

    r = export.measure(sizes.export_rows)
    lines = ["| format | wall s | cpu s | peak RSS MB | of it before | size MB |", "|---|---|---|---|---|---|"]
    for x in r.runs:
        lines.append(
            f"| {x.format} | {x.wall_s:.2f} | {x.cpu_s:.2f} | {x.rss_peak_mb:.0f} | {x.rss_before_mb:.0f} | "
            f"{x.bytes / 2**20:.1f} |"
        )
    return r.figures(), f"{r.rows:,} sample rows, each format in a fresh child process.\n\n" + "\n".join(lines)


RUNNERS: dict[str, Callable[[ReportSizes], tuple[tuple[Figure, ...], str]]] = {
    "sim": _sim,
    "controller": _controller,
    "trust": _trust,
    "server": _server,
    "export": _export,
}


# --- running and writing --------------------------------------------------------------------------------


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def run_report(
    sizes: ReportSizes,
    sections: tuple[str, ...] = SECTIONS,
    progress: Callable[[str], None] = lambda _line: None,
) -> Report:
    """Run each section in turn; a section that raises is recorded as failed and the next one runs."""
    unknown = [s for s in sections if s not in RUNNERS]
    if unknown:
        raise ValueError(f"unknown section(s) {unknown}; choose from {list(SECTIONS)}")
    started = dt.datetime.now(dt.UTC)
    commit = _commit()  # the code measured: read before, not after, the run
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    # Only warnings and errors reach the console while the report runs: the benches' own INFO lines
    # (a request, a session created, a migration) are not figures, and the report carries the figures.
    quiet = {name: logging.getLogger(name).level for name in ("", *QUIET_LOGGERS)}
    for name in quiet:
        logging.getLogger(name).setLevel(logging.WARNING)
    done: list[Section] = []
    # Warnings are recorded, not printed (gymnasium's merge-v0 deprecation, scipy's "constant input" on tiny
    # samples): the report lists each distinct one once. Recording also beats the filters a library sets
    # when it is imported mid-run (gymnasium turns DeprecationWarning back on).
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        try:
            _run_sections(sizes, sections, progress, affinity, done)
        finally:
            for name, level in quiet.items():
                logging.getLogger(name).setLevel(level)
    seen: dict[str, None] = {}
    for w in caught:
        text = ANSI_ESCAPE.sub("", " ".join(str(w.message).split()))[:200]
        seen.setdefault(f"{w.category.__name__}: {text}", None)
    return Report(
        started_utc=started,
        sizes=sizes,
        sections=tuple(done),
        cpu_count=os.cpu_count() or 0,
        machine=f"{platform.system()} {platform.machine()}, Python {platform.python_version()}",
        commit=commit,
        notes=tuple(seen),
    )


def _run_sections(
    sizes: ReportSizes,
    sections: tuple[str, ...],
    progress: Callable[[str], None],
    affinity: set[int] | None,
    done: list[Section],
) -> None:
    for name in sections:
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        progress(f"{name}: running (1-min load {load0:.2f})")
        try:
            figures, detail = RUNNERS[name](sizes)
            section = Section(name, figures, 0.0, load0, 0.0, detail=detail)
        except PartlyFailed as e:
            section = Section(name, e.figures, 0.0, load0, 0.0, detail=e.detail, error=str(e))
        except SectionFailed as e:
            section = Section(name, (), 0.0, load0, 0.0, error=str(e))
        except Exception as e:  # noqa: BLE001 - one failing bench must not lose the others' figures
            section = Section(name, (), 0.0, load0, 0.0, error=describe_error(e))
        finally:
            if affinity is not None:
                os.sched_setaffinity(0, affinity)  # sim and controller pin to one core
        section = replace(section, wall_s=time.perf_counter() - t0, load_after=os.getloadavg()[0])
        done.append(section)
        verdict = _tally(section.figures) + (f"; FAILED: {section.error}" if section.error else "")
        progress(f"{name}: {section.wall_s:.0f} s, {verdict}")


def _tally(figures: tuple[Figure, ...]) -> str:
    met = sum(f.met is True for f in figures)
    over = sum(f.met is False for f in figures)
    return f"{met} targets met, {over} missed, {len(figures) - met - over} figures without a target"


def _verdict(f: Figure) -> str:
    if f.met is None:
        return "n/a" if f.target else ""
    return "met" if f.met else "**MISSED**"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render(report: Report) -> str:
    """The report as markdown."""
    figs = report.all_figures()
    lines = [
        "# tgld bench report",
        "",
        f"- started {report.started_utc:%Y-%m-%d %H:%M:%S} UTC"
        + (f", commit `{report.commit}`" if report.commit else ""),
        f"- machine: {report.machine}, {report.cpu_count} cores",
        "- load: the 1-minute load average before and after each section (below); a load near or above the core "
        "count means other work shared the CPU, and the latency percentiles are then the scheduler's as much as ours",
        f"- summary: {_tally(figs)}"
        + (f"; failed sections: {', '.join(s.name for s in report.sections if s.error)}" if report.failed else ""),
        f"- sizes: {', '.join(f'{k}={v}' for k, v in _sizes_items(report.sizes))}",
        "",
    ]
    if report.notes:
        lines += ["Warnings raised while measuring (each once):", ""]
        lines += [f"- {_cell(n)}" for n in report.notes]
        lines.append("")
    for s in report.sections:
        lines += [
            f"## {s.name}",
            "",
            f"{s.wall_s:.0f} s; 1-min load {s.load_before:.2f} before, {s.load_after:.2f} after "
            f"({report.cpu_count} cores).",
            "",
        ]
        if s.error:
            lines += [f"**FAILED**: `{_cell(s.error)}`", ""]
        if not s.figures:
            continue
        lines += ["| figure | value | unit | target | verdict | note |", "|---|---:|---|---|---|---|"]
        for f in s.figures:
            lines.append(
                f"| {_cell(f.name)} | {f.value_text()} | {_cell(f.unit)} | {_cell(f.target)} | {_verdict(f)} | "
                f"{_cell(f.note)} |"
            )
        lines.append("")
        if s.detail:
            lines += [s.detail, ""]
    return "\n".join(lines)


def _sizes_items(sizes: ReportSizes):
    for name in sizes.__dataclass_fields__:
        yield name, getattr(sizes, name)


def register(parser: argparse.ArgumentParser) -> None:
    """Options of the report (on ``tgld bench`` itself)."""
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"where the markdown report goes (default {DEFAULT_OUT})"
    )
    parser.add_argument(
        "--only", default=",".join(SECTIONS), help=f"comma-separated sections (default all: {','.join(SECTIONS)})"
    )
    parser.add_argument("--tiny", action="store_true", help="tiny sizes: a smoke run of the report in under a minute")


def run(args: argparse.Namespace) -> int:
    """Run the sections, write the report, print its path and the summary."""
    sections = tuple(s.strip() for s in args.only.split(",") if s.strip())
    sizes = ReportSizes.tiny() if args.tiny else ReportSizes()
    try:
        report = run_report(sizes, sections, progress=lambda line: print(f"tgld bench: {line}", flush=True))
    except ValueError as e:
        print(f"tgld bench: error: {e}", file=sys.stderr)
        return 2
    out: Path = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(report), encoding="utf-8")
    print(f"tgld bench: report written to {out} ({_tally(report.all_figures())})")
    return 1 if report.failed else 0
