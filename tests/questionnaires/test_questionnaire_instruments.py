"""Instrument files: every shipped one loads, and the schema rejects bad files
with a message naming the file, the field and the reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from questionnaires import (
    INSTRUMENTS_DIR,
    STATUS_DRAFT,
    STATUS_PUBLISHED,
    InstrumentError,
    list_instruments,
    load_instrument,
)
from questionnaires.instrument import ChoiceItem, LikertItem, NumberItem

SHIPPED = ["consent", "dbq_aggressive_violations", "demographics", "jian_trust"]


def test_list_instruments_finds_the_shipped_files() -> None:
    assert list_instruments() == SHIPPED


@pytest.mark.parametrize("iid", SHIPPED)
def test_every_shipped_instrument_loads(iid: str) -> None:
    ins = load_instrument(iid)
    assert ins.id == iid
    assert ins.status in (STATUS_PUBLISHED, STATUS_DRAFT)
    # Published wording must say where it comes from.
    if ins.status == STATUS_PUBLISHED:
        assert ins.citation


def test_load_by_path_equals_load_by_id() -> None:
    assert load_instrument(INSTRUMENTS_DIR / "jian_trust.yaml") == load_instrument("jian_trust")
    assert load_instrument(str(INSTRUMENTS_DIR / "jian_trust.yaml")) == load_instrument("jian_trust")


def test_jian_checklist_has_the_published_structure() -> None:
    ins = load_instrument("jian_trust")
    items = ins.likert_items
    assert len(items) == 12
    assert ins.scale is not None and (ins.scale.min, ins.scale.max) == (1, 7)
    assert ins.scale.anchors[1] == "not at all" and ins.scale.anchors[7] == "extremely"
    assert [i.reverse for i in items] == [True] * 5 + [False] * 7
    assert [i.subscale for i in items] == ["distrust"] * 5 + ["trust"] * 7
    assert "deceptive" in items[0].text and "familiar" in items[11].text
    # The file must say that "the system" was adapted.
    assert ins.adaptation and "automated vehicle" in ins.adaptation


def test_dbq_scale_is_the_three_attributed_items_on_1_to_6() -> None:
    ins = load_instrument("dbq_aggressive_violations")
    assert ins.status == STATUS_PUBLISHED
    assert "Lawton" in (ins.citation or "")
    assert len(ins.likert_items) == 3 and not any(i.reverse for i in ins.likert_items)
    assert ins.scale is not None and (ins.scale.min, ins.scale.max) == (1, 6)
    assert ins.scale.anchors[1] == "never" and ins.scale.anchors[6] == "nearly all the time"


def test_demographics_ranges_and_gender_options() -> None:
    ins = load_instrument("demographics")
    age, gender, licensed, mileage = ins.items
    assert isinstance(age, NumberItem) and (age.min, age.max, age.integer) == (16, 100, True)
    assert isinstance(licensed, NumberItem) and (licensed.min, licensed.max) == (0, 80)
    assert isinstance(mileage, NumberItem) and (mileage.min, mileage.max, mileage.unit) == (0, 200000, "km")
    assert isinstance(gender, ChoiceItem) and "prefer_not_to_say" in gender.values
    assert not ins.is_scored and ins.is_draft


def test_unknown_id_lists_the_known_ones() -> None:
    with pytest.raises(InstrumentError, match=r"unknown instrument 'nope'.*jian_trust"):
        load_instrument("nope")


def test_unknown_key_is_named_with_the_item_id(write_instrument) -> None:
    def edit(raw):
        raw["items"][2]["min"] = 3

    with pytest.raises(InstrumentError) as exc:
        load_instrument(write_instrument("jian_trust", edit))
    assert "items[2] (id 'q03', type likert).min: unknown key" in str(exc.value)


def test_top_level_unknown_key_and_missing_key(write_instrument) -> None:
    def edit(raw):
        raw["colour"] = "red"
        del raw["scoring"]

    with pytest.raises(InstrumentError) as exc:
        load_instrument(write_instrument("jian_trust", edit))
    msg = str(exc.value)
    assert "colour: unknown key" in msg
    assert "scoring: required key is missing" in msg
    assert "jian_trust.yaml" in msg


def test_string_for_a_boolean_is_rejected_not_coerced(write_instrument) -> None:
    def edit(raw):
        raw["items"][0]["reverse"] = "yes"

    with pytest.raises(InstrumentError, match=r"items\[0\] \(id 'q01', type likert\)\.reverse"):
        load_instrument(write_instrument("jian_trust", edit))


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda r: r["items"][0].update(subscale="anger"), "undeclared subscale 'anger'"),
        (lambda r: r["items"][1].update(id="q01"), "item ids must be unique"),
        (lambda r: r["scale"]["anchors"].update({9: "way off"}), "outside the scale 1..7"),
        (lambda r: r["scale"]["anchors"].pop(7), "both ends"),
        (lambda r: r["items"][0].update(required=False), "scored likert items must be required"),
        (lambda r: r.update(status="final"), "status: Input should be"),
        (lambda r: r.update(citation=None), "must cite its source"),
        (lambda r: r.update(id="other"), "does not match the file name"),
        (lambda r: r.pop("scale"), "scale: required because the instrument has likert items"),
    ],
)
def test_cross_field_rules(write_instrument, edit, needle: str) -> None:
    with pytest.raises(InstrumentError, match=needle):
        load_instrument(write_instrument("jian_trust", edit))


def test_number_item_needs_min_below_max(write_instrument) -> None:
    def edit(raw):
        raw["items"][0]["min"] = 200

    with pytest.raises(InstrumentError, match=r"items\[0\] \(id 'age_years', type number\): need min < max"):
        load_instrument(write_instrument("demographics", edit))


def test_duplicate_yaml_key_is_rejected(tmp_path: Path) -> None:
    text = (INSTRUMENTS_DIR / "jian_trust.yaml").read_text(encoding="utf-8")
    path = tmp_path / "jian_trust.yaml"
    path.write_text(text + "\ntitle: again\n", encoding="utf-8")
    with pytest.raises(InstrumentError, match="duplicate key 'title'"):
        load_instrument(path)


def test_file_that_is_not_a_mapping(tmp_path: Path) -> None:
    path = tmp_path / "x.yaml"
    path.write_text("- just\n- a list\n", encoding="utf-8")
    with pytest.raises(InstrumentError, match="must hold a mapping"):
        load_instrument(path)


def test_lab_directory_is_used_for_ids(instruments_dir: Path) -> None:
    (instruments_dir / "jian_trust.yaml").unlink()
    assert "jian_trust" not in list_instruments(instruments_dir)
    with pytest.raises(InstrumentError, match="unknown instrument 'jian_trust'"):
        load_instrument("jian_trust", directory=instruments_dir)
    assert isinstance(load_instrument("dbq_aggressive_violations", directory=instruments_dir).items[0], LikertItem)
