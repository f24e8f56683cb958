"""Readable messages for invalid data files (scenario, population): one line per bad field."""

from __future__ import annotations

from pydantic import ValidationError


def format_loc(loc: tuple[object, ...], root: str) -> str:
    """A pydantic error location as a dotted path with list indices, e.g. ``vehicles[2].x_m``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or f"<{root}>"


def format_validation_error(err: ValidationError, kind: str, source: str) -> str:
    """``invalid KIND SOURCE:`` and one ``field: reason`` line per problem pydantic found."""
    lines = []
    for e in err.errors():
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "finite_number":
            msg = f"must be a finite number, got {e.get('input')!r}"
        lines.append(f"{format_loc(tuple(e['loc']), kind)}: {msg}")
    return f"invalid {kind} {source}:\n  " + "\n  ".join(lines)
