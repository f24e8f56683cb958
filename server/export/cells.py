"""Cells of the export: column types, the spreadsheet-formula guard of text, timestamps and bools per format."""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from server.tidy import guard_text, iso_utc

TYPES = ("string", "int", "float", "bool", "timestamp")
"""Column types of the dictionary: the Parquet type; in CSV a bool is 1/0 and a timestamp ISO 8601 UTC ``Z``."""


@dataclass(frozen=True, slots=True)
class Column:
    """One export column: its name (with unit), meaning and type."""

    name: str
    description: str
    type: str = "string"
    """One of ``TYPES``."""


_CACHE_MAX = 100_000
"""Distinct values a text column's guard remembers (codes, ids and labels repeat on every row)."""


class _TextGuard(dict[Any, Any]):
    """Guarded text of each value seen (codes, ids and labels repeat on every row): a lookup per cell."""

    def __missing__(self, v: Any) -> Any:
        g = None if v is None else (guard_text(v) if isinstance(v, str) else str(v))
        if len(self) >= _CACHE_MAX:  # free text (event details, answers): do not remember everything
            self.clear()
        self[v] = g
        return g


def _text_column(values: Iterable[Any], cache: _TextGuard) -> list[Any]:
    """Guarded text cells; ids and seeds that are not strings become strings."""
    return list(map(cache.__getitem__, values))


def _column_cleaner(columns: tuple[Column, ...], fmt: str) -> Callable[[list[Any]], list[Any]]:
    """Cleans one batch given as columns: guard text, stringify ids and seeds, times, bools as 1/0 in CSV."""
    caches: dict[int, _TextGuard] = {i: _TextGuard() for i, c in enumerate(columns) if c.type == "string"}

    def stamp(v: Any) -> Any:
        if fmt == "csv":
            return iso_utc(v)
        return None if v is None else (v if v.tzinfo is not None else v.replace(tzinfo=dt.UTC))

    def flag(v: Any) -> Any:
        return None if v is None else (int(bool(v)) if fmt == "csv" else bool(v))

    per_cell: dict[int, Callable[[Any], Any]] = {}
    for i, c in enumerate(columns):
        if c.type == "timestamp":
            per_cell[i] = stamp
        elif c.type == "bool":
            per_cell[i] = flag

    def clean(cols: list[Any]) -> list[Any]:
        out = list(cols)
        for i, cache in caches.items():
            out[i] = _text_column(out[i], cache)
        for i, fn in per_cell.items():
            out[i] = [fn(v) for v in out[i]]
        return out

    return clean
