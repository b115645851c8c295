"""``skycast plan`` and ``skycast simulate``: the planner from the command line."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.cli import EXIT_BAD_INPUT, CliError, live, write_output

#: The limit flags: (flag, attribute of service.settings.Limits, type, help); each defaults
#: to the setting SKYCAST_<ATTRIBUTE>.
LIMIT_FLAGS = (
    ("--max-slots", "max_slots", int, "most horizon.slots"),
    ("--max-groups", "max_groups", int, "most groups"),
    ("--max-users-per-group", "max_users_per_group", int, "most users in one group"),
    ("--max-body-bytes", "max_body_bytes", int, "largest request file"),
    (
        "--memory-budget-mb",
        "memory_budget_mb",
        float,
        "most memory a solve may need, estimated before it starts (default: half the machine's)",
    ),
)


def add_limit_flags(parser: argparse.ArgumentParser) -> None:
    """The service's request limits, as flags (defaults: the same ``SKYCAST_*`` settings)."""
    group = parser.add_argument_group(
        "limits", "the service's limits; each defaults to its SKYCAST_* setting"
    )
    for flag, attr, kind, text in LIMIT_FLAGS:
        group.add_argument(
            flag, dest=attr, type=kind, metavar="N", help=f"{text} (SKYCAST_{attr.upper()})"
        )


#: :class:`service.settings.Limits`' defaults (``tests/service/test_settings_cli.py`` checks
#: that they agree): with no limit flag, no ``SKYCAST_*`` limit variable and no ``.env``
#: file, nothing can change them, and ``skycast plan`` needs no pydantic (issue 22: its
#: import is 0.15-0.5 s of a one-shot process).
LIMIT_DEFAULTS: dict[str, int] = {
    "max_body_bytes": 1_000_000,
    "max_slots": 1000,
    "max_groups": 16,
    "max_users_per_group": 200,
}  # and memory_budget_mb unset: half of the machine's memory


@dataclass(frozen=True)
class DefaultLimits:
    """The defaults of :class:`service.settings.Limits`, without reading any setting."""

    max_body_bytes: int
    max_slots: int
    max_groups: int
    max_users_per_group: int
    memory_budget_bytes: int


