"""A live study on each database backend: driven over the participant websocket, stored, exported whole.

The PostgreSQL variant is the issue-15 check that a real drive and an export work on PostgreSQL,
not only on SQLite (``db_url`` runs it on both; see ``tests/conftest.py``).
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import pytest

from server.cli import main
from tests.server.live_study import LiveParticipant, run_live_study


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_a_live_study_is_stored_and_exported_whole(tmp_path: Path, db_url: str) -> None:
    run_live_study(tmp_path / "study", db_url, [LiveParticipant("P001", "low", ("high", "low"))])
    out = tmp_path / "export"
    assert main(["export", "--out", str(out), "--database-url", db_url]) == 0
    trials = _rows(out / "trials.csv")
    assert [t["kind"] for t in trials] == ["practice", "trial", "trial"], trials
    assert all(t["status"] != "interrupted" and int(t["ticks"]) > 0 for t in trials)
    ticks_of: dict[tuple[str, str], set[int]] = defaultdict(set)
    for r in _rows(out / "samples.csv"):
        ticks_of[(r["trial_id"], r["vid"])].add(int(r["tick"]))
    for t in trials:
        vids = [vid for (tid, vid) in ticks_of if tid == t["trial_id"]]
        assert len(vids) >= 2, t
        for vid in vids:  # every tick (the initial state 0 to the last) stored for every vehicle: no row lost
            assert ticks_of[(t["trial_id"], vid)] == set(range(int(t["ticks"]) + 1)), (t["trial_id"], vid)
    responses = _rows(out / "responses.csv")
    assert {"jian_trust"} <= {r["instrument"] for r in responses}, responses[:3]
