"""The study dataset: tidy tables (one row per observation, SI units in the column names) as CSV and Parquet.

The same tables come from ``tgld export --out DIR`` (``--zip`` for one file)
and from ``GET /api/admin/export/{table}.csv`` and ``/api/admin/export.zip``.
Each table is a SELECT joined to the session, participant and study so that
every row stands alone. ``dictionary`` describes every column (type, unit in
the name, meaning).

One trials schema: ``trials`` uses the names and codes of ``tgld simulate``'s
``trials.csv`` (``participant`` code, ``style`` D/N/A, ``trust_group`` H/L,
``group`` D-H, the ``tgld.metrics`` columns, ``final_p_j``) and adds the
live study's own columns; it never renames one (docs/export.md).

Cells: text cells are guarded against spreadsheet formulas
(``server.tidy.guard_text``), times are ISO 8601 UTC with ``Z``, ids and
seeds that are not small integers are strings, and decisions are tidy
(``decisions``: one row per decision; ``decision_values``: one row per
quantity, the action and response labels split into their own columns).

Selection: ``ExportFilter`` keeps one study (``study``) and leaves out demo
studies (``studies.is_demo``) unless ``include_demo``. Every table streams:
rows are fetched ``CHUNK_ROWS`` at a time and written as they come.

Modules: ``cells`` (column types, the text guard, timestamps and bools per
format), ``queries`` (the SELECTs, row builders and ``ExportFilter``),
``tables`` (the table registry ``TABLES``), ``guard`` (refuse an export behind
a failed flush, warn of quarantined rows), ``dictionary`` (the data
dictionary, of ``tgld simulate`` too), ``batches`` (reading a table in
cleaned batches) and ``writers`` (CSV, Parquet, folder and zip). Every name
is re-exported here: import from ``server.export``.
"""

from __future__ import annotations

from server.export.batches import CHUNK_ROWS, header, iter_batches, iter_rows
from server.export.cells import TYPES, Column
from server.export.dictionary import (
    DICTIONARY_COLUMNS,
    DICTIONARY_NAME,
    SIMULATE_ONLY,
    SIMULATE_TABLES,
    dictionary_rows,
    simulate_column,
    write_simulate_dictionary,
)
from server.export.guard import (
    WARNING_HEADER,
    UnwrittenRowsError,
    checked_headers,
    quarantine_warning,
    refuse_if_unwritten,
)
from server.export.queries import STYLE_CODES, TRIAL_PARAM, TRUST_GROUP_CODES, AnySelect, ExportFilter
from server.export.tables import TABLES, TRIAL_COLUMNS, RowFn, Table
from server.export.writers import (
    PARQUET_BATCH_ROWS,
    README_NAME,
    iter_csv,
    iter_csv_bytes,
    iter_zip,
    table_names,
    write_all,
    write_parquet,
    write_zip,
)
from server.tidy import guard_text, iso_utc, split_action, split_quantity

__all__ = [
    "WARNING_HEADER",
    "UnwrittenRowsError",
    "checked_headers",
    "quarantine_warning",
    "refuse_if_unwritten",
    "CHUNK_ROWS",
    "DICTIONARY_COLUMNS",
    "DICTIONARY_NAME",
    "PARQUET_BATCH_ROWS",
    "README_NAME",
    "SIMULATE_ONLY",
    "SIMULATE_TABLES",
    "STYLE_CODES",
    "TABLES",
    "TRIAL_COLUMNS",
    "TRIAL_PARAM",
    "TRUST_GROUP_CODES",
    "TYPES",
    "AnySelect",
    "Column",
    "ExportFilter",
    "RowFn",
    "Table",
    "dictionary_rows",
    "guard_text",
    "header",
    "iso_utc",
    "iter_batches",
    "iter_csv",
    "iter_csv_bytes",
    "iter_rows",
    "iter_zip",
    "simulate_column",
    "split_action",
    "split_quantity",
    "table_names",
    "write_all",
    "write_parquet",
    "write_simulate_dictionary",
    "write_zip",
]
