"""Writing an export: CSV and Parquet streams of a table, a folder of every table, and the streamed zip."""

from __future__ import annotations

import csv
import datetime as dt
import io
import logging
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from sqlalchemy import Engine

from server.export.batches import header, iter_batches
from server.export.cells import Column
from server.export.dictionary import DICTIONARY_COLUMNS, DICTIONARY_NAME
from server.export.queries import ExportFilter
from server.export.tables import TABLES
from server.tidy import iso_utc

logger = logging.getLogger(__name__)

PARQUET_BATCH_ROWS = 16_384
"""Rows per Parquet row group."""


def _arrow_schema(name: str, fmt: str = "parquet") -> Any:
    """The Arrow schema of table ``name``; for CSV, bools are 1/0 integers and times ISO strings."""
    import pyarrow as pa

    types = {
        "string": pa.string(),
        "int": pa.int64(),
        "float": pa.float64(),
        "bool": pa.bool_(),
        "timestamp": pa.timestamp("us", tz="UTC"),
    }
    if fmt == "csv":
        types |= {"bool": pa.int64(), "timestamp": pa.string()}
    cols = (Column(c, c) for c in DICTIONARY_COLUMNS) if name == DICTIONARY_NAME else TABLES[name].columns
    return pa.schema([pa.field(c.name, types[c.type]) for c in cols])


def _record_batch(cols: list[Any], schema: Any) -> Any:
    import pyarrow as pa

    return pa.RecordBatch.from_arrays(
        [pa.array(c, type=fld.type) for c, fld in zip(cols, schema, strict=True)], schema=schema
    )


def iter_csv_bytes(engine: Engine, name: str, f: ExportFilter = ExportFilter()) -> Iterator[bytes]:
    """Table ``name`` as UTF-8 CSV chunks, one per batch (``_csv_chunks`` without the row counts)."""
    for chunk, _n in _csv_chunks(engine, name, f):
        yield chunk


def _csv_chunks(engine: Engine, name: str, f: ExportFilter) -> Iterator[tuple[bytes, int]]:
    """Table ``name`` as (UTF-8 CSV chunk, data rows in it), one per batch, the header first.

    Arrow's C++ CSV writer formats the cells (shortest round-trip floats,
    ``inf``/``nan``, an empty cell for a missing value, text in quotes): a
    fifth less CPU than ``csv.writer`` on a million samples. The header is
    written by ``csv``, unquoted.
    """
    import pyarrow.csv as pacsv

    head = io.StringIO()
    csv.writer(head, lineterminator="\n").writerow(header(name))
    yield head.getvalue().encode("utf-8"), 0
    schema = _arrow_schema(name, "csv")
    pipe = _Pipe()
    with pacsv.CSVWriter(pipe, schema, write_options=pacsv.WriteOptions(include_header=False)) as w:
        for cols in iter_batches(engine, name, f):
            w.write_batch(_record_batch(cols, schema))
            yield pipe.drain(), len(cols[0])
    yield pipe.drain(), 0


def iter_csv(engine: Engine, name: str, f: ExportFilter = ExportFilter()) -> Iterator[str]:
    """Table ``name`` as CSV text chunks (``iter_csv_bytes`` decoded)."""
    for chunk in iter_csv_bytes(engine, name, f):
        yield chunk.decode("utf-8")


