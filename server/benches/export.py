"""``tgld bench export``: time and peak memory of exporting one million sample rows, beside the targets.

A temporary SQLite database gets one study, one session, one trial and
``--rows`` sample rows (4 vehicles a tick, like a live trial at 60 Hz). Each
format is then exported in a fresh child process (``python -m
server.benches.export --child``), which reports its wall time and its peak
resident set size (``ru_maxrss``), and its RSS after the imports and before
the export (interpreter, SQLAlchemy and Arrow loaded and initialised:
the export's own share is the difference). Formats: ``samples.csv``
(the table alone, as ``GET /api/admin/export/samples.csv`` streams it),
``samples.parquet``, and the whole zip (every table as CSV and Parquet).
Targets (issue 12): < 10 s and < 200 MB for one million rows.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from server.benches import Figure, at_most

HELP = "Time and peak memory of exporting one million sample rows (CSV, Parquet, zip), beside the targets."
TARGET_S = 10.0
"""Target wall time of one export of a million sample rows [s]."""
TARGET_MB = 200.0
"""Target peak memory of that export [MB]."""
FORMATS = ("csv", "parquet", "zip")
VEHICLES = ("sv", "hv", "av1", "lv")
INSERT_CHUNK = 50_000
TARGET_ROWS = 1_000_000
"""The targets are for this many rows; a run with fewer scales its wall time up to it."""


@dataclass(frozen=True, slots=True)
class ExportRun:
    """One format exported once in a fresh child process."""

    format: str
    wall_s: float
    cpu_s: float
    rss_before_mb: float
    """The child's resident memory after its imports, before the export [MB]."""
    rss_peak_mb: float
    bytes: int

    def wall_s_per_million(self, rows: int) -> float:
        return self.wall_s * TARGET_ROWS / rows


@dataclass(frozen=True, slots=True)
class ExportResult:
    """The figures of one ``tgld bench export`` run."""

    rows: int
    populate_s: float
    runs: tuple[ExportRun, ...]

    def figures(self) -> tuple[Figure, ...]:
        out = []
        scaled = "" if self.rows == TARGET_ROWS else f"measured on {self.rows:,} rows, scaled to 1e6"
        for r in self.runs:
            out.append(
                at_most(f"{r.format}: wall time per 1e6 rows", r.wall_s_per_million(self.rows), "s", TARGET_S, scaled)
            )
            out.append(
                at_most(
                    f"{r.format}: peak RSS",
                    r.rss_peak_mb,
                    "MB",
                    TARGET_MB,
                    f"{r.rss_before_mb:.0f} MB of it before the export; {self.rows:,} rows",
                )
            )
        return tuple(out)


class ExportBenchError(RuntimeError):
    """A child export failed; the message carries its stderr."""


def register(parser: argparse.ArgumentParser) -> None:
    """Options of ``tgld bench export``."""
    parser.add_argument("--rows", type=int, default=1_000_000, help="sample rows to export (default 1,000,000)")
    parser.add_argument("--formats", default=",".join(FORMATS), help=f"comma-separated from {', '.join(FORMATS)}")


def populate(url: str, rows: int) -> None:
    """One study, session and trial with ``rows`` sample rows."""
    from sqlalchemy import insert

    from questionnaires import load_protocol
    from server import study
    from server.db import make_engine, make_sessionmaker, session_scope, upgrade_head
    from server.models import Sample, Trial

    eng = make_engine(url)
    upgrade_head(eng)
    with session_scope(make_sessionmaker(eng)) as db:
        sid = study.create_session(
            db=db, participant_code="B001", study_name="bench", protocol=load_protocol(), default_gamma=0.5
        ).id
    now = dt.datetime.now(dt.UTC)
    with eng.begin() as conn:
        conn.execute(
            insert(Trial),
            [
                {
                    "id": "b" * 32,
                    "session_id": sid,
                    "index": 0,
                    "condition": "tgld",
                    "controller": "tgld",
                    "gamma": 0.5,
                    "trust_model": "constant",
                    "seed": 2**62 + 12345,
                    "status": "completed",
                    "end_reason": "merged",
                    "started_at": now,
                    "ended_at": now,
                    "sim_hz": 60.0,
                    "ticks": rows // len(VEHICLES),
                    "kind": "trial",
                }
            ],
        )
        for start in range(0, rows, INSERT_CHUNK):
            chunk = []
            for i in range(start, min(rows, start + INSERT_CHUNK)):
                tick, v = divmod(i, len(VEHICLES))
                chunk.append(
                    {
                        "trial_id": "b" * 32,
                        "tick": tick,
                        "t_s": tick / 60.0,
                        "vid": VEHICLES[v],
                        "role": VEHICLES[v][:2],
                        "x_m": 0.5 * tick + 10.0 * v,
                        "y_m": -1.75 + 3.5 * (v % 2),
                        "speed_mps": 25.0 + 0.001 * tick,
                        "accel_mps2": 0.1,
                        "jerk_mps3": -0.01,
                        "heading_rad": 0.0,
                        "lane": 1,
                        "target_lane": 1,
                        "blinker": 0,
                    }
                )
            conn.execute(insert(Sample), chunk)
    eng.dispose()


