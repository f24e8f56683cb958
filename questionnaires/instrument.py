"""Instrument files: the schema, and loading by id or path.

An instrument is one YAML file in ``questionnaires/instruments/`` (or a lab's
own directory). pydantic validates it on load: unknown keys, wrong types,
out-of-range values, and cross-field rules (anchors inside the scale, declared
subscales, scored items required). Every problem raises ``InstrumentError``
naming the file, the field path (with the item id) and the reason.

The validated ``Instrument`` is a frozen pydantic model rather than a
dataclass copy: it *is* the schema, and ``model_dump(mode="json")`` gives the
server the page definition without a second mapping to keep in sync.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from questionnaires._files import load_validated
from questionnaires.errors import InstrumentError

logger = logging.getLogger(__name__)

INSTRUMENTS_DIR = Path(__file__).resolve().parent / "instruments"
"""Directory of the shipped instrument files."""

STATUS_PUBLISHED = "published wording"
"""Status of an instrument whose item wording is taken from a cited publication."""
STATUS_DRAFT = "lab draft, edit before use"
"""Status of an instrument whose wording is the lab's own and must be reviewed before a study."""

_ID_PATTERN = r"^[a-z][a-z0-9_]*$"
# strict: a YAML typo like `required: "yes"` must fail, not be coerced.
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)

Id = Annotated[str, Field(pattern=_ID_PATTERN, max_length=64)]
Text = Annotated[str, Field(min_length=1)]


class Scale(BaseModel):
    """A Likert response scale: ``points`` consecutive integers from ``min``."""

    model_config = _STRICT
    points: int = Field(ge=2, le=11)
    min: int = Field(default=1, ge=0, le=1)
    anchors: dict[int, Text]

    @property
    def max(self) -> int:
        """Value of the highest point."""
        return self.min + self.points - 1

    @model_validator(mode="after")
    def _anchors_on_scale(self) -> Scale:
        outside = sorted(k for k in self.anchors if not self.min <= k <= self.max)
        if outside:
            raise ValueError(f"anchors {outside} lie outside the scale {self.min}..{self.max}")
        if self.min not in self.anchors or self.max not in self.anchors:
            raise ValueError(f"anchors must label both ends of the scale ({self.min} and {self.max})")
        return self


class _ItemBase(BaseModel):
    model_config = _STRICT
    id: Id
    text: Text
    required: bool = True


class LikertItem(_ItemBase):
    """A rating on the instrument's ``scale``. Only Likert items are scored."""

    type: Literal["likert"]
    reverse: bool = False
    subscale: Id | None = None


class NumberItem(_ItemBase):
    """A number between ``min`` and ``max`` inclusive, in ``unit``."""

    type: Literal["number"]
    min: float
    max: float
    integer: bool = False
    unit: Text | None = None

    @model_validator(mode="after")
    def _range(self) -> NumberItem:
        if not self.min < self.max:
            raise ValueError(f"need min < max, got min={self.min} max={self.max}")
        return self


class ChoiceOption(BaseModel):
    """One option of a choice item: the stored ``value`` and the shown ``label``."""

    model_config = _STRICT
    value: Id
    label: Text


class ChoiceItem(_ItemBase):
    """One option out of ``options``; the answer is the option's ``value``."""

    type: Literal["choice"]
    options: list[ChoiceOption] = Field(min_length=2)

    @model_validator(mode="after")
    def _unique_values(self) -> ChoiceItem:
        values = [o.value for o in self.options]
        dupes = sorted({v for v in values if values.count(v) > 1})
        if dupes:
            raise ValueError(f"option values must be unique, repeated: {dupes}")
        return self

    @property
    def values(self) -> tuple[str, ...]:
        """The allowed answer values, in display order."""
        return tuple(o.value for o in self.options)


class TextItem(_ItemBase):
    """Free text of at most ``max_length`` characters."""

    type: Literal["text"]
    max_length: int = Field(default=1000, ge=1, le=20000)


class CheckboxItem(_ItemBase):
    """A tick box (for example "I agree"). When required, it must be ticked."""

    type: Literal["checkbox"]


Item = Annotated[LikertItem | NumberItem | ChoiceItem | TextItem | CheckboxItem, Field(discriminator="type")]
"""Any item, told apart by its ``type``."""


class Subscale(BaseModel):
    """A subscale: the mean (or sum) of the Likert items naming it.

    ``apply_reverse`` says whether reverse-flagged items are reversed inside
    this subscale. Jian et al.'s distrust subscale is reported un-reversed, so
    a high distrust score means much distrust.
    """

    model_config = _STRICT
    id: Id
    title: Text
    apply_reverse: bool


