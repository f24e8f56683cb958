"""The paper-fidelity table: the shipped paper values load, and rows compare the right statistic."""

from __future__ import annotations

import math

import pytest

from tgld.errors import ParameterError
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


def test_a_missed_cell_says_why_with_the_limit_and_a_measurement_by_gap():
    pv = PaperValues(
        0.2, (PaperValue("D-H", "min_distance_m", "minimum", 20.0, 20.0, 20.0, "test", "the start is too close"),)
    )
    rows = [dict(_row("D-H", x), gap_taken=g) for x, g in ((10.0, "AV2|HV1"), (12.0, "AV2|HV1"), (40.0, "AV3|-"))]
    (r,) = fidelity_rows(rows, pv)
    assert not r.within
    assert r.why == "the start is too close Measured: minimum by gap taken: AV2|HV1 10 (n=2), AV3|- 40 (n=1)."
    assert r.as_row()["why"] == r.why


def test_a_cell_within_tolerance_has_no_why_and_rows_without_gaps_give_the_limit_alone():
    pv = PaperValues(0.2, (PaperValue("D-H", "min_distance_m", "median", 20.0, 20.0, 20.0, "test", "a limit"),))
    (inside,) = fidelity_rows([dict(_row("D-H", 20.0), gap_taken="AV2|HV1")], pv)
    assert inside.within and inside.why == ""
    (live,) = fidelity_rows([_row("D-H", 5.0)], pv)  # a live export has no gap_taken column
    assert not live.within and live.why == "a limit"


def test_the_jerk_share_is_explained_by_both_jerks():
    pv = PaperValues(0.2, (PaperValue("all", "sv_jerk_below_hv", "share", 1.0, 1.0, 1.0, "test"),))
    rows = [
        {"controller": "tgld", "group": "D-H", "max_jerk_sv_mps3": 2.0, "max_jerk_hv_mps3": hv, "trust_group": "H"}
        for hv in (1.0, 1.5, 3.0)
    ]
    (r,) = fidelity_rows(rows, pv)
    assert r.ours == pytest.approx(1 / 3) and not r.within
    assert r.why == "Measured: median max jerk SV 2, HV 1.5 m/s^3."


def test_the_shipped_values_document_the_limits_of_the_cells_that_miss():
    limits = {(v.group, v.metric): v.limit for v in load_paper_values().values if v.limit}
    assert {("D-H", "min_thw_s"), ("all", "sv_jerk_below_hv"), ("A-H", "avg_speed_hv_mps")} <= set(limits)


def test_an_unknown_key_in_a_value_is_a_clear_error(tmp_path):
    bad = tmp_path / "pv.toml"
    bad.write_text(
        'tolerance = 0.2\n[[value]]\ngroup = "D-H"\nmetric = "m"\nstatistic = "median"\nvalue = 1.0\n'
        'source = "s"\nlimits = "typo"\n'
    )
    with pytest.raises(ParameterError, match="limits"):
        load_paper_values(bad)
