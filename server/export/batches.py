"""Reading a table: its rows in batches of columns, streamed from the database and cleaned for CSV or Parquet."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

from sqlalchemy import Connection, Engine

from server.export.cells import Column, _column_cleaner
from server.export.dictionary import DICTIONARY_COLUMNS, DICTIONARY_NAME, dictionary_rows
from server.export.queries import TRIAL_PARAM, AnySelect, ExportFilter, _apply_filter, _Lookups, _lookups, _trial_join
from server.export.tables import _TRIAL_KEY, TABLES
from server.models import SessionRow, Trial
from server.tidy import guard_text

CHUNK_ROWS = 5000
"""Rows fetched per round trip."""


def header(name: str) -> tuple[str, ...]:
    """Column names of table ``name`` (or of the dictionary)."""
    return DICTIONARY_COLUMNS if name == DICTIONARY_NAME else tuple(c.name for c in TABLES[name].columns)


def iter_batches(
    engine: Engine, name: str, f: ExportFilter = ExportFilter(), *, fmt: str = "csv"
) -> Iterator[list[Any]]:
    """Table ``name`` in batches of about ``CHUNK_ROWS`` rows, each as a list of columns, cleaned for ``fmt``
    (csv or parquet)."""
    if name == DICTIONARY_NAME:
        clean_d = _column_cleaner(tuple(Column(c, c) for c in DICTIONARY_COLUMNS), fmt)
        yield clean_d([list(c) for c in zip(*dictionary_rows(), strict=True)])
        return
    t = TABLES[name]
    n_key = len(_TRIAL_KEY) if t.keyed else 0
    # Keyed tables get their key columns cleaned once, in the lookup.
    clean = _column_cleaner(
        tuple(Column(c.name, c.description, "int") for c in t.columns[:n_key]) + t.columns[n_key:]
        if t.keyed and t.rows is None
        else t.columns,
        fmt,
    )
    with engine.connect() as conn:
        lk = _lookups(conn, f) if t.rows is not None else _Lookups()
        keys: dict[str, tuple[Any, ...]] = {}
        if t.keyed:
            # One query per trial, in the trials table's order: the trial_id index gives the rows in order,
            # where one query over every trial would sort the whole table first (time, and memory).
            keys = _trial_keys(conn, f, guarded=t.rows is None)
            parts: Iterator[Any] = (p for tid in keys for p in _trial_parts(conn, t.query(), tid, raw=t.rows is None))
        else:
            parts = (
                conn.execution_options(stream_results=True, yield_per=CHUNK_ROWS)
                .execute(_apply_filter(t.query(), f))
                .partitions()
            )
        for part in parts:
            if t.rows is None:
                cols = [list(c) for c in zip(*part, strict=True)]
                if t.keyed and cols:
                    cols = [list(c) for c in zip(*(keys[tid] for tid in cols[0]), strict=True)] + cols[1:]
            else:
                rows: Iterable[Any] = [(*keys[r[0]], *r[1:]) for r in part] if t.keyed else part
                cols = [list(c) for c in zip(*(o for r in rows for o in t.rows(r, lk)), strict=True)]
            if cols:
                yield clean(cols)


def _trial_parts(conn: Connection, q: AnySelect, trial_id: str, *, raw: bool) -> Iterator[Any]:
    """The rows of ``q`` for one trial in lists of ``CHUNK_ROWS``.

    ``raw``: straight from a DBAPI cursor (server-side on PostgreSQL), for
    queries of plain numbers and strings only (no type needs SQLAlchemy's
    result processing): building a ``Row`` per sample costs more than the
    database does. The statement is compiled by SQLAlchemy and its
    parameters are bound by the driver, as for any other query.
    """
    if not raw:
        yield from (
            conn.execution_options(stream_results=True, yield_per=CHUNK_ROWS)
            .execute(q, {TRIAL_PARAM: trial_id})
            .partitions()
        )
        return
    compiled = q.compile(dialect=conn.dialect)
    params = compiled.construct_params({TRIAL_PARAM: trial_id})
    bound: Any = [params[k] for k in compiled.positiontup or ()] if compiled.positional else params
    driver = conn.connection.driver_connection
    assert driver is not None
    cur = driver.cursor(name="tgld_export") if conn.dialect.name == "postgresql" else driver.cursor()
    try:
        cur.execute(compiled.string, bound)
        while part := cur.fetchmany(CHUNK_ROWS):
            yield part
    finally:
        cur.close()


def _trial_keys(conn: Connection, f: ExportFilter, *, guarded: bool) -> dict[str, tuple[Any, ...]]:
    """The ``_TRIAL_KEY`` values of every selected trial, by trial id (``guarded``: cleaned as text cells)."""
    out: dict[str, tuple[Any, ...]] = {}
    for r in conn.execute(_apply_filter(_trial_join(), f).order_by(SessionRow.id, Trial.index, Trial.started_at)):
        vals = tuple(r)
        if guarded:
            vals = tuple(
                v if c.type != "string" or v is None else guard_text(str(v))
                for c, v in zip(_TRIAL_KEY, vals, strict=True)
            )
        out[r[3]] = vals
    return out


def iter_rows(
    engine: Engine, name: str, f: ExportFilter = ExportFilter(), *, fmt: str = "csv"
) -> Iterator[tuple[Any, ...]]:
    """Header, then every row of table ``name`` (or of the dictionary), cleaned for ``fmt``."""
    yield header(name)
    for cols in iter_batches(engine, name, f, fmt=fmt):
        yield from zip(*cols, strict=True)
