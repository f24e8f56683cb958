"""Decision-row compaction: a controller decision's long-format rows as the short lists ``decisions.rows`` keeps."""

from __future__ import annotations

from server.trial_metrics import encode_value
from tgld.controllers import DecisionRecord

DECISION_ROW_FIELDS = ("candidate_action", "candidate_gap", "quantity", "value")
"""What ``decisions.rows`` keeps of each long-format row; the rest repeats the decision's own columns."""


def compact_decision_rows(record: DecisionRecord) -> list[list[object]]:
    """The record's ``to_rows()`` as [candidate_action, candidate_gap, quantity, value] lists.

    Non-finite values are kept as the strings ``"inf"``, ``"-inf"`` and ``"nan"``
    (``trial_metrics.encode_value``): PostgreSQL's JSON refuses NaN, and an infinite gap
    (no vehicle ahead) is a value, not a missing one. The export decodes them.
    """
    return [
        [r["candidate_action"], r["candidate_gap"], r["quantity"], encode_value(r["value"])] for r in record.to_rows()
    ]
