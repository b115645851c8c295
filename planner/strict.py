"""The one strictness rule of every request: an unknown key is an error, never ignored.

Every parser of a request object declares the keys it reads next to the code
that reads them (a module-level ``frozenset``, e.g. :data:`planner.problem.UAV_KEYS`)
and calls :func:`check_keys` before reading.  A new field is one more name in
that set.  The HTTP service's pydantic models apply the same rule with the same
message (``service/api/schemas.py`` calls :func:`unknown_key_message`), so the
CLI and the API answer a typo alike::

    solvr: unknown field; did you mean solver?
"""

from __future__ import annotations

import difflib
from collections.abc import Collection, Mapping
from typing import Any

from planner.errors import InvalidProblem

#: How similar (difflib ratio) a known key must be to be suggested.
SUGGEST_CUTOFF = 0.6


def nearest_key(key: str, allowed: Collection[str]) -> str | None:
    """The known key closest to ``key``, or None when none is close.

    Closest by difflib's ratio; failing that, a known key that the unknown one
    starts with or abbreviates (``altitude`` -> ``alt``, ``max_iter`` -> ``max_iterations``).
    """
    key = str(key)
    matches = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=SUGGEST_CUTOFF)
    if matches:
        return matches[0]
    lowered = key.lower()
    prefixed = [
        k
        for k in sorted(allowed)
        if min(len(k), len(lowered)) >= 3 and (lowered.startswith(k) or k.startswith(lowered))
    ]
    return max(prefixed, key=len) if prefixed else None


def unknown_key_message(key: str, allowed: Collection[str]) -> str:
    """``unknown field; did you mean solver?`` (or the list of known fields)."""
    near = nearest_key(key, allowed)
    if near is not None:
        return f"unknown field; did you mean {near}?"
    known = ", ".join(sorted(allowed))
    return f"unknown field; known fields here: {known}" if known else "unknown field"


def join_path(path: str, key: str) -> str:
    """``join_path("uav", "start_m") == "uav.start_m"``; ``join_path("", "uav") == "uav"``."""
    return f"{path}.{key}" if path else str(key)


def check_keys(obj: Any, allowed: Collection[str], path: str) -> None:
    """Raise :class:`~planner.errors.InvalidProblem` for the first key not in ``allowed``.

    Parameters
    ----------
    obj : Mapping
        The request object (anything else is left to the caller's type check).
    allowed : collection of str
        The keys the caller reads.
    path : str
        Dotted path of ``obj`` in the request (``""`` for the top level).
    """
    if not isinstance(obj, Mapping):
        return
    for key in obj:
        if key not in allowed:
            raise InvalidProblem(join_path(path, str(key)), unknown_key_message(key, allowed))


__all__ = ["check_keys", "join_path", "nearest_key", "unknown_key_message"]
