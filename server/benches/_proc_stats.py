"""Process figures of the bench's child server from /proc: memory (RSS, PSS) and CPU time, per process tree."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True, slots=True)
class ProcessMemory:
    """One process's memory, from /proc (kB)."""

    pid: int
    rss_kb: int
    pss_kb: int
    """Proportional set size: each shared page counted as 1/n of a page in each of its n sharers."""


def process_tree(pid: int) -> list[int]:
    """``pid`` and its descendants (those alive now)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, ValueError):
            continue  # gone meanwhile
    return out


def process_memory(pid: int) -> ProcessMemory | None:
    """RSS and PSS of ``pid`` (``/proc/PID/smaps_rollup``); None when it is gone or /proc does not tell."""
    try:
        fields = dict(
            (ln.split()[0].rstrip(":"), int(ln.split()[1]))
            for ln in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]
            if len(ln.split()) >= 2 and ln.split()[1].isdigit()
        )
    except (OSError, ValueError):
        return None
    return ProcessMemory(pid=pid, rss_kb=fields.get("Rss", 0), pss_kb=fields.get("Pss", 0))


def tree_memory(pid: int) -> list[ProcessMemory]:
    """The memory of ``pid`` and of each of its descendants, ``pid`` first."""
    return [m for p in process_tree(pid) if (m := process_memory(p)) is not None]


def tree_cpu_s(pid: int) -> float:
    """CPU time (user + system) of ``pid`` and its living descendants so far [s] (``/proc/PID/stat``).

    A process that exits between two readings takes its time with it: read the same tree (the bench's
    server and its session workers, which live through the timed part).
    """
    tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
    total = 0.0
    for p in process_tree(pid):
        try:
            # Fields after the command (which is in parentheses and may hold spaces): utime, stime are 14, 15.
            fields = Path(f"/proc/{p}/stat").read_text().rpartition(")")[2].split()
            total += (int(fields[11]) + int(fields[12])) * tick_s
        except (OSError, ValueError, IndexError):
            continue  # gone meanwhile
    return total
