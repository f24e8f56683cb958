"""Cell-level rules of every exported table, shared by ``tgld export`` and ``tgld simulate``.

- ``guard_text``: the OWASP rule against spreadsheet formula injection: a text
  cell that starts with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return
  gets a leading ``'``. Numbers are written as numbers and are not text cells.
- ``iso_utc``: ISO 8601 UTC with a ``Z``, whatever the database returned
  (SQLite drops the zone, PostgreSQL gives ``+00:00``).
- ``split_action`` / ``split_quantity``: the pure core labels a game action
  ``a=+0.0,c=keep`` and a response probability ``p_fv_a=+1.0``; a tidy table
  has one variable per column, so the export splits them into the action
  kind, the option's acceleration and lane choice, and the quantity's name
  and the response it is about. ``tidy_decision_row`` applies both to one
  long-format row of ``DecisionRecord.to_rows()``.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from collections.abc import Mapping
from typing import Any, NamedTuple

FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")
"""First characters that make a spreadsheet read a cell as a formula (OWASP CSV injection)."""
GAME_ACTION = "game"
"""Action kind of a game option ``a=<accel>,c=<lane choice>``."""
_ACTION_RE = re.compile(r"^a=(?P<a>[+-]?\d+(?:\.\d+)?),c=(?P<c>[a-z_]+)$")
_QUANTITY_RE = re.compile(r"^(?P<q>.+)_a=(?P<r>[+-]?\d+(?:\.\d+)?)$")


def guard_text(value: str) -> str:
    """``value`` with a leading ``'`` when a spreadsheet would read it as a formula."""
    return "'" + value if value.startswith(FORMULA_PREFIXES) else value


def iso_utc(when: dt.datetime | None) -> str | None:
    """``when`` as ISO 8601 UTC ending in ``Z`` (a naive time is UTC: SQLite returns stored UTC times naive)."""
    if when is None:
        return None
    aware = when if when.tzinfo is not None else when.replace(tzinfo=dt.UTC)
    return aware.astimezone(dt.UTC).replace(tzinfo=None).isoformat(timespec="microseconds") + "Z"


class ActionParts(NamedTuple):
    """An action label split into its variables."""

    action: str
    """Action kind: ``game`` for a game option, else the label (follow, merge, wait, abort, ...)."""
    option_accel_mps2: float | None
    """Acceleration of the game option [m/s^2]; None for other actions."""
    option_lane: str | None
    """Lane choice of the game option (keep, left); None for other actions."""


class QuantityParts(NamedTuple):
    """A quantity name split into its variables."""

    quantity: str
    """Name of the quantity (``p_fv`` for ``p_fv_a=+1.0``)."""
    response_accel_mps2: float | None
    """The response the quantity is about (the FV's acceleration) [m/s^2]; None for others."""


def split_action(label: str) -> ActionParts:
    """``a=+0.0,c=keep`` -> (game, 0.0, keep); any other label -> (label, None, None)."""
    m = _ACTION_RE.match(label)
    if m is None:
        return ActionParts(label, None, None)
    return ActionParts(GAME_ACTION, float(m["a"]), m["c"])


def split_quantity(name: str) -> QuantityParts:
    """``p_fv_a=+1.0`` -> (p_fv, 1.0); any other name -> (name, None)."""
    m = _QUANTITY_RE.match(name)
    if m is None:
        return QuantityParts(name, None)
    return QuantityParts(m["q"], float(m["r"]))


TIDY_DECISION_COLUMNS = (
    "t_s",
    "tick",
    "controller",
    "p_j",
    "gamma",
    "chosen_action",
    "chosen_option_accel_mps2",
    "chosen_option_lane",
    "chosen_gap",
    "accel_mps2",
    "lane_change",
    "blinker",
    "override",
    "candidate_action",
    "candidate_option_accel_mps2",
    "candidate_option_lane",
    "candidate_gap",
    "quantity",
    "response_accel_mps2",
    "value",
)
"""Columns of ``tidy_decision_row``: ``tgld.controllers.DECISION_COLUMNS`` with the labels split."""


def tidy_decision_row(row: Mapping[str, Any]) -> dict[str, Any] | None:
    """One ``DecisionRecord.to_rows()`` row in tidy form; None for the placeholder row of a record without
    quantities (its ``quantity`` is empty: the decision itself is a row of the export's ``decisions`` table)."""
    if row["quantity"] == "":
        return None
    chosen = split_action(str(row["chosen_action"]))
    cand = split_action(str(row["candidate_action"])) if row["candidate_action"] else ActionParts("", None, None)
    q = split_quantity(str(row["quantity"]))
    value = row["value"]
    return {
        "t_s": row["t_s"],
        "tick": row["tick"],
        "controller": row["controller"],
        "p_j": row["p_j"],
        "gamma": row["gamma"],
        "chosen_action": chosen.action,
        "chosen_option_accel_mps2": chosen.option_accel_mps2,
        "chosen_option_lane": chosen.option_lane,
        "chosen_gap": row["chosen_gap"],
        "accel_mps2": row["accel_mps2"],
        "lane_change": int(row["lane_change"]),
        "blinker": row["blinker"],
        "override": row["override"],
        "candidate_action": cand.action,
        "candidate_option_accel_mps2": cand.option_accel_mps2,
        "candidate_option_lane": cand.option_lane,
        "candidate_gap": row["candidate_gap"],
        "quantity": q.quantity,
        "response_accel_mps2": q.response_accel_mps2,
        "value": None if isinstance(value, float) and math.isnan(value) else value,
    }