def _rss_mb() -> float:
    """Peak RSS of this process [MB]: VmHWM (Linux keeps ``ru_maxrss`` across exec, so a child would inherit
    its parent's peak), else ``ru_maxrss``."""
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    # ru_maxrss is in kB on Linux (bytes on macOS).
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024.0 if sys.platform != "darwin" else kb / 2**20


def child(url: str, out: Path, fmt: str) -> dict[str, float]:
    """Export once in this process; returns wall time [s], RSS before and peak [MB], and the output size."""
    import pyarrow as pa
    import pyarrow.csv
    import pyarrow.parquet  # noqa: F401 - loaded before the baseline: the libraries are not the export's memory

    from server import export
    from server.db import make_engine

    # Arrow's first conversion initialises its runtime once (about 65 MB here, whatever the data): part of
    # the baseline, not of the export.
    pa.RecordBatch.from_arrays([pa.array([1.0]), pa.array(["x"]), pa.array([1])], names=["f", "s", "i"])
    eng = make_engine(url)
    with eng.connect():
        pass
    before = _rss_mb()
    c0 = time.process_time()
    t0 = time.perf_counter()
    if fmt == "csv":
        path = out / "samples.csv"
        with path.open("w", encoding="utf-8") as fh:
            for chunk in export.iter_csv(eng, "samples"):
                fh.write(chunk)
    elif fmt == "parquet":
        path = out / "samples.parquet"
        with path.open("wb") as fh:
            export.write_parquet(eng, "samples", fh)
    else:
        path = out / "export.zip"
        export.write_zip(eng, path)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    eng.dispose()
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "rss_before_mb": before,
        "rss_peak_mb": _rss_mb(),
        "bytes": path.stat().st_size,
    }


def measure(rows: int, formats: tuple[str, ...] = FORMATS) -> ExportResult:
    """Populate a temporary SQLite database with ``rows`` sample rows and export each format in a child."""
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ValueError(f"unknown format(s) {bad}; choose from {list(FORMATS)}")
    if rows < len(VEHICLES):
        raise ValueError(f"rows must be at least {len(VEHICLES)}, got {rows}")
    runs = []
    with tempfile.TemporaryDirectory(prefix="tgld-bench-export-") as tmp:
        url = f"sqlite:///{Path(tmp) / 'bench.db'}"
        t0 = time.perf_counter()
        populate(url, rows)
        populate_s = time.perf_counter() - t0
        for fmt in formats:
            proc = subprocess.run(
                [sys.executable, "-m", "server.benches.export", "--child", url, tmp, fmt],
                capture_output=True,
                text=True,
                check=False,
            )
            if proc.returncode != 0:
                raise ExportBenchError(f"{fmt}: the child failed:\n{proc.stderr}")
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            runs.append(
                ExportRun(
                    format=fmt,
                    wall_s=r["wall_s"],
                    cpu_s=r["cpu_s"],
                    rss_before_mb=r["rss_before_mb"],
                    rss_peak_mb=r["rss_peak_mb"],
                    bytes=int(r["bytes"]),
                )
            )
    return ExportResult(rows=rows, populate_s=populate_s, runs=tuple(runs))


def run(args: argparse.Namespace) -> int:
    """Populate, export each format in a child process, print the figures beside the targets."""
    formats = tuple(f.strip() for f in args.formats.split(",") if f.strip())
    try:
        res = measure(args.rows, formats)
    except ValueError as e:
        print(f"tgld bench export: error: {e}", file=sys.stderr)
        return 2
    except ExportBenchError as e:
        print(str(e), file=sys.stderr)
        return 1
    print(f"populated {args.rows:,} sample rows in {res.populate_s:.1f} s (not timed below)")
    print(f"targets for 1,000,000 rows: < {TARGET_S:.0f} s and < {TARGET_MB:.0f} MB peak RSS")
    print("wall s: elapsed; cpu s: this process's CPU time (the machine may be shared: wall > cpu when it is)")
    print(
        f"{'format':<10}{'wall s':>9}{'cpu s':>8}{'rows/s':>12}{'peak RSS MB':>13}{'of it before':>14}"
        f"{'size MB':>10}  vs target (time: wall, scaled to 1e6 rows)"
    )
    for r in res.runs:
        ok_t = r.wall_s_per_million(args.rows) < TARGET_S
        ok_m = r.rss_peak_mb < TARGET_MB
        verdict = f"time {'ok' if ok_t else 'OVER'}, memory {'ok' if ok_m else 'OVER'}"
        print(
            f"{r.format:<10}{r.wall_s:>9.2f}{r.cpu_s:>8.2f}{args.rows / r.wall_s:>12,.0f}{r.rss_peak_mb:>13.0f}"
            f"{r.rss_before_mb:>14.0f}{r.bytes / 2**20:>10.1f}  {verdict}"
        )
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        print(json.dumps(child(sys.argv[2], Path(sys.argv[3]), sys.argv[4])))
    else:
        print("usage: python -m server.benches.export --child URL OUT_DIR FORMAT", file=sys.stderr)
        sys.exit(2)
