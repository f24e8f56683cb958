"""The benchmarks of two trees side by side: a BEFORE commit and the working tree (issue 16: "no regression
beyond noise: run them before and after, side by side").

Usage:
    python docs/scripts/bench_before_after.py [--before REV] [--after REV] [--rounds N] [--short] [--nice N]
                                              [--only controller,sim,server] [--out FILE.md]

The BEFORE tree is a temporary ``git worktree`` of ``--before`` (default ``d30f63f``: the parent of the
first issue-16 commit, ``0a8138e``, which split ``server/runtime.py``); the AFTER tree is this checkout's
working tree (uncommitted changes included), or a second temporary worktree of ``--after REV``. Both
run with this interpreter (the shared venv) and ``PYTHONPATH`` set to their own tree, from an empty
working directory, so nothing is written into either tree.

Each bench runs ``--rounds`` times per tree, interleaved (before, after, before, after, ...), so a
drift in the machine's load falls on both. The table gives the median of each figure over the rounds,
its range in brackets (the noise to judge a ratio against), the ratio after/before, and which way is
better. The 1-minute load average at the start of every run is printed: figures from a busy machine
are not a verdict.

The benches and their options (``--short``: the smoke form, minutes instead of most of an hour):

- ``tgld bench controller --episodes 12 --repeats 5`` (short: 2 and 2): p50/p99 of one SV decision;
- ``tgld bench sim --seconds 5`` (short: 1): sim-seconds per wall-second;
- ``tgld bench server --sessions 1,8 --seconds 10`` (short: ``--seconds 3 --workers thread``): tick
  lateness, key-to-state latency, missed deadlines and memory, read from its ``--json`` rows;
- on request (``--only view,server-views``, issue 14): ``tgld bench view --mirror-hz 10,off`` (the view's
  CPU per update) and ``tgld bench server --sessions 8 --seconds 20 --workers process --views --mirror-hz
  10,off`` (lateness and CPU per session with the views drawn).

An option one tree's bench does not have is dropped for both (said in the output); a bench one tree
does not have is skipped. The decisions ``bench controller`` samples come from episodes of each tree's
own simulator, so where the simulator changed between the trees they are not the same decisions.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_BEFORE = "d30f63f"
"""The parent of 0a8138e, the first commit of issue 16 (351ce1e, named in the task, already has the runtime split)."""

CLI = "from server.cli import main; main()"


@dataclass(frozen=True)
class Bench:
    """One bench command: its arguments (full and short form) and how its figures are read."""

    name: str
    full: tuple[str, ...]
    short: tuple[str, ...]
    parse: Callable[[str, Path], dict[str, float]]
    """(stdout, the run's --json file) -> figure name -> value."""
    json_option: bool = False
    """The bench writes its rows to ``--json FILE``."""
    command: str = ""
    """The ``tgld bench`` subcommand, when it is not ``name`` (two entries of one bench)."""

    @property
    def subcommand(self) -> str:
        return self.command or self.name


@dataclass
class Tree:
    label: str
    path: Path
    describe: str
    temporary: bool


@dataclass
class Figures:
    """Each figure's values over the rounds, per tree."""

    values: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    """figure -> tree label -> one value per round."""

    def add(self, tree: str, figs: dict[str, float]) -> None:
        for name, v in figs.items():
            self.values.setdefault(name, {}).setdefault(tree, []).append(v)


_CONTROLLER_SECTION = re.compile(r"^\s+(\w+): \d+ on-ramp decisions")
_CONTROLLER_LINE = re.compile(r"^\s+(live|replay x\d+) .*?p50\s+([\d.]+) ms\s+p99\s+([\d.]+) ms\s+max\s+([\d.]+) ms")
_SIM_LINE = re.compile(r"^\s+(.+?)\s*:\s+([\d.]+) sim-s/wall-s")
SERVER_FIGURES = (
    "lateness_p99_ms",
    "key_to_state_p99_ms",
    "missed_deadlines",
    "ticks_per_session_per_s",
    "work_p99_ms",
    "rss_mb",
    "cpu_pct_per_session",
)
"""The ``bench server`` row fields tabled (both trees' rows have them)."""


def parse_controller(out: str, _json: Path) -> dict[str, float]:
    figs: dict[str, float] = {}
    section = None
    for line in out.splitlines():
        if m := _CONTROLLER_SECTION.match(line):
            section = m.group(1)
        elif (m := _CONTROLLER_LINE.match(line)) and section is not None:
            kind = m.group(1).split(" ")[0]
            figs[f"controller {section} {kind} p50 [ms]"] = float(m.group(2))
            figs[f"controller {section} {kind} p99 [ms]"] = float(m.group(3))
    return figs


def parse_sim(out: str, _json: Path) -> dict[str, float]:
    return {f"sim {m.group(1)} [sim-s/wall-s]": float(m.group(2)) for m in map(_SIM_LINE.match, out.splitlines()) if m}


def parse_server(_out: str, rows_json: Path) -> dict[str, float]:
    figs: dict[str, float] = {}
    for row in json.loads(rows_json.read_text()):
        who = f"server N={row['n_sessions']} {row['session_workers']}"
        if row.get("views"):
            who += f" views mirrors {row.get('mirrors', 'default')}"
        for key in SERVER_FIGURES:
            if key in row and row[key] is not None:
                figs[f"{who} {key}"] = float(row[key])
    return figs


_VIEW_LINE = re.compile(r"^\s*(off|[\d.]+ Hz|default)\s+\d+\s+([\d.]+)\s+[\d.]+(?:\s+([\d.]+)\s+[\d.]+)?\s+\d+\s*$")


def parse_view(out: str, _json: Path) -> dict[str, float]:
    figs: dict[str, float] = {}
    for m in map(_VIEW_LINE.match, out.splitlines()):
        if m:
            figs[f"view mirrors {m.group(1)} render thread [ms/update]"] = float(m.group(2))
            if m.group(3) is not None:
                figs[f"view mirrors {m.group(1)} whole view [ms/update]"] = float(m.group(3))
    return figs


BENCHES = (
    Bench(
        "controller", ("--episodes", "12", "--repeats", "5"), ("--episodes", "2", "--repeats", "2"), parse_controller
    ),
    Bench("sim", ("--seconds", "5"), ("--seconds", "1"), parse_sim),
    Bench(
        "server",
        ("--sessions", "1,8", "--seconds", "10"),
        ("--sessions", "1,8", "--seconds", "3", "--workers", "thread"),
        parse_server,
        json_option=True,
    ),
    # Issue 14's views: not in the default --only (each takes minutes).
    Bench(
        "view", ("--mirror-hz", "10,off", "--frames", "600"), ("--mirror-hz", "10,off", "--frames", "120"), parse_view
    ),
    Bench(
        "server-views",
        ("--sessions", "8", "--seconds", "20", "--workers", "process", "--views", "--mirror-hz", "10,off"),
        ("--sessions", "8", "--seconds", "5", "--workers", "process", "--views", "--mirror-hz", "10,off"),
        parse_server,
        json_option=True,
        command="server",
    ),
)


def higher_is_better(figure: str) -> bool:
    return "sim-s/wall-s" in figure or "ticks_per_session_per_s" in figure


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout.strip()


def _worktree(repo: Path, rev: str, where: Path, label: str) -> Tree:
    full = _git(repo, "rev-parse", "--verify", f"{rev}^{{commit}}")
    subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(where), full], check=True,
                   capture_output=True, text=True)  # fmt: skip
    return Tree(label, where, f"{_git(repo, 'log', '-1', '--format=%h %s', full)[:100]}", temporary=True)