class Scoring(BaseModel):
    """How the instrument is scored: the ``mean`` or ``sum`` of all Likert items
    after reversing, or ``none`` (demographics, consent)."""

    model_config = _STRICT
    method: Literal["mean", "sum", "none"]


class Instrument(BaseModel):
    """A validated instrument."""

    model_config = _STRICT
    id: Id
    version: int = Field(ge=1)
    title: Text
    status: Literal["published wording", "lab draft, edit before use"]
    citation: Text | None
    adaptation: Text | None = None
    instructions: Text
    scale: Scale | None = None
    items: list[Item] = Field(min_length=1)
    subscales: list[Subscale] = Field(default_factory=list)
    scoring: Scoring

    @model_validator(mode="after")
    def _consistent(self) -> Instrument:
        ids = [i.id for i in self.items]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"item ids must be unique, repeated: {dupes}")
        if self.status == STATUS_PUBLISHED and self.citation is None:
            raise ValueError("citation: an instrument with published wording must cite its source")
        likert = self.likert_items
        if likert and self.scale is None:
            raise ValueError("scale: required because the instrument has likert items")
        sub_ids = [s.id for s in self.subscales]
        if len(set(sub_ids)) != len(sub_ids):
            raise ValueError("subscales: ids must be unique")
        for item in likert:
            if item.subscale is not None and item.subscale not in sub_ids:
                raise ValueError(f"items: item {item.id!r} names undeclared subscale {item.subscale!r}")
        for sub in sub_ids:
            if not any(i.subscale == sub for i in likert):
                raise ValueError(f"subscales: subscale {sub!r} has no items")
        if self.scoring.method == "none":
            if self.subscales:
                raise ValueError("subscales: an unscored instrument (scoring.method none) cannot have subscales")
        else:
            if not likert:
                raise ValueError("scoring: a scored instrument needs at least one likert item")
            # Prorating a mean over skipped items is a choice we do not make silently.
            optional = [i.id for i in likert if not i.required]
            if optional:
                raise ValueError(f"items: scored likert items must be required, optional: {optional}")
        return self

    @property
    def likert_items(self) -> tuple[LikertItem, ...]:
        """The scored items, in file order."""
        return tuple(i for i in self.items if isinstance(i, LikertItem))

    @property
    def is_scored(self) -> bool:
        """Whether ``score`` applies to this instrument."""
        return self.scoring.method != "none"

    @property
    def is_draft(self) -> bool:
        """Whether the wording is the lab's own draft."""
        return self.status == STATUS_DRAFT

    def item(self, item_id: str) -> Item:
        """The item with this id; ``KeyError`` if there is none."""
        for i in self.items:
            if i.id == item_id:
                return i
        raise KeyError(item_id)


def _resolve(id_or_path: str | Path, directory: Path | None) -> Path:
    if isinstance(id_or_path, Path) or "/" in id_or_path or id_or_path.endswith((".yaml", ".yml")):
        return Path(id_or_path)
    base = directory if directory is not None else INSTRUMENTS_DIR
    path = base / f"{id_or_path}.yaml"
    if not path.is_file():
        known = ", ".join(list_instruments(base)) or "none"
        raise InstrumentError(f"unknown instrument {id_or_path!r} in {base} (known: {known})")
    return path


def load_instrument(id_or_path: str | Path, *, directory: Path | None = None) -> Instrument:
    """Load and validate an instrument by id (looked up in ``directory``, default
    the shipped ones) or by file path. Raises ``InstrumentError``."""
    path = _resolve(id_or_path, directory)
    instrument = load_validated(path, Instrument, InstrumentError, "instrument")
    # The id is how protocols and stored responses refer to the file, so a copied
    # file that kept its old id would silently shadow another instrument.
    if instrument.id != path.stem:
        raise InstrumentError(f"invalid instrument {path}: id: {instrument.id!r} does not match the file name")
    if instrument.is_draft:  # the protocol that uses it gives the notice, once (questionnaires.protocol)
        logger.debug("instrument %s is a lab draft: review its wording before a study", instrument.id)
    return instrument


def list_instruments(directory: Path | None = None) -> list[str]:
    """Sorted ids of the instrument files in ``directory`` (default the shipped ones)."""
    base = directory if directory is not None else INSTRUMENTS_DIR
    return sorted(p.stem for p in base.glob("*.yaml") if p.is_file())
