"""The paper-fidelity table: the shipped paper values load, and rows compare the right statistic."""

from __future__ import annotations

import math

import pytest

from tgld.fidelity import PaperValue, PaperValues, fidelity_rows, load_paper_values


def test_shipped_paper_values_load_with_sources():
    pv = load_paper_values()
    assert pv.tolerance == pytest.approx(0.2)
    assert all(v.source for v in pv.values)
    assert any(v.group == "D-H" and v.metric == "min_distance_m" and v.value == pytest.approx(20.94) for v in pv.values)


def _row(group: str, x: float, controller: str = "tgld") -> dict[str, object]:
    return {"controller": controller, "group": group, "min_distance_m": x, "trust_group": group[-1]}


def test_median_within_and_outside_tolerance():
    pv = PaperValues(0.2, (PaperValue("D-H", "min_distance_m", "median", 20.0, 20.0, 20.0, "test"),))
    (inside,) = fidelity_rows([_row("D-H", x) for x in (18.0, 19.0, 23.0)], pv)
    assert inside.median == pytest.approx(19.0) and inside.within and inside.n == 3
    (outside,) = fidelity_rows([_row("D-H", x) for x in (10.0, 11.0, 12.0)], pv)
    assert not outside.within


def test_other_controllers_and_groups_do_not_count_and_empty_groups_are_not_within():
    pv = PaperValues(0.2, (PaperValue("A-L", "min_distance_m", "minimum", 5.0, 5.0, 5.0, "test"),))
    (r,) = fidelity_rows([_row("A-L", 5.0, "baseline"), _row("D-H", 5.0)], pv)
    assert r.n == 0 and not r.within and math.isnan(r.median)


def test_range_and_share():
    pv = PaperValues(
        0.2,
        (
            PaperValue("all", "min_distance_m", "range", 15.0, 10.0, 20.0, "test"),
            PaperValue("all", "trust_high", "share", 0.5, 0.5, 0.5, "test"),
        ),
    )
    rng_row, share = fidelity_rows([_row("D-H", 23.0), _row("A-L", 24.0)], pv)
    assert rng_row.within  # 23.5 <= 20 * 1.2
    assert share.ours == pytest.approx(0.5) and share.within
