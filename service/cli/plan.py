"""``skycast plan`` and ``skycast simulate``: the planner from the command line."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from service.cli import EXIT_BAD_INPUT, CliError, live


def register(sub: Any) -> None:
    p = sub.add_parser("plan", help="plan a trajectory and power allocation (offline)")
    p.add_argument("request", help="request JSON file ('-' for standard input)")
    p.add_argument("-o", "--output", help="write the result JSON here instead of standard output")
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
    s.set_defaults(handler=_simulate)


def read_json(path: str) -> Any:
    """Read a JSON document; a bad file or bad JSON is a bad-input error.

    ``NaN``, ``Infinity`` and ``-Infinity`` are read as floats, so that the
    planner's validation rejects them naming their field (``uav.altitude_m``).
    """
    try:
        text = sys.stdin.read() if path == "-" else Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise CliError(f"{path}: cannot read: {exc.strerror}", EXIT_BAD_INPUT) from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CliError(
            f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from exc


def write_json(document: Any, output: str | None) -> None:
    text = json.dumps(document, indent=2, allow_nan=False)
    if output:
        target = Path(output)
        tmp = target.with_name(target.name + ".tmp")
        tmp.write_text(text + "\n", encoding="utf-8")
        tmp.replace(target)  # never leave a half-written result
    else:
        sys.stdout.write(text + "\n")


def _plan(args: argparse.Namespace) -> int:
    from planner import plan_request

    write_json(plan_request(read_json(args.request)), args.output)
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
    import numpy as np

    from planner import problem_from_request, simulate
    from planner.mobility import Area

    speed = _speed_range(args.user_speed)
    if args.poisson is not None and not (math.isfinite(args.poisson) and args.poisson >= 0):
        raise CliError("--poisson: LAMBDA must be a non-negative number")
    if args.area_radius is not None and not (
        math.isfinite(args.area_radius) and args.area_radius > 0
    ):
        raise CliError("--area-radius: must be a positive number of metres")
    problem = problem_from_request(read_json(args.request))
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
