"""Walk JSON documents and JSON schemas for their numeric fields.

The non-finite tests are generated from these walks: every numeric leaf of
a request that exercises every field becomes a case, and a second walk of
the service's published JSON schema (pydantic's ``model_json_schema``)
checks that no numeric field of the schema is missing from that request.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Iterator
from typing import Any

Path = tuple[str | int, ...]


def numeric_leaves(doc: Any, path: Path = ()) -> Iterator[Path]:
    """Every path to an ``int`` or ``float`` (not ``bool``) in a JSON document."""
    if isinstance(doc, bool):
        return
    if isinstance(doc, int | float):
        yield path
    elif isinstance(doc, dict):
        for key, value in doc.items():
            yield from numeric_leaves(value, (*path, key))
    elif isinstance(doc, list):
        for i, value in enumerate(doc):
            yield from numeric_leaves(value, (*path, i))


def dotted(path: Path) -> str:
    """``("groups", 1, "users", 0, "track_m", 3, 0)`` -> ``groups[1].users[0].track_m[3][0]``."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def shape(path: Path) -> str:
    """A path with its list indices erased: ``groups[].users[].track_m[][]``."""
    return re.sub(r"\[\d+\]", "[]", dotted(path))


def replaced(doc: Any, path: Path, value: Any) -> Any:
    """A deep copy of ``doc`` with the leaf at ``path`` set to ``value``."""
    out = copy.deepcopy(doc)
    target = out
    for part in path[:-1]:
        target = target[part]
    target[path[-1]] = value
    return out


def schema_numeric_fields(schema: dict[str, Any]) -> set[str]:
    """The shapes (see :func:`shape`) of every ``number``/``integer`` field of a JSON schema."""
    defs = schema.get("$defs", {})
    found: set[str] = set()

    def walk(node: dict[str, Any], where: str) -> None:
        if "$ref" in node:
            walk(defs[node["$ref"].rsplit("/", 1)[-1]], where)
            return
        for key in ("anyOf", "oneOf", "allOf"):
            for option in node.get(key, ()):
                walk(option, where)
        kind = node.get("type")
        if kind in ("number", "integer"):
            found.add(where)
        for name, sub in node.get("properties", {}).items():
            walk(sub, f"{where}.{name}" if where else name)
        if isinstance(node.get("items"), dict):
            walk(node["items"], f"{where}[]")
        for sub in node.get("prefixItems", ()):
            walk(sub, f"{where}[]")

    walk(schema, "")
    return found
