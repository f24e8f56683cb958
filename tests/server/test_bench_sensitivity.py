"""``tgld bench sensitivity``: the TGLD study with p_j held low and high, through the real study code."""

from __future__ import annotations

import pytest

from server.benches.sensitivity import measure
from server.cli import main


def test_the_bench_pairs_the_same_cells_at_both_levels_and_reports_each_target() -> None:
    r = measure(participants=3, trials=1, seed=1400, jobs=1)
    f = r.figures_
    assert f.n_pairs == 3
    assert sum(f.low.gaps.values()) == sum(f.high.gaps.values()) == 3
    names = [fig.name for fig in r.figures()]
    assert names[0] == "gap taken differs" and "collisions (both levels)" in names
    # Every figure with a target says whether it was met.
    assert all(
        fig.met is not None
        for fig in r.figures()
        if fig.target and fig.name != "SV faster: paired Wilcoxon one-sided p"
    )


def test_the_same_level_twice_changes_nothing() -> None:
    r = measure(participants=2, trials=1, seed=1400, p_low=0.5, p_high=0.5 + 1e-12, jobs=1)
    assert r.figures_.gap_differs == 0


def test_bad_levels_are_refused_with_a_clear_error() -> None:
    with pytest.raises(ValueError, match="low < high"):
        measure(participants=2, trials=1, seed=0, p_low=0.9, p_high=0.1, jobs=1)
    with pytest.raises(ValueError, match="at least 1"):
        measure(participants=0, trials=1, seed=0, jobs=1)


def test_the_cli_prints_the_registered_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sensitivity", "--participants", "2", "--trials", "1", "--seed", "1400", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "| gap taken differs |" in out and "SV faster: paired Wilcoxon one-sided p" in out
