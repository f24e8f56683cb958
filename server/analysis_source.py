"""Where ``tgld analyze``, ``tgld calibrate-trust`` and the admin analysis page get their trials.

Three sources, one schema (``docs/analysis.md``):
- a folder written by ``tgld simulate`` or by ``tgld export`` (``trials.csv``, and ``decisions.csv``
  for p_j over time when it is there);
- the database itself, for one study: the rows ``server.export`` produces (its row iterators,
  not a second query), so the database path and the export path analyse the same rows.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine

from tgld.analysis import Analysis, AnalysisInputError, BootstrapParams, PreparedTrials, analyse, prepare_trials

TABLE_FILE = "trials.csv"
DECISIONS_FILE = "decisions.csv"


@dataclass(frozen=True, slots=True)
class TrialSource:
    """Rows of one study and where they came from."""

    label: str
    """How error messages and the output name the source."""
    rows: list[dict[str, Any]]
    """Trials rows (strings from a CSV, typed values from the database)."""
    decisions: list[dict[str, Any]] | None
    """Decision rows (``trial_id``, ``tick``, ``t_s``, ``p_j``) or None when there is no decisions table."""


def _decision_subset(rows: Iterator[Mapping[str, Any]]) -> list[dict[str, Any]]:
    # Only the four columns p_j over time needs, one row per (trial, tick): the long-form decisions
    # table repeats them on every quantity row, and keeping every row would hold it all in memory.
    out: list[dict[str, Any]] = []
    last: tuple[str, str] | None = None
    for r in rows:
        key = (str(r["trial_id"]), str(r["tick"]))
        if key != last:
            out.append({"trial_id": key[0], "tick": key[1], "t_s": r["t_s"], "p_j": r["p_j"]})
            last = key
    return out


def _read(reader: csv.DictReader[str], decisions: bool) -> tuple[list[dict[str, Any]] | None, list[str]]:
    fields = list(reader.fieldnames or [])
    if not decisions:
        return list(reader), fields
    if all(c in fields for c in ("trial_id", "tick", "t_s", "p_j")):
        return _decision_subset(iter(reader)), fields
    return None, fields


def load_folder(folder: Path) -> TrialSource:
    """``trials.csv`` (and ``decisions.csv`` when present) of a simulate or export folder, or of an
    export zip (``tgld export --zip``, the admin page's download)."""
    if folder.suffix == ".zip" and folder.is_file():
        return _load_zip(folder)
    src = folder / TABLE_FILE
    try:
        with open(src, newline="", encoding="utf-8") as f:
            rows, _ = _read(csv.DictReader(f), decisions=False)
    except OSError as err:
        raise AnalysisInputError(f"cannot read {src}: {err.strerror}") from None
    decisions = None
    dpath = folder / DECISIONS_FILE
    if dpath.is_file():
        with open(dpath, newline="", encoding="utf-8") as f:
            decisions, _ = _read(csv.DictReader(f), decisions=True)
    return TrialSource(str(src), rows or [], decisions)


def _load_zip(path: Path) -> TrialSource:
    import io
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            if TABLE_FILE not in names:
                raise AnalysisInputError(f"{path} holds no {TABLE_FILE}")
            with zf.open(TABLE_FILE) as raw:
                rows, _ = _read(csv.DictReader(io.TextIOWrapper(raw, encoding="utf-8", newline="")), decisions=False)
            decisions = None
            if DECISIONS_FILE in names:
                with zf.open(DECISIONS_FILE) as raw:
                    decisions, _ = _read(
                        csv.DictReader(io.TextIOWrapper(raw, encoding="utf-8", newline="")), decisions=True
                    )
    except zipfile.BadZipFile as err:
        raise AnalysisInputError(f"{path}: not a zip file ({err})") from None
    return TrialSource(f"{path}:{TABLE_FILE}", rows or [], decisions)


def _export_dicts(engine: Engine, table: str, study: str | None) -> Iterator[dict[str, Any]]:
    """Rows of export table ``table`` as ``tgld export [--study NAME]`` writes them (demo studies left out)."""
    from server import export

    it = export.iter_rows(engine, table, export.ExportFilter(study=study))
    header = next(it)
    for row in it:
        yield dict(zip(header, row, strict=True))


def database_trials(engine: Engine, study: str) -> list[dict[str, Any]]:
    """The export's trials rows of ``study`` (``AnalysisInputError`` when there are none)."""
    rows = list(_export_dicts(engine, "trials", study))
    if not rows:
        raise AnalysisInputError(f"study {study!r} has no trials in the database (demo studies are left out)")
    return rows


def database_source(engine: Engine, study: str, rows: list[dict[str, Any]]) -> TrialSource:
    """``rows`` (``database_trials``) with the export's decisions rows of those trials."""
    ids = {str(r["trial_id"]) for r in rows}
    decisions = _decision_subset(r for r in _export_dicts(engine, "decisions", study) if str(r["trial_id"]) in ids)
    return TrialSource(f"study {study!r}", rows, decisions)


def load_database(engine: Engine, study: str) -> TrialSource:
    """The export's trials (and decisions) rows of ``study``."""
    return database_source(engine, study, database_trials(engine, study))


def study_names(engine: Engine) -> list[str]:
    """Names of the studies that have trials rows in the export, sorted."""
    return sorted({str(r["study"]) for r in _export_dicts(engine, "trials", None) if r.get("study") not in (None, "")})


@dataclass(frozen=True, slots=True)
class AnalysisRun:
    """A source's checked trials and their analysis."""

    source: TrialSource
    prepared: PreparedTrials
    analysis: Analysis


def run_analysis(source: TrialSource, *, seed: int = 0, bootstrap: BootstrapParams | None = None) -> AnalysisRun:
    """Check and analyse ``source``; the bootstrap is seeded with ``seed`` (same seed, same numbers)."""
    prepared = prepare_trials(source.rows, source=source.label)
    analysis = analyse(
        prepared,
        np.random.default_rng(seed),
        decisions=source.decisions,
        bootstrap=bootstrap if bootstrap is not None else BootstrapParams(),
    )
    return AnalysisRun(source, prepared, analysis)


def json_safe(x: Any) -> Any:
    """``x`` with NaN as None and infinities as the strings "inf" / "-inf" (strict JSON)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, np.generic):
        return json_safe(x.item())
    return x


def csv_cell(v: Any) -> str:
    """One CSV cell: floats by ``repr`` (round-trip exact), booleans as 0/1, None as empty."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    return str(v)


def csv_text(rows: list[dict[str, Any]]) -> str:
    """``rows`` as CSV text (header from the first row; empty text for no rows)."""
    import io

    buf = io.StringIO()
    if rows:
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(list(rows[0].keys()))
        for r in rows:
            w.writerow([csv_cell(v) for v in r.values()])
    return buf.getvalue()
