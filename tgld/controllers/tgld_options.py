"""TGLD model options given as text (``tgld simulate --tgld-option NAME=VALUE``): checked against ``TgldParams``.

A study can then run any documented model variant (docs/controller.md, "Round 6": every candidate
was a ``TgldParams`` option) without code. Only scalar fields are settable: booleans, integers,
floats and the ``Literal`` switches. The arm's own fields (``name``, ``trust_source``,
``trust_reward``) are set by the arm (``TGLD_VARIANTS``) and refused here; nested records
(``weights``, ``safety``) and grids are not settable from text.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterable, Mapping
from typing import Any

from tgld.controllers.tgld import TgldParams
from tgld.errors import ParameterError

ARM_FIELDS = frozenset({"name", "trust_source", "trust_reward"})
"""Set by the arm (``make_tgld_arm``): an option for them would be overwritten, so it is refused."""

_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}


def _settable() -> dict[str, object]:
    """Field name -> resolved type, for the scalar fields an option may set."""
    hints = typing.get_type_hints(TgldParams)
    out: dict[str, object] = {}
    for f in dataclasses.fields(TgldParams):
        tp = hints[f.name]
        if f.name in ARM_FIELDS:
            continue
        if tp in (bool, int, float) or typing.get_origin(tp) is typing.Literal:
            out[f.name] = tp
    return out


def _convert(name: str, tp: object, text: str) -> object:
    """``text`` as a value of field ``name``'s type, or a ParameterError that says what is allowed."""
    if typing.get_origin(tp) is typing.Literal:
        allowed = typing.get_args(tp)
        if text not in allowed:
            raise ParameterError(f"--tgld-option {name}: {text!r} is not one of {', '.join(map(str, allowed))}")
        return text
    if tp is bool:
        low = text.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ParameterError(f"--tgld-option {name}: {text!r} is not a boolean (true or false)")
    try:
        value: int | float = int(text) if tp is int else float(text)
    except ValueError:
        raise ParameterError(f"--tgld-option {name}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ParameterError(f"--tgld-option {name}: {text!r} is not finite")
    return value


def parse_tgld_options(items: Iterable[str]) -> dict[str, str]:
    """``NAME=VALUE`` strings as a mapping (the last of a repeated name wins); a malformed item is refused."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise ParameterError(f"--tgld-option: expected NAME=VALUE, got {item!r}")
        out[name.strip()] = value.strip()
    return out


def tgld_params_with(options: Mapping[str, str], base: TgldParams | None = None) -> TgldParams:
    """``base`` (the shipped defaults) with ``options`` applied, each checked against its field's type."""
    settable = _settable()
    # Any: each value was checked against its field's type by _convert, which mypy cannot follow.
    values: dict[str, Any] = {}
    for name, text in options.items():
        if name in ARM_FIELDS:
            raise ParameterError(f"--tgld-option {name}: set by the arm (choose the arm with --controllers instead)")
        if name not in settable:
            raise ParameterError(
                f"--tgld-option {name}: not a settable TGLD option; choose from {', '.join(sorted(settable))}"
            )
        values[name] = _convert(name, settable[name], text)
    return dataclasses.replace(base or TgldParams(), **values)


__all__ = ["ARM_FIELDS", "parse_tgld_options", "tgld_params_with"]