def _default_limits(given: dict[str, Any]) -> DefaultLimits | None:
    """The defaults when nothing can override them (else None: read the settings)."""
    if any(v is not None for v in given.values()) or Path(".env").exists():
        return None
    variables = {f"SKYCAST_{attr.upper()}" for _, attr, _, _ in LIMIT_FLAGS}
    if any(name.upper() in variables for name in os.environ):
        return None
    from planner.resources import machine_memory_bytes

    return DefaultLimits(**LIMIT_DEFAULTS, memory_budget_bytes=machine_memory_bytes() // 2)


def limits_from(args: argparse.Namespace) -> tuple[Any, Any]:
    """``(Limits, RequestLimits)``: the flags over the ``SKYCAST_*`` settings, named."""
    from planner.resources import RequestLimits

    given = {attr: getattr(args, attr) for _, attr, _, _ in LIMIT_FLAGS}
    limits: Any = _default_limits(given)
    if limits is None:
        from service.settings import SettingsProblem, load_limits

        try:
            limits = load_limits(**{k: v for k, v in given.items() if v is not None})
        except SettingsProblem as exc:
            flag = next(f for f, a, _, _ in LIMIT_FLAGS if exc.variable == f"SKYCAST_{a.upper()}")
            raise CliError(f"{exc.variable} / {flag}: {exc.message}") from exc

    def name(attr: str) -> str:
        flag = next(f for f, a, _, _ in LIMIT_FLAGS if a == attr)
        return f"{flag}" if given[attr] is not None else f"SKYCAST_{attr.upper()} or {flag}"

    named = RequestLimits(
        max_slots=limits.max_slots,
        max_groups=limits.max_groups,
        max_users_per_group=limits.max_users_per_group,
        memory_budget_bytes=limits.memory_budget_bytes,
        slots_name=name("max_slots"),
        groups_name=name("max_groups"),
        users_name=name("max_users_per_group"),
        memory_name=name("memory_budget_mb"),
    )
    return limits, named


def register(sub: Any) -> None:
    p = sub.add_parser("plan", help="plan a trajectory and power allocation (offline)")
    p.add_argument("request", help="request JSON file ('-' for standard input)")
    p.add_argument("-o", "--output", help="write the result JSON here instead of standard output")
    add_limit_flags(p)
    p.set_defaults(handler=_plan)

    s = sub.add_parser("simulate", help="run the online mode against simulated users")
    s.add_argument("request", help="request JSON file ('-' for standard input)")
    s.add_argument("--policy", choices=("greedy", "receding"), default="greedy")
    s.add_argument(
        "--no-reachability",
        action="store_true",
        help="drop eq. qmobile (the paper's Fig9 ablation)",
    )
    s.add_argument("--mobility", choices=("rwp",), default="rwp", help="user mobility model")
    s.add_argument("--user-speed", default="0,3", metavar="V1,V2", help="user speed range in m/s")
    s.add_argument(
        "--poisson", type=float, metavar="LAMBDA", help="Poisson-varying group sizes of rate LAMBDA"
    )
    s.add_argument(
        "--area-radius", type=float, metavar="M", help="radius of the users' area around the origin"
    )
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("-o", "--output", help="write the JSON here instead of standard output")
    live.add_arguments(s)
    add_limit_flags(s)
    s.set_defaults(handler=_simulate)


def read_json(path: str, max_bytes: int | None = None, limit_name: str = "the limit") -> Any:
    """Read a JSON document; a bad file, bad JSON or a file over ``max_bytes`` is bad input.

    ``NaN``, ``Infinity`` and ``-Infinity`` are read as floats, so that the
    planner's validation rejects them naming their field (``uav.altitude_m``).
    """
    try:
        if path == "-":
            data = sys.stdin.buffer.read(max_bytes + 1 if max_bytes else -1)
        else:
            file = Path(path)
            if max_bytes is not None and file.is_file() and file.stat().st_size > max_bytes:
                data = b"x" * (max_bytes + 1)
            else:
                data = file.read_bytes()
    except OSError as exc:
        raise CliError(f"{path}: cannot read: {exc.strerror}", EXIT_BAD_INPUT) from exc
    if max_bytes is not None and len(data) > max_bytes:
        raise CliError(f"{path}: larger than {max_bytes} bytes ({limit_name})")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CliError(f"{path}: not UTF-8 text: {exc.reason} at byte {exc.start}") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CliError(
            f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from exc


def write_json(document: Any, output: str | None) -> None:
    text = json.dumps(document, indent=2, allow_nan=False)
    if output:
        write_output(text + "\n", output)
    else:
        sys.stdout.write(text + "\n")


def _read_limited(args: argparse.Namespace, method_of: bool) -> Any:
    """The request, refused (exit 2, naming the limit) when over any of the service's limits."""
    from planner.problem import DEFAULT_METHOD
    from planner.resources import check_request_limits

    limits, named = limits_from(args)
    body_name = (
        "--max-body-bytes"
        if args.max_body_bytes is not None
        else "SKYCAST_MAX_BODY_BYTES or --max-body-bytes"
    )
    request = read_json(args.request, limits.max_body_bytes, body_name)
    method = None
    if method_of and isinstance(request, dict):
        solver = request.get("solver") or {}
        method = str(solver.get("method", DEFAULT_METHOD)) if isinstance(solver, dict) else None
    check_request_limits(request, named, method=method)
    return request


def import_planner_once() -> None:
    """Import the planner for a one-shot command, the garbage collector kept out of it.

    Issue 22: the import creates a few hundred thousand objects (numba's type system
    most), all of which live until the process ends; the collector, run every 700
    allocations, scans them again and again while they are being created -- a third of
    a ``skycast plan``'s CPU time on a loaded machine.  Collection is off during the
    import, and :func:`gc.freeze` then moves what exists to the permanent generation, so
    that the collections of the plan itself scan only what the plan allocates.  What a
    plan computes does not depend on when objects are collected.
    """
    import gc

    was_enabled = gc.isenabled()
    gc.disable()
    try:
        import planner  # noqa: F401
    finally:
        if was_enabled:
            gc.enable()
    gc.freeze()


def _plan(args: argparse.Namespace) -> int:
    import_planner_once()
    from planner import plan_request

    write_json(plan_request(_read_limited(args, method_of=True)), args.output)
    return 0


def _speed_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise CliError(f"--user-speed: expected V1,V2 in m/s, got {text!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0 or hi < lo:
        raise CliError(f"--user-speed: need 0 <= V1 <= V2, got {text!r}")
    return lo, hi


def _simulate(args: argparse.Namespace) -> int:
    import_planner_once()
    import numpy as np

    from planner import problem_from_request, simulate
    from planner.simulation.mobility import Area

    speed = _speed_range(args.user_speed)
    if args.poisson is not None and not (math.isfinite(args.poisson) and args.poisson >= 0):
        raise CliError("--poisson: LAMBDA must be a non-negative number")
    if args.area_radius is not None and not (
        math.isfinite(args.area_radius) and args.area_radius > 0
    ):
        raise CliError("--area-radius: must be a positive number of metres")
    problem = problem_from_request(_read_limited(args, method_of=False))
    area = Area(np.zeros(2), args.area_radius) if args.area_radius else None

    def run(**kw: Any) -> dict[str, Any]:
        return simulate(
            problem,
            policy=args.policy,
            reachability=not args.no_reachability,
            user_speed_mps=speed,
            poisson_rate=args.poisson,
            seed=args.seed,
            area=area,
            **kw,
        )

    document = run() if args.fly is None else live.fly(args, problem, run)
    write_json(document, args.output)
    return 0
