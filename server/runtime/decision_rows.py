"""Decision-row compaction: a controller decision's long-format rows as the short lists ``decisions.rows`` keeps."""

from __future__ import annotations

import math

from tgld.controllers import DecisionRecord

DECISION_ROW_FIELDS = ("candidate_action", "candidate_gap", "quantity", "value")
"""What ``decisions.rows`` keeps of each long-format row; the rest repeats the decision's own columns."""


def compact_decision_rows(record: DecisionRecord) -> list[list[object]]:
    """The record's ``to_rows()`` as [candidate_action, candidate_gap, quantity, value] lists.

    Non-finite values become None (PostgreSQL's JSON refuses NaN).
    """
    out: list[list[object]] = []
    for r in record.to_rows():
        v = r["value"]
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out.append([r["candidate_action"], r["candidate_gap"], r["quantity"], v])
    return out
