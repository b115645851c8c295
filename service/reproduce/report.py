"""Write a reproduction's outputs: one CSV per experiment and ``report.md``.

The report states, per figure, the paper's claim, what skycast measured and
whether the claim held (see :mod:`service.reproduce.claims` for the rules),
then compares the offline methods on the instances where all of them
succeeded: mean total rate and solve time, and both as a ratio to ``paper``.
"""

from __future__ import annotations

import csv
import math
import platform
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from service.reproduce.claims import MONOTONE_RTOL, Row, Verdict
from service.reproduce.experiments import EXPERIMENTS, Settings

CSV_FIELDS = (
    "experiment",
    "seed",
    "variant",
    "status",
    "total_rate_bps_hz",
    "upper_bound_bps_hz",
    "solve_time_s",
    "verified",
    "reached_end",
    "end_miss_m",
    "offline_total_rate_bps_hz",
    "message",
    "propulsion_energy_j",
    "altitudes_m",
    "least_group_rate_bps_hz",
    "min_separation_m",
)


@dataclass(frozen=True)
class MethodStats:
    """One line of the method table."""

    experiment: str
    method: str
    instances: int
    mean_rate_bps_hz: float
    mean_solve_time_s: float
    rate_ratio_to_paper: float
    time_ratio_to_paper: float


def write_csv(path: Path, rows: Sequence[Row]) -> None:
    """Every run of one experiment, one line each, parameters as extra columns."""
    params = sorted({k for r in rows for k in r.run.params})
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow([*CSV_FIELDS[:2], *params, *CSV_FIELDS[2:]])
        for r in rows:
            o = r.outcome
            values = [
                o.status,
                o.total_rate_bps_hz,
                o.upper_bound_bps_hz,
                o.solve_time_s,
                o.verified,
                o.reached_end,
                o.end_miss_m,
                o.offline_total_rate_bps_hz,
                o.message,
                o.propulsion_energy_j,
                " ".join(f"{z:.3f}" for z in o.altitudes_m),
                o.least_group_rate_bps_hz if o.group_rates_bps_hz else None,
                o.min_separation_m,
            ]
            writer.writerow(
                [
                    r.run.experiment,
                    r.run.seed,
                    *(r.run.params.get(k, "") for k in params),
                    r.run.variant,
                    *("" if v is None else v for v in values),
                ]
            )


def paired(rows: Iterable[Row], methods: Sequence[str]) -> dict[str, dict[str, Row]]:
    """``method -> {instance -> row}`` on the instances every method solved.

    An instance is a task without its method (:attr:`Task.instance_key`), so a
    task shared by two experiments (``mobileuser``, ``fig8``) counts once.
    """
    solved: dict[str, dict[str, Row]] = {m: {} for m in methods}
    for r in rows:
        if r.run.variant in solved and r.outcome.ok:
            solved[r.run.variant][r.run.task.instance_key] = r
    common = set.intersection(*(set(d) for d in solved.values())) if solved else set()
    return {m: {k: solved[m][k] for k in sorted(common)} for m in methods}


def method_stats(
    rows_by_experiment: dict[str, list[Row]], methods: Sequence[str]
) -> list[MethodStats]:
    """Per experiment and overall (``"all"``), on the instances every method solved."""
    every = [r for rows in rows_by_experiment.values() for r in rows]
    groups = [(name, paired(rows, methods)) for name, rows in rows_by_experiment.items()]
    ref = "paper" if "paper" in methods else methods[0]
    stats: list[MethodStats] = []
    for name, chosen in [*groups, ("all", paired(every, methods))]:
        if not chosen[ref]:
            continue
        rate = {
            m: float(np.mean([r.outcome.total_rate_bps_hz for r in chosen[m].values()]))
            for m in methods
        }
        secs = {
            m: float(np.mean([r.outcome.solve_time_s for r in chosen[m].values()])) for m in methods
        }
        stats += [
            MethodStats(
                name, m, len(chosen[m]), rate[m], secs[m], rate[m] / rate[ref], secs[m] / secs[ref]
            )
            for m in methods
        ]
    return stats


def global_vs_paper(rows_by_experiment: dict[str, list[Row]]) -> tuple[int, int, float]:
    """``(instances where global >= paper, paired instances, worst relative shortfall)``."""
    every = [r for rows in rows_by_experiment.values() for r in rows]
    chosen = paired(every, ["paper", "global"])
    good, worst = 0, 0.0
    for key, best in chosen["global"].items():
        ref = chosen["paper"][key].outcome.total_rate_bps_hz
        good += best.outcome.total_rate_bps_hz >= ref * (1 - 1e-9)
        worst = max(worst, (ref - best.outcome.total_rate_bps_hz) / abs(ref))
    return good, len(chosen["global"]), worst


def _num(value: float, digits: int = 3) -> str:
    return "–" if not math.isfinite(value) else f"{value:.{digits}f}"


def _budget(settings: Settings) -> str:
    return (
        "no limit on the" if settings.paper_budget is None else f"at most {settings.paper_budget}"
    )