def _env(tree: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "TGLD_LOG_LEVEL": "WARNING"}


def _help(tree: Path, bench: str, cwd: Path) -> str | None:
    """The ``--help`` text of ``tgld bench NAME`` in ``tree``; None when that tree has no such bench."""
    p = subprocess.run([sys.executable, "-c", CLI, "bench", bench, "--help"], env=_env(tree), cwd=cwd,
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    return p.stdout if p.returncode == 0 else None


def common_args(args: tuple[str, ...], helps: list[str]) -> tuple[list[str], list[str]]:
    """``args`` without the options (and their values) one of the ``helps`` does not list; and those dropped."""
    kept: list[str] = []
    dropped: list[str] = []
    i = 0
    while i < len(args):
        opt = args[i]
        has_value = i + 1 < len(args) and not args[i + 1].startswith("--")
        chunk = list(args[i : i + (2 if has_value else 1)])
        if all(re.search(rf"(^|\s){re.escape(opt)}(\s|,|=|$)", h, re.M) for h in helps):
            kept += chunk
        else:
            dropped += chunk
        i += len(chunk)
    return kept, dropped


def run_once(tree: Tree, bench: Bench, args: list[str], cwd: Path, nice: int, timeout_s: float, log: Path) -> str:
    cmd = [sys.executable, "-c", CLI, "bench", bench.subcommand, *args]
    if nice:
        cmd = ["nice", "-n", str(nice), *cmd]
    t0 = time.monotonic()
    p = subprocess.run(cmd, env=_env(tree.path), cwd=cwd, capture_output=True, text=True, timeout=timeout_s)
    log.write_text(f"$ {' '.join(cmd)}\n# PYTHONPATH={tree.path}\n{p.stdout}\n--- stderr ---\n{p.stderr}")
    if p.returncode != 0:
        raise RuntimeError(f"{tree.label} {bench.name} exited {p.returncode}; see {log}:\n{p.stderr[-2000:]}")
    print(f"    {tree.label:6s} {bench.name:10s} {time.monotonic() - t0:6.0f} s", flush=True)
    return p.stdout


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def table(figs: Figures, before: str, after: str, rounds: int) -> str:
    lines = [
        f"| figure | {before} (median [range] of {rounds}) | {after} | after/before | better |",
        "|---|---:|---:|---:|---|",
    ]
    for name, per in figs.values.items():
        b, a = per.get(before, []), per.get(after, [])
        if not b or not a:
            lines.append(f"| {name} | {'-' if not b else _fmt(statistics.median(b))} | "
                         f"{'-' if not a else _fmt(statistics.median(a))} | (one tree only) | |")  # fmt: skip
            continue
        mb, ma = statistics.median(b), statistics.median(a)
        ratio = f"{ma / mb:.2f}" if mb else ("1.00" if ma == 0 else "inf")
        lines.append(
            f"| {name} | {_fmt(mb)} [{_fmt(min(b))}-{_fmt(max(b))}] | {_fmt(ma)} [{_fmt(min(a))}-{_fmt(max(a))}] "
            f"| {ratio} | {'higher' if higher_is_better(name) else 'lower'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--before", default=DEFAULT_BEFORE, help=f"commit of the BEFORE tree (default {DEFAULT_BEFORE})")
    ap.add_argument("--after", default=None, help="commit of the AFTER tree (default: this working tree as it is)")
    ap.add_argument("--rounds", type=int, default=2, help="runs of each bench per tree, interleaved (default 2)")
    ap.add_argument("--short", action="store_true", help="the smoke form: short durations, thread workers only")
    ap.add_argument(
        "--only",
        default="controller,sim,server",
        help="comma-separated benches (default controller,sim,server; also view, server-views)",
    )
    ap.add_argument("--nice", type=int, default=0, help="run the benches at this niceness (default 0)")
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="most one bench run may take [s] (default 1800)")
    ap.add_argument("--out", type=Path, default=None, help="also write the table (markdown) here")
    ap.add_argument("--keep-logs", type=Path, default=None, help="keep every run's output in this folder")
    a = ap.parse_args(argv)
    if a.rounds < 1:
        ap.error("--rounds must be at least 1")
    chosen = [b for b in BENCHES if b.name in a.only.split(",")]
    repo = Path(_git(Path.cwd(), "rev-parse", "--show-toplevel"))
    tmp = Path(tempfile.mkdtemp(prefix="tgld-bench-before-after-"))
    trees: list[Tree] = []
    try:
        trees.append(_worktree(repo, a.before, tmp / "before", "before"))
        if a.after is None:
            dirty = " + uncommitted changes" if _git(repo, "status", "--porcelain", "--untracked-files=no") else ""
            trees.append(Tree("after", repo, f"{_git(repo, 'log', '-1', '--format=%h %s')[:100]}{dirty}", False))
        else:
            trees.append(_worktree(repo, a.after, tmp / "after", "after"))
        cwd = tmp / "cwd"
        cwd.mkdir()
        logs = a.keep_logs or tmp / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        for t in trees:
            print(f"{t.label}: {t.describe} ({t.path})")
        print(f"form: {'short' if a.short else 'full'}, {a.rounds} round(s), interleaved; python {sys.executable}")
        figs = Figures()
        notes: list[str] = []
        loads: list[str] = []
        for bench in chosen:
            helps = [_help(t.path, bench.subcommand, cwd) for t in trees]
            missing = [t.label for t, h in zip(trees, helps, strict=True) if h is None]
            if missing:
                notes.append(f"bench {bench.name}: not in the {', '.join(missing)} tree; skipped")
                continue
            args, dropped = common_args(bench.short if a.short else bench.full, [h for h in helps if h])
            if dropped:
                notes.append(f"bench {bench.name}: {' '.join(dropped)} dropped (not in both trees)")
            print(f"  tgld bench {bench.subcommand} {' '.join(args)}", flush=True)
            for r in range(a.rounds):
                for t in trees:
                    rows_json = tmp / f"{bench.name}-{t.label}-{r}.json"
                    run_args = [*args, "--json", str(rows_json)] if bench.json_option else args
                    load = os.getloadavg()[0]
                    loads.append(f"{bench.name} {t.label} round {r + 1}: load {load:.1f}")
                    out = run_once(
                        t, bench, run_args, cwd, a.nice, a.timeout_s, logs / f"{bench.name}-{t.label}-{r}.log"
                    )
                    got = bench.parse(out, rows_json)
                    if not got:
                        raise RuntimeError(f"no figures read from {t.label} {bench.name}; see {logs}")
                    figs.add(t.label, got)
        text = table(figs, "before", "after", a.rounds)
        text += "\n\n" + "\n".join(f"- {n}" for n in [*notes, *loads])
        text += f"\n\nbefore = {trees[0].describe}; after = {trees[1].describe}; {os.cpu_count()} CPUs"
        print()
        print(text)
        if a.out is not None:
            a.out.write_text(text + "\n")
        return 0
    finally:
        for t in trees:
            if t.temporary:
                subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(t.path)],
                               capture_output=True, text=True)  # fmt: skip
        subprocess.run(["git", "-C", str(repo), "worktree", "prune"], capture_output=True, text=True)
        if a.keep_logs is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
