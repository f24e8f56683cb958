"""The batched writer's queue: its records (an op, a pending batch, a quarantined row), the values it
computes at flush time (``Deferred``), and how a batch's ops are written in one transaction.

The flush order (parent inserts, the other inserts table by table, then updates in arrival order) is
``Pending.ops``; the writer itself, its thread and its failure handling are ``server.persistence``.
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from sqlalchemy import Connection, Engine, insert, update

from server.models import Base

PARENT_TABLES = ("trials",)
"""Tables whose rows other queued rows refer to; inserted first."""


class Deferred:
    """A column value computed by the writer thread at flush time, off the tick's critical path.

    ``fn`` must be pure and must only read immutable data (e.g. turn a frozen
    decision record into its long-format rows).
    """

    __slots__ = ("fn",)

    def __init__(self, fn: Callable[[], Any]) -> None:
        self.fn = fn

    def __repr__(self) -> str:
        return f"Deferred({self.fn!r})"


def resolve_row(row: Mapping[str, Any]) -> Mapping[str, Any]:
    if not any(isinstance(v, Deferred) for v in row.values()):
        return row
    return {k: (v.fn() if isinstance(v, Deferred) else v) for k, v in row.items()}


def resolve(rows: list[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    if not rows or not any(isinstance(v, Deferred) for v in rows[0].values()):
        return rows
    return [resolve_row(r) for r in rows]


@dataclass(frozen=True, slots=True)
class Op:
    """One queued write: an insert of ``row`` into ``table``, or an update of row ``pk`` to ``row``."""

    kind: Literal["insert", "update"]
    table: str
    row: Mapping[str, Any]
    pk: Any = None
    where: Mapping[str, Any] | None = None
    """An update's guard: it applies only where these columns hold these values."""


@dataclass(frozen=True, slots=True)
class Quarantined:
    op: Op
    error: str


@dataclass(frozen=True, slots=True)
class Update:
    table: str
    pk: Any
    values: Mapping[str, Any]
    where: Mapping[str, Any] | None


@dataclass(slots=True)
class Pending:
    inserts: dict[str, list[Mapping[str, Any]]] = field(default_factory=dict)
    updates: list[Update] = field(default_factory=list)
    callbacks: list[Callable[[Engine], None]] = field(default_factory=list)
    n_rows: int = 0
    oldest_s: float | None = None

    def ops(self) -> list[Op]:
        """Every write in flush order: parent inserts, the other inserts, then the updates."""
        order = [t for t in PARENT_TABLES if t in self.inserts] + [t for t in self.inserts if t not in PARENT_TABLES]
        out = [Op("insert", name, row) for name in order for row in self.inserts[name]]
        out.extend(Op("update", u.table, u.values, u.pk, u.where) for u in self.updates)
        return out

    @classmethod
    def of_ops(cls, ops: Iterable[Op], callbacks: list[Callable[[Engine], None]], oldest_s: float | None) -> Pending:
        p = cls(callbacks=list(callbacks), oldest_s=oldest_s)
        for op in ops:
            if op.kind == "insert":
                p.inserts.setdefault(op.table, []).append(op.row)
            else:
                p.updates.append(Update(op.table, op.pk, op.row, op.where))
            p.n_rows += 1
        p.n_rows += len(p.callbacks)
        return p


def quarantine_record(q: Quarantined, now: dt.datetime) -> dict[str, Any]:
    op = q.op
    payload = {k: (repr(v) if isinstance(v, Deferred) else v) for k, v in op.row.items()}
    return {
        "created_at": now,
        "table_name": op.table,
        "operation": op.kind,
        "row_pk": None if op.pk is None else str(op.pk),
        # default=repr: whatever the row held (a datetime, an int too large for SQL) is kept readably.
        "row_json": json.dumps(payload, default=repr, sort_keys=True),
        "error": q.error,
    }


def update_row(
    conn: Connection, name: str, pk: Any, values: Mapping[str, Any], where: Mapping[str, Any] | None
) -> None:
    tbl = Base.metadata.tables[name]
    (pk_col,) = tbl.primary_key.columns
    stmt = update(tbl).where(pk_col == pk)
    for col, value in (where or {}).items():
        stmt = stmt.where(tbl.c[col] == value)
    conn.execute(stmt.values(**values))


def write_ops(conn: Connection, ops: list[Op]) -> None:
    """Write ``ops`` in order, consecutive inserts into one table as one executemany."""
    tables = Base.metadata.tables
    i = 0
    while i < len(ops):
        op = ops[i]
        if op.kind == "update":
            update_row(conn, op.table, op.pk, op.row, op.where)
            i += 1
            continue
        j = i
        while j < len(ops) and ops[j].kind == "insert" and ops[j].table == op.table:
            j += 1
        conn.execute(insert(tables[op.table]), [resolve_row(o.row) for o in ops[i:j]])
        i = j