def _header(settings: Settings, runner: str, wall_s: float) -> list[str]:
    seeds = ", ".join(map(str, settings.seeds))
    gap_m = math.dist(settings.start_m, settings.end_m)
    return [
        "# skycast reproduce: Section VI of Salarhosseini, Javan, Nazari (arXiv 2202.06127)",
        "",
        f"- mode: {'quick' if settings.quick else 'full'}; seeds: {seeds}",
        f"- start q[0] = {list(settings.start_m)} m, end q[N] = {list(settings.end_m)} m "
        f"({gap_m:g} m apart; the paper does not state them: `--start`, `--end`; "
        "a point whose T cannot cover the gap at V_max is skipped)",
        "- the paper's constants: P_max = 2 W (fig13new sweeps it), users uniform in a disk "
        "of radius 50 m around the origin, σ² = −90 dBW, H = 25 m, V_max = 10 m/s, "
        "μ0 = −30 dB, ε1 = 1e-2 m, ε2 = 1e-3 W; mobile users: random way point, "
        "V_user uniform in [0, 3] m/s",
        "- rates in bit/s/Hz (log2; the paper writes ln: the same optimisation, "
        "up to the factor ln 2)",
        f"- methods: {', '.join(settings.methods)}; `paper` (Algorithm 1, slow) limited to "
        f"{_budget(settings)} distinct instances, spread round-robin over the figures "
        f"(`--paper-budget`); ran on {runner}; "
        f"wall time {wall_s:.1f} s on {platform.node() or 'this machine'}",
        "",
    ]


def _claims(verdicts: Sequence[Verdict]) -> list[str]:
    lines = [
        "## Claims",
        "",
        "| figure | the paper's claim | skycast measured | held? |",
        "| --- | --- | --- | --- |",
    ]
    lines += [
        f"| `{v.experiment}` | {v.claim} | {v.measured} | **{v.verdict}** |" for v in verdicts
    ]
    return [
        *lines,
        "",
        f"Rules: claims about the optimum are judged on `global`; a non-strict claim allows "
        f"{100 * MONOTONE_RTOL:g} % (relative) against it per step, a strict one needs more "
        f"than {100 * MONOTONE_RTOL:g} % with it per step. `paper` and `asm` are reported "
        "alongside.",
        "",
    ]


def _table(rows_by_experiment: dict[str, list[Row]], methods: Sequence[str]) -> list[str]:
    ref = "paper" if "paper" in methods else methods[0]
    stats = method_stats(rows_by_experiment, methods)
    if not stats:
        return [f"(no instance was solved by all of {', '.join(methods)})"]
    lines = [
        f"| experiment | method | instances | mean total rate (bit/s/Hz) | rate / {ref} "
        f"| mean solve time (s) | time / {ref} |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in stats:
        lines.append(
            f"| {s.experiment} | `{s.method}` | {s.instances} | {_num(s.mean_rate_bps_hz)} | "
            f"{_num(s.rate_ratio_to_paper, 4)} | {_num(s.mean_solve_time_s, 4)} | "
            f"{_num(s.time_ratio_to_paper, 4)} |"
        )
    return lines


def _methods(rows_by_experiment: dict[str, list[Row]], methods: Sequence[str]) -> list[str]:
    lines = [
        "## Methods",
        "",
        "Means over the offline instances that every method solved (paired).",
        "",
        *_table(rows_by_experiment, methods),
    ]
    good, total, worst = global_vs_paper(rows_by_experiment)
    if total:
        tail = f" (worst shortfall {100 * worst:.3f} %)." if good < total else "."
        lines += ["", f"`global` ≥ `paper` on {good}/{total} paired instances{tail}"]
    fast = [m for m in methods if m != "paper"]
    if "paper" in methods and len(fast) > 1:
        lines += [
            "",
            f"The fast methods on every offline instance ({', '.join(fast)}, paired), "
            f"as a ratio to `{fast[0]}`:",
            "",
            *_table(rows_by_experiment, fast),
        ]
    return [*lines, ""]


def _problems(rows: Sequence[Row], methods: Sequence[str], most: int = 8) -> list[str]:
    """Failed runs and offline results the independent evaluation did not confirm."""
    bad = [
        r for r in rows if not r.outcome.ok or (r.run.variant in methods and not r.outcome.verified)
    ]
    lines = []
    for r in bad[:most]:
        what = r.outcome.message or "not confirmed by the independent evaluation"
        where = f"seed {r.run.seed} {r.run.params or ''} `{r.run.variant}`"
        lines.append(f"- {where}: {r.outcome.status}: {what}")
    if len(bad) > most:
        lines.append(f"- … and {len(bad) - most} more in the CSV")
    return lines


def render(
    settings: Settings,
    verdicts: Sequence[Verdict],
    rows_by_experiment: dict[str, list[Row]],
    *,
    images: dict[str, str],
    runner: str,
    wall_s: float,
) -> str:
    """The text of report.md (``images`` maps an experiment to its PNG's file name)."""
    lines = _header(settings, runner, wall_s) + _claims(verdicts)
    lines += [*_methods(rows_by_experiment, settings.methods), "## Figures", ""]
    for v in verdicts:
        exp = EXPERIMENTS[v.experiment]
        lines += [
            f"### `{exp.name}`: {exp.title}",
            "",
            f"- claim: {exp.claim}",
            f"- measured: {v.measured}",
            f"- verdict: **{v.verdict}**",
            f"- data: [{exp.name}.csv]({exp.name}.csv)",
            *_problems(rows_by_experiment[v.experiment], settings.methods),
        ]
        if v.experiment in images:
            lines += ["", f"![{exp.name}]({images[v.experiment]})"]
        lines.append("")
    return "\n".join(lines)
