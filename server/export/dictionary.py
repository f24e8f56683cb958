"""The data dictionary: of the export (``dictionary`` table) and of ``tgld simulate``'s CSV tables."""

from __future__ import annotations

import csv
import logging
from collections.abc import Iterator
from pathlib import Path

from server.export.cells import Column
from server.export.tables import TABLES
from server.tidy import guard_text

logger = logging.getLogger(__name__)

DICTIONARY_NAME = "dictionary"
"""Name of the data dictionary table."""

DICTIONARY_COLUMNS = ("table", "table_description", "column", "type", "column_description")
"""Columns of the data dictionary (the same for the export and for ``tgld simulate``)."""


def dictionary_rows() -> Iterator[tuple[str, str, str, str, str]]:
    """(table, table_description, column, type, column_description) for every export column."""
    for t in TABLES.values():
        for c in t.columns:
            yield t.name, t.description, c.name, c.type, c.description


# -- the data dictionary of ``tgld simulate`` ---------------------------------------------------

SIMULATE_TABLES = {
    "trials": "one row per simulated trial",
    "samples": "one row per vehicle per sampled tick (every --sample-every-th tick)",
    "decisions": "one row per quantity of each SV decision (long format)",
    "events": "one row per trial event",
}
"""The CSV tables ``tgld simulate`` writes, and what one of their rows is."""
SIMULATE_ONLY = frozenset({"participant_index", "trust_latent", "ticks"})
"""``trials`` columns of ``tgld simulate`` that the live export need not have (contracts: simulate only)."""

_SIM_COLUMNS: dict[tuple[str, str], Column] = {
    (t, c.name): c
    for t, cs in {
        "trials": (
            Column("trial_id", "trial number in the run, from 0 (design order)"),
            Column("participant_index", "0-based index of the synthetic participant", "int"),
            Column(
                "trust_latent",
                "latent trust of the synthetic participant in this trial (ground truth; a live "
                "study has only the questionnaire) [-]",
                "float",
            ),
            Column("trust_group", "H or L: high or low trust of this trial against the threshold (tgld.study)"),
            Column(
                "seed",
                "study seed (--seed); each trial's generators are seeded from (seed, participant_index, "
                "trial) only, so the controllers are paired",
            ),
            Column("ticks", "simulation ticks of the trial", "int"),
            Column("final_p_j", "trust estimate at the merge (else at the end) [-] (paper eq. 1)", "float"),
        ),
        "samples": (Column("trial_id", "trial number (trials.trial_id)"),),
        "events": (Column("trial_id", "trial number (trials.trial_id)"),),
        "decisions": (
            Column("trial_id", "trial number (trials.trial_id)"),
            Column(
                "chosen_action",
                "action executed: a game option a=<acceleration m/s^2>,c=<keep|left>, or follow, "
                "approach, wait, merge, changing, abort (server.tidy.split_action splits it)",
            ),
            Column(
                "candidate_action",
                "evaluated option, labelled like chosen_action (empty for decision-level quantities)",
            ),
            Column(
                "quantity",
                "name of the quantity; p_fv_a=<r> is the predicted probability of the FV response r "
                "[m/s^2] (server.tidy.split_quantity splits it)",
            ),
        ),
    }.items()
    for c in cs
}


def simulate_column(table: str, column: str) -> Column | None:
    """The dictionary entry of a ``tgld simulate`` column: its own, else the export's of the same name."""
    if (table, column) in _SIM_COLUMNS:
        return _SIM_COLUMNS[(table, column)]
    sources = {
        "trials": ("trials",),
        "samples": ("samples",),
        "events": ("events",),
        "decisions": ("decisions", "decision_values"),
    }.get(table, ())
    for src in sources:
        for c in TABLES[src].columns:
            if c.name == column:
                return c
    return None


def write_simulate_dictionary(out_dir: Path) -> list[tuple[str, str]]:
    """Write ``dictionary.csv`` (the export's format) for the ``tgld simulate`` tables found in ``out_dir``.

    Reads each table's header, so it describes the columns as written.
    Returns the (table, column) pairs it has no description for (each is
    logged; the test suite keeps this empty).
    """
    missing: list[tuple[str, str]] = []
    with (out_dir / f"{DICTIONARY_NAME}.csv").open("w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(DICTIONARY_COLUMNS)
        for table, desc in SIMULATE_TABLES.items():
            path = out_dir / f"{table}.csv"
            if not path.exists():
                continue
            with path.open(encoding="utf-8", newline="") as t:
                cols = next(csv.reader(t), [])
            for name in cols:
                c = simulate_column(table, name)
                if c is None:
                    logger.warning("dictionary: no description of %s.%s (add it to server.export)", table, name)
                    missing.append((table, name))
                    c = Column(name, "", "string")
                w.writerow([guard_text(v) for v in (table, desc, name, c.type, c.description)])
    return missing
