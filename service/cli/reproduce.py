"""``skycast reproduce``: regenerate the paper's Section VI figures, CSVs and a report."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from service.cli import EXIT_BAD_INPUT, CliError

#: The figures, by the paper's LaTeX labels (kept here so that --help needs no heavy import).
NAMES = {
    "fig3new": "trajectories and total rate vs T (N = 5)",
    "fig5new": "total rate vs N at S_max = 12.5 m",
    "fig71": "users per group 3, 5, 7 on nested sets (with fig:three graphs)",
    "unicast3": "the same 12 users in 3, 6, 12 groups (multicast to unicast)",
    "mobileuser": "mobile users with known tracks: time lapse",
    "fig8": "online vs offline on the same realised tracks",
    "fig9": "online without the reachability constraint qmobile",
    "fig13new": "Poisson-varying groups: total rate vs P_max and λ",
    "energy": "extension: total rate vs propulsion-energy budget",
    "altitude": "extension: total rate vs altitude range per environment",
    "fleet": "fleet: total and least group rate vs 1-4 UAVs, groups 300 m apart",
    "fleet_wzz": "fleet in Wu-Zeng-Zhang's setting (6 users) beside their TDMA bound",
}
DEFAULT_SEEDS = 5
#: Distinct ``paper`` instances per run (Algorithm 1 takes tens of seconds each).
DEFAULT_PAPER_BUDGET = 40
QUICK_PAPER_BUDGET = 2
DEFAULT_START_M = (-20.0, 0.0)
DEFAULT_END_M = (20.0, 0.0)


def register(sub: Any) -> None:
    figures = "\n".join(f"  {name:<11} {text}" for name, text in NAMES.items())
    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's simulations (figures, CSVs, report.md)",
        description=(
            "Run the simulations of the paper's Section VI with the three methods (paper, "
            "asm, global) and the online policies, over several seeds, in parallel; write one "
            "PNG and one CSV per figure and report.md (each claim, what was measured, "
            "whether it held)."
        ),
        epilog=f"figures (NAME):\n{figures}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output directory (created if missing)"
    )
    p.add_argument(
        "--quick", action="store_true", help="one seed and shorter sweeps"
    )
    p.add_argument(
        "--only",
        action="append",
        metavar="NAME",
        choices=list(NAMES),
        help="run only this figure (repeatable); default: all",
    )
    p.add_argument(
        "--seeds",
        type=int,
        metavar="K",
        help=f"number of random instances per point (default {DEFAULT_SEEDS}; --quick: 1)",
    )
    p.add_argument(
        "--first-seed", type=int, default=0, metavar="S", help="seeds are S, S+1, ... (default 0)"
    )
    p.add_argument(
        "--start",
        default=_xy(DEFAULT_START_M),
        metavar="X,Y",
        help="UAV start point q[0] in metres east,north (default %(default)s)",
    )
    p.add_argument(
        "--end",
        default=_xy(DEFAULT_END_M),
        metavar="X,Y",
        help="UAV end point q[N] in metres east,north (default %(default)s)",
    )
    p.add_argument(
        "--methods",
        default="paper,asm,global",
        metavar="M,M",
        help="offline methods to compare (default %(default)s)",
    )
    p.add_argument(
        "--paper-budget",
        type=int,
        metavar="K",
        help=(
            "run the slow 'paper' method on at most K distinct instances, spread over the "
            f"figures (default {DEFAULT_PAPER_BUDGET}; --quick: {QUICK_PAPER_BUDGET}; 0: never)"
        ),
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="W",
        help="local worker processes (default: the number of cores)",
    )
    p.add_argument(
        "--dask",
        metavar="ADDRESS",
        help=(
            "run the tasks on the Dask scheduler at ADDRESS (tcp://host:8786) instead; "
            "its workers need skycast installed"
        ),
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_reproduce)


def _xy(point: tuple[float, float]) -> str:
    return f"{point[0]:g},{point[1]:g}"


def _point(text: str, option: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise CliError(f"{option}: expected X,Y in metres, got {text!r}", EXIT_BAD_INPUT) from exc
    if not (math.isfinite(x) and math.isfinite(y)):
        raise CliError(f"{option}: coordinates must be finite, got {text!r}", EXIT_BAD_INPUT)
    return x, y


def _methods(text: str) -> tuple[str, ...]:
    methods = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in methods if m not in ("paper", "asm", "global")]
    if bad or not methods:
        raise CliError(
            f"--methods: expected a list of paper, asm, global; got {text!r}", EXIT_BAD_INPUT
        )
    if "global" not in methods:
        raise CliError(
            "--methods: must include global (the claims are judged on it)", EXIT_BAD_INPUT
        )
    return methods


def _reproduce(args: argparse.Namespace) -> int:
    seeds = args.seeds if args.seeds is not None else (1 if args.quick else DEFAULT_SEEDS)
    if seeds < 1:
        raise CliError("--seeds: must be at least 1", EXIT_BAD_INPUT)
    workers = args.workers if args.workers is not None else max(1, os.cpu_count() or 1)
    if workers < 1:
        raise CliError("--workers: must be at least 1", EXIT_BAD_INPUT)
    if args.dask and args.workers is not None:
        raise CliError("--workers and --dask exclude each other (the cluster has its own workers)")
    start, end = _point(args.start, "--start"), _point(args.end, "--end")
    methods = _methods(args.methods)
    budget = args.paper_budget
    if budget is None:
        budget = QUICK_PAPER_BUDGET if args.quick else DEFAULT_PAPER_BUDGET
    if budget < 0:
        raise CliError("--paper-budget: must not be negative", EXIT_BAD_INPUT)

    from service.reproduce import (
        ReproduceError,
        RunnerConfig,
        Settings,
        reproduce,
    )

    settings = Settings(
        seeds=tuple(range(args.first_seed, args.first_seed + seeds)),
        start_m=start,
        end_m=end,
        quick=args.quick,
        methods=methods,
        paper_budget=budget,
    )
    config = RunnerConfig(workers=workers, dask_address=args.dask, progress=not args.no_progress)
    names = list(dict.fromkeys(args.only)) if args.only else list(NAMES)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CliError(f"--out: {out} exists and is not a directory", EXIT_BAD_INPUT)
    try:
        summary = reproduce(settings, config, names, out)
    except ReproduceError as exc:
        raise CliError(str(exc), EXIT_BAD_INPUT) from exc
    print(
        f"wrote {summary.report_path} ({summary.tasks} tasks in {summary.wall_s:.1f} s on "
        f"{config.description})",
        file=sys.stderr,
    )
    for verdict in summary.verdicts:
        print(f"  {verdict.experiment:<11} {verdict.verdict}", file=sys.stderr)
    return 0