def write_parquet(engine: Engine, name: str, sink: IO[bytes] | io.RawIOBase, f: ExportFilter = ExportFilter()) -> int:
    """Table ``name`` as Parquet into ``sink`` (row groups of about ``PARQUET_BATCH_ROWS``); returns the rows."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = _arrow_schema(name)
    n = 0
    pending: list[Any] = []
    pending_rows = 0
    with pq.ParquetWriter(sink, schema) as w:
        for cols in iter_batches(engine, name, f, fmt="parquet"):
            batch = _record_batch(cols, schema)
            pending.append(batch)
            pending_rows += batch.num_rows
            if pending_rows >= PARQUET_BATCH_ROWS:
                w.write_table(pa.Table.from_batches(pending, schema=schema))
                n += pending_rows
                pending, pending_rows = [], 0
        if pending or n == 0:
            w.write_table(pa.Table.from_batches(pending, schema=schema))
            n += pending_rows
    return n


# -- writing ---------------------------------------------------------------------------------


def table_names() -> tuple[str, ...]:
    """Every table of an export, the dictionary last."""
    return (*TABLES, DICTIONARY_NAME)


def write_all(
    engine: Engine, out_dir: Path, f: ExportFilter = ExportFilter(), *, parquet: bool = True
) -> dict[str, int]:
    """Write every table as CSV (and Parquet) into ``out_dir``; returns data rows per table."""
    out_dir.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    for name in table_names():
        n = 0
        with (out_dir / f"{name}.csv").open("wb") as fh:
            for chunk, rows in _csv_chunks(engine, name, f):
                fh.write(chunk)
                n += rows
        if parquet:
            with (out_dir / f"{name}.parquet").open("wb") as fh:
                write_parquet(engine, name, fh, f)
        counts[name] = n
        logger.info("exported %s: %d rows", name, n)
    return counts


class _Pipe(io.RawIOBase):
    """An unseekable sink that hands out what was written so far (``zipfile`` streams into it)."""

    def __init__(self) -> None:
        self._chunks: list[bytes] = []
        self._pos = 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        data = bytes(b)
        self._chunks.append(data)
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def drain(self) -> bytes:
        out = b"".join(self._chunks)
        self._chunks = []
        return out


README_NAME = "README.txt"


def _readme(f: ExportFilter) -> str:
    scope = f"study {f.study}" if f.study is not None else "every study"
    demo = "demo studies included" if f.include_demo else "demo studies left out"
    return (
        f"TGLD Lab export of {scope} ({demo}), made {iso_utc(dt.datetime.now(dt.UTC))}.\n"
        "Every table is here as CSV and as Parquet; dictionary.csv describes every column.\n"
        "pandas:  pd.read_parquet('trials.parquet')   or   pd.read_csv('trials.csv', dtype={'seed': str})\n"
        "R:       arrow::read_parquet('trials.parquet')   or   read.csv('trials.csv', colClasses=c(seed='character'))\n"
    )


def iter_zip(engine: Engine, f: ExportFilter = ExportFilter(), *, parquet: bool = True) -> Iterator[bytes]:
    """The whole export as one zip (every table as CSV and Parquet, the dictionary, a README), streamed."""
    pipe = _Pipe()
    with zipfile.ZipFile(pipe, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(README_NAME, _readme(f))
        yield pipe.drain()
        for name in table_names():
            with zf.open(f"{name}.csv", "w", force_zip64=True) as member:
                for chunk in iter_csv_bytes(engine, name, f):
                    member.write(chunk)
                    out = pipe.drain()
                    if out:
                        yield out
            if parquet:
                with zf.open(f"{name}.parquet", "w", force_zip64=True) as member:
                    write_parquet(engine, name, _Tell(member), f)
                yield pipe.drain()
    yield pipe.drain()


class _Tell(io.RawIOBase):
    """A zip member that counts what was written (pyarrow asks where it is) and passes it on."""

    def __init__(self, member: IO[bytes]) -> None:
        self._member = member
        self._n = 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        n = self._member.write(bytes(b))
        self._n += n
        return n

    def tell(self) -> int:
        return self._n


def write_zip(engine: Engine, path: Path, f: ExportFilter = ExportFilter(), *, parquet: bool = True) -> int:
    """Write ``iter_zip`` to ``path``; returns its size in bytes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with path.open("wb") as fh:
        for chunk in iter_zip(engine, f, parquet=parquet):
            fh.write(chunk)
            n += len(chunk)
    return n
