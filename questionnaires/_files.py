"""Shared file helpers: a YAML loader that refuses duplicate keys, and readable
pydantic error messages that name the field."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

_M = TypeVar("_M", bound=BaseModel)


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate mapping keys.

    Plain ``safe_load`` keeps the last of two equal keys silently, which hides
    copy-paste mistakes in hand-edited instrument and protocol files.
    """


def _construct_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def read_yaml(path: Path, error_cls: type[ValueError], what: str) -> Any:
    """Parse one YAML file; raise ``error_cls`` naming the file on any I/O or syntax problem."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error_cls(f"cannot read {what} file {path}: {exc.strerror or exc}") from exc
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise error_cls(f"invalid YAML in {what} file {path}: {exc}") from exc


def _format_loc(loc: tuple[object, ...], raw: Any) -> str:
    """Render a pydantic location as ``items[2] (id 'q03', type likert).reverse``.

    The item id is looked up in the raw data because a list index alone is hard
    to find in a long file.
    """
    out = ""
    node = raw
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
            node = node[part] if isinstance(node, list) and 0 <= part < len(node) else None
            if isinstance(node, dict):
                notes = [f"id {node['id']!r}"] if isinstance(node.get("id"), str) else []
                notes += [f"{tag} {node[tag]}" for tag in ("type", "kind") if isinstance(node.get(tag), str)]
                out += f" ({', '.join(notes)})" if notes else ""
        elif isinstance(node, dict) and part not in node and part in (node.get("type"), node.get("kind")):
            # pydantic puts the discriminated-union tag ('likert') in the path; the id note above names it
            continue
        else:
            node = node.get(part) if isinstance(node, dict) else None
            out += ("." if out else "") + str(part)
    return out or "<top level>"


def format_validation_error(err: ValidationError, raw: Any, source: str, what: str) -> str:
    """One line per problem: the field path and the reason."""
    lines = []
    for e in err.errors():
        loc = _format_loc(tuple(e["loc"]), raw)
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "missing":
            msg = "required key is missing"
        elif e["type"] == "finite_number":
            msg = f"must be a finite number, got {e.get('input')!r}"
        elif msg.startswith("Value error, "):
            msg = msg.removeprefix("Value error, ")
        lines.append(f"{loc}: {msg}")
    return f"invalid {what} {source}:\n  " + "\n  ".join(lines)


def load_validated(path: Path, model: type[_M], error_cls: type[ValueError], what: str) -> _M:
    """Read the YAML mapping at ``path`` and validate it as ``model``; ``error_cls`` names the field on failure."""
    raw = read_yaml(path, error_cls, what)
    if not isinstance(raw, dict):
        raise error_cls(f"invalid {what} {path}: the file must hold a mapping, got {type(raw).__name__}")
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise error_cls(format_validation_error(exc, raw, str(path), what)) from exc
