"""Reproduce the simulations of the paper's Section VI (``skycast reproduce``).

Modules: :mod:`~service.reproduce.experiments` (each figure's runs),
:mod:`~service.reproduce.tasks` (one planner call, run in a worker),
:mod:`~service.reproduce.runner` (the ``concurrent.futures`` executor: a
process pool, or a Dask cluster), :mod:`~service.reproduce.claims` (the
verdicts), :mod:`~service.reproduce.plots` (matplotlib, imported lazily) and
:mod:`~service.reproduce.report` (CSVs and ``report.md``).

Usage::

    from service.reproduce import Settings, RunnerConfig, reproduce
    summary = reproduce(Settings(quick=True), RunnerConfig(workers=2), ["fig3new"], Path("out"))
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from service.reproduce.claims import Row, Verdict, verdicts
from service.reproduce.experiments import EXPERIMENTS, Settings, limit_paper
from service.reproduce.report import render, write_csv
from service.reproduce.runner import ReproduceError, RunnerConfig, run_tasks


def require_matplotlib() -> None:
    """Raise :class:`ReproduceError` naming the extra to install when matplotlib is missing."""
    try:
        import matplotlib  # noqa: F401 - an optional extra, checked before any work
    except ImportError as exc:
        raise ReproduceError(
            "skycast reproduce draws its figures with matplotlib, which is not installed: "
            "pip install -e '.[plots]'"
        ) from exc


@dataclass(frozen=True)
class Summary:
    """What :func:`reproduce` wrote and found."""

    report_path: Path
    csv_paths: dict[str, Path]
    png_paths: dict[str, Path]
    verdicts: list[Verdict]
    rows: dict[str, list[Row]] = field(repr=False)
    wall_s: float
    tasks: int


def reproduce(
    settings: Settings,
    config: RunnerConfig,
    names: Sequence[str],
    out_dir: Path,
    plots: bool = True,
) -> Summary:
    """Run the named experiments, then write their CSVs, PNGs and ``report.md`` into ``out_dir``.

    Raises
    ------
    ReproduceError
        when matplotlib (``plots``) or dask (``--dask``) is missing, or a name is unknown.
    """
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise ReproduceError(f"unknown experiment {unknown[0]!r}; known: {', '.join(EXPERIMENTS)}")
    if plots:
        require_matplotlib()
    started = time.perf_counter()
    built = {name: EXPERIMENTS[name].build(settings) for name in names}
    empty = [name for name, batch in built.items() if not batch]
    if empty:
        gap = math.dist(settings.start_m, settings.end_m)
        raise ReproduceError(
            f"--start/--end: {', '.join(empty)} would run no instance with --start "
            f"{settings.start_m[0]:g},{settings.start_m[1]:g} --end {settings.end_m[0]:g},"
            f"{settings.end_m[1]:g}: the end is {gap:g} m from the start, beyond what its "
            f"horizon can fly at V_max; choose closer points"
        )
    runs = limit_paper(built, settings.paper_budget)
    tasks = [run.task for batch in runs.values() for run in batch]
    outcomes = run_tasks(tasks, config)
    rows = {
        name: [Row(run, outcomes[run.task.key]) for run in batch] for name, batch in runs.items()
    }
    found = verdicts(rows, settings.methods)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_paths: dict[str, Path] = {}
    png_paths: dict[str, Path] = {}
    for name, batch in rows.items():
        csv_paths[name] = out_dir / f"{name}.csv"
        write_csv(csv_paths[name], batch)
        if plots:
            from service.reproduce.plots import draw

            png = draw(name, batch, out_dir)
            if png is not None:
                png_paths[name] = png
    wall_s = time.perf_counter() - started
    images = {n: p.name for n, p in png_paths.items()}
    text = render(settings, found, rows, images=images, runner=config.description, wall_s=wall_s)
    report_path = out_dir / "report.md"
    report_path.write_text(text + "\n", encoding="utf-8")
    return Summary(
        report_path, csv_paths, png_paths, found, rows, wall_s, len({t.key for t in tasks})
    )


__all__ = [
    "EXPERIMENTS",
    "ReproduceError",
    "RunnerConfig",
    "Settings",
    "Summary",
    "reproduce",
    "require_matplotlib",
]
