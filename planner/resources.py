"""Resources: the memory a solve will need, estimated before it starts; refusal past a budget.

A solve's memory grows with the horizon N, the groups G and the users U per
group: the cone programmes of ``asm`` hold one constraint per slot, group and
user, and ``global`` evaluates patches of candidate positions for every slot
and user.  :func:`estimate_memory_bytes` is a model per method in the number of
slot-user terms :math:`N G U` (affine for ``global`` and ``asm``, cubic for
``paper``, whose geometric programmes grow much faster), fitted to the peak resident
memory measured by ``bench/bench_memory.py`` (the fit and the measurements are
in that script's output and issue 13's note) and rounded up, so that a request
it admits does not exhaust the machine; :func:`check_memory` refuses one past
the budget with :class:`~planner.errors.InvalidProblem` naming the limit.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from planner.errors import InvalidProblem

MIB = 2**20


def machine_memory_bytes() -> int:
    """Physical memory of this machine (bytes); 8 GiB when the OS does not say."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


#: Resident memory of a solver process before it solves (numpy, scipy, cvxpy imported),
#: rounded up from the 66-84 MiB measured at N = 100.
BASE_BYTES = 100 * MIB
#: Bytes per slot-user term N * G * U for ``global`` and ``asm``.  Measured on the paper's
#: instance (G=3, U_g=5) with ``bench/bench_memory.py``: ``global`` grew 6.8 KB per term
#: from N = 3200 to 6400 (382 -> 707 MiB), and the field report of N = 100000 (over 24 GB,
#: killed) means at least 16 KB per term at that size, so 17 KB; ``asm`` grew 3.4 KB per
#: term up to N = 1600, doubled for safety.
BYTES_PER_TERM = {"global": 17_000, "asm": 7_000}
#: ``paper`` (geometric programmes through cvxpy) grows with the cube of the terms:
#: 275 MiB at N = 6 and 1576 MiB at N = 12 (G=3, U_g=5), out of a 5 GiB address space at
#: N = 24; fitted as 2.4e-4 MiB * terms**3 above the base (within 15 % at N = 3, 6, 12),
#: plus a quarter for safety.
PAPER_MIB_PER_TERM_CUBED = 3.0e-4


def estimate_memory_bytes(method: str, slots: int, groups: int, users_per_group: float) -> int:
    """Peak memory (bytes) a ``method`` solve of N slots, G groups, U users per group needs.

    Parameters
    ----------
    method : str
        ``global``, ``asm`` or ``paper``.
    slots, groups : int
    users_per_group : float
        The mean number of users per group (the largest when unsure).

    Returns
    -------
    int
    """
    terms = float(slots) * float(groups) * float(max(users_per_group, 1.0))
    if method == "paper":
        return int(BASE_BYTES + PAPER_MIB_PER_TERM_CUBED * MIB * terms**3)
    per_term = BYTES_PER_TERM.get(method, max(BYTES_PER_TERM.values()))
    return int(BASE_BYTES + per_term * terms)


def check_memory(
    method: str,
    slots: int,
    groups: int,
    users_per_group: float,
    budget_bytes: int,
    limit_name: str = "the memory budget",
) -> None:
    """Refuse a solve whose estimated memory exceeds ``budget_bytes``.

    Raises
    ------
    InvalidProblem
        on ``horizon.slots``, naming the estimate, the budget and ``limit_name``
        (the setting or flag that raises it).
    """
    need = estimate_memory_bytes(method, slots, groups, users_per_group)
    if need > budget_bytes:
        raise InvalidProblem(
            "horizon.slots",
            f"a {method} solve of {slots} slots, {groups} groups and "
            f"{users_per_group:g} users per group needs about {need / MIB:,.0f} MiB, over "
            f"{limit_name} of {budget_bytes / MIB:,.0f} MiB; use fewer slots or users, or "
            f"raise {limit_name}",
        )


@dataclass(frozen=True)
class RequestLimits:
    """The bounds of one request; ``names`` say which setting or flag sets each bound.

    The service and the command line share the numbers (``SKYCAST_MAX_SLOTS``, ...)
    and pass their own names, so a refusal says what to change.
    """

    max_slots: int
    max_groups: int
    max_users_per_group: int
    memory_budget_bytes: int
    slots_name: str = "the slot limit"
    groups_name: str = "the group limit"
    users_name: str = "the user limit"
    memory_name: str = "the memory budget"


def _count(value: Any) -> int | None:
    return len(value) if isinstance(value, Sequence) and not isinstance(value, str) else None


def check_request_limits(request: Any, limits: RequestLimits, *, method: str | None = None) -> None:
    """Refuse a raw request (not yet validated) over the limits, before anything is allocated.

    Checks ``horizon.slots``, the number of groups and of users per group, and,
    when ``method`` is given (offline plans), the memory estimate of that method.
    Malformed parts are left to the parser, which names them.

    Raises
    ------
    InvalidProblem
        naming the field and the limit's setting (``limits.*_name``).
    """
    if not isinstance(request, Mapping):
        return
    horizon = request.get("horizon")
    slots = horizon.get("slots") if isinstance(horizon, Mapping) else None
    if isinstance(slots, bool) or not isinstance(slots, int):
        slots = None
    if slots is not None and slots > limits.max_slots:
        raise InvalidProblem(
            "horizon.slots",
            f"at most {limits.max_slots} slots are allowed ({limits.slots_name}), got {slots}",
        )
    groups = request.get("groups")
    n_groups = _count(groups)
    if n_groups is not None and n_groups > limits.max_groups:
        raise InvalidProblem(
            "groups",
            f"at most {limits.max_groups} groups are allowed ({limits.groups_name}), "
            f"got {n_groups}",
        )
    most_users = 0
    for g, group in enumerate(groups if isinstance(groups, Sequence) and n_groups else ()):
        users = _count(group.get("users")) if isinstance(group, Mapping) else None
        if users is None:
            continue
        if users > limits.max_users_per_group:
            raise InvalidProblem(
                f"groups[{g}].users",
                f"at most {limits.max_users_per_group} users per group are allowed "
                f"({limits.users_name}), got {users}",
            )
        most_users = max(most_users, users)
    if method is not None and slots is not None and n_groups:
        check_memory(
            method, slots, n_groups, most_users, limits.memory_budget_bytes, limits.memory_name
        )


__all__ = [
    "RequestLimits",
    "check_memory",
    "check_request_limits",
    "estimate_memory_bytes",
]
