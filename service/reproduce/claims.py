"""Judge each figure's claim on the measured rows, and compare the methods.

A claim about the *optimum* (rate vs T, N, U_g, G, P_max) is judged on the
``global`` method, the planner's certified near-global optimiser; the same
check is reported for ``paper`` and ``asm``, whose local optima may break a
property the model implies.  A monotonicity check allows a relative slack of
:data:`MONOTONE_RTOL` (the global optimiser's own gap to its bound).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from service.reproduce.experiments import EXPERIMENTS, Run
from service.reproduce.tasks import Outcome

MONOTONE_RTOL = 2e-3
#: Issue 25: a reported upper bound below the total by more than this (relative) is invalid.
BOUND_RTOL = 1e-6
#: fig8: online and offline count as "the same" within these (rate ratio, breaking points).
SAME_RATE_RTOL = 1e-2
SAME_POINT_M = 2.0
HELD, PARTLY, NOT_HELD, NO_DATA = "held", "partly", "not held", "no data"


@dataclass(frozen=True)
class Row:
    """A run with its outcome."""

    run: Run
    outcome: Outcome


@dataclass(frozen=True)
class Verdict:
    """The paper's claim for one figure, what was measured, and whether it held."""

    experiment: str
    claim: str
    measured: str
    verdict: str


def ok_rows(rows: Iterable[Row], variant: str) -> list[Row]:
    return [r for r in rows if r.run.variant == variant and r.outcome.ok]


def curve(
    rows: Sequence[Row], variant: str, x: str
) -> list[tuple[float, float, float, float, int]]:
    """``(x, mean, min, max, count)`` of the total rate of ``variant`` per swept value."""
    by_x: dict[float, list[float]] = defaultdict(list)
    for r in ok_rows(rows, variant):
        by_x[r.run.params[x]].append(r.outcome.total_rate_bps_hz)
    return [
        (v, float(np.mean(a)), float(np.min(a)), float(np.max(a)), len(a))
        for v, a in sorted(by_x.items())
    ]


def per_seed(rows: Sequence[Row], variant: str, x: str) -> dict[int, list[tuple[float, float]]]:
    """Seed -> ``[(x, rate), ...]`` sorted by x, for the seeds where every point succeeded."""
    values = sorted({r.run.params[x] for r in rows if r.run.variant == variant})
    seeds: dict[int, dict[float, float]] = defaultdict(dict)
    for r in ok_rows(rows, variant):
        seeds[r.run.seed][r.run.params[x]] = r.outcome.total_rate_bps_hz
    return {s: sorted(d.items()) for s, d in seeds.items() if sorted(d) == values}


def monotone(
    rows: Sequence[Row], variant: str, x: str, increasing: bool, strict: bool = False
) -> tuple[int, int, float]:
    """How many complete seeds are monotone in ``x``, and the worst step against the direction.

    Non-strict: no step goes against the direction by more than :data:`MONOTONE_RTOL`
    (relative).  Strict: every step goes with it by more than :data:`MONOTONE_RTOL`.
    Returns ``(monotone_seeds, complete_seeds, worst_relative_step_against)``.
    """
    good, worst = 0, 0.0
    seeds = per_seed(rows, variant, x)
    for series in seeds.values():
        rates = np.array([rate for _, rate in series])
        steps = np.diff(rates) / np.maximum(np.abs(rates[:-1]), 1e-12)
        against = -steps if increasing else steps
        worst = max(worst, float(against.max(initial=0.0)))
        limit = -MONOTONE_RTOL if strict else MONOTONE_RTOL
        good += bool(np.all(against < limit) if strict else np.all(against <= limit))
    return good, len(seeds), worst


def _grade(good: int, total: int) -> str:
    if total == 0:
        return NO_DATA
    return HELD if good == total else PARTLY if good else NOT_HELD


def _fmt_curve(rows: Sequence[Row], variant: str, x: str) -> str:
    points = curve(rows, variant, x)
    return ", ".join(f"{v:g}: {m:.2f}" for v, m, *_ in points) or "no result"


def monotone_verdict(
    name: str, rows: Sequence[Row], increasing: bool, methods: Sequence[str], strict: bool = False
) -> Verdict:
    experiment = EXPERIMENTS[name]
    word = (
        ("increasing" if increasing else "decreasing")
        if strict
        else ("non-decreasing" if increasing else "non-increasing")
    )
    parts = []
    for method in methods:
        if not any(r.run.variant == method for r in rows):
            parts.append(f"`{method}`: not run")
            continue
        good, total, worst = monotone(rows, method, experiment.x, increasing, strict)
        text = f"`{method}` mean rate by {experiment.x} ({_fmt_curve(rows, method, experiment.x)})"
        if total:
            text += f"; {word} on {good}/{total} seeds (worst step against: {100 * worst:.2f} %)"
        else:
            text += " (not every point ran: not judged)"
        parts.append(text)
    good, total, _ = monotone(rows, "global", experiment.x, increasing, strict)
    return Verdict(name, experiment.claim, "; ".join(parts), _grade(good, total))


def mobile_verdict(rows: Sequence[Row], methods: Sequence[str]) -> Verdict:
    parts, good, total = [], 0, 0
    for method in methods:
        mine = [r for r in rows if r.run.variant == method]
        if not mine:
            parts.append(f"`{method}`: not run")
            continue
        valid = [r for r in mine if r.outcome.ok and r.outcome.verified]
        good, total = good + len(valid), total + len(mine)
        if not valid:
            parts.append(f"`{method}`: 0/{len(mine)} verified plans")
            continue
        mean = np.mean([r.outcome.total_rate_bps_hz for r in valid])
        parts.append(f"`{method}`: {len(valid)}/{len(mine)} verified plans, mean rate {mean:.2f}")
    return Verdict(
        "mobileuser", EXPERIMENTS["mobileuser"].claim, "; ".join(parts), _grade(good, total)
    )


def _ratio(row: Row) -> float:
    offline = row.outcome.offline_total_rate_bps_hz
    return row.outcome.total_rate_bps_hz / offline if offline else float("nan")


def _gap_m(row: Row) -> float:
    """Largest distance between the online and the offline breaking points."""
    online = np.asarray(row.outcome.breaking_points_m)
    offline = np.asarray(row.outcome.offline_breaking_points_m)
    return float(np.max(np.linalg.norm(online - offline, axis=-1)))


def online_verdict(rows: Sequence[Row]) -> Verdict:
    """fig8: online policies against the offline ``global`` plan on the same tracks."""
    parts, same, total = [], 0, 0
    for policy in ("online-greedy", "online-receding"):
        mine = ok_rows(rows, policy)
        if not mine:
            continue
        ratios = np.array([_ratio(r) for r in mine])
        gaps = np.array([_gap_m(r) for r in mine])
        reached = sum(bool(r.outcome.reached_end) for r in mine)
        above = int(np.sum(ratios > 1.0 + 1e-9))
        parts.append(
            f"`{policy}` / offline `global` rate ratio mean {ratios.mean():.4f} "
            f"(min {ratios.min():.4f}, max {ratios.max():.4f}); largest breaking-point gap "
            f"mean {gaps.mean():.1f} m (max {gaps.max():.1f} m); end reached {reached}/{len(mine)}"
            + (f"; online above the offline plan on {above} seed(s)" if above else "")
        )
        if policy == "online-greedy":
            ok = (np.abs(ratios - 1.0) <= SAME_RATE_RTOL) & (gaps <= SAME_POINT_M)
            same, total = int(ok.sum()), len(mine)
    criterion = (
        f"(judged on greedy; same = rate within {100 * SAME_RATE_RTOL:g} % "
        f"and every breaking point within {SAME_POINT_M:g} m)"
    )
    measured = "; ".join(parts) + f" {criterion}"
    return Verdict("fig8", EXPERIMENTS["fig8"].claim, measured, _grade(same, total))


def reachability_verdict(rows: Sequence[Row]) -> Verdict:
    """fig9: the end is reached with eq. qmobile and missed without it."""
    with_c = ok_rows(rows, "online-greedy")
    without = ok_rows(rows, "online-greedy-noreach")
    if not (with_c and without):
        return Verdict("fig9", EXPERIMENTS["fig9"].claim, "no result", NO_DATA)
    reached = sum(bool(r.outcome.reached_end) for r in with_c)
    missed = [r for r in without if not r.outcome.reached_end]
    miss = np.mean([r.outcome.end_miss_m or 0.0 for r in missed]) if missed else 0.0
    rate_with = np.mean([r.outcome.total_rate_bps_hz for r in with_c])
    rate_without = np.mean([r.outcome.total_rate_bps_hz for r in without])
    measured = (
        f"with qmobile the end was reached on {reached}/{len(with_c)} seeds; without it "
        f"the end was missed on {len(missed)}/{len(without)} seeds (mean miss {miss:.1f} m); "
        f"mean rate {rate_with:.2f} with, {rate_without:.2f} without"
    )
    grade = _grade(reached + len(missed), len(with_c) + len(without))
    return Verdict("fig9", EXPERIMENTS["fig9"].claim, measured, grade)


def poisson_verdict(rows: Sequence[Row]) -> Verdict:
    """fig13new: rate vs P_max per λ (per seed) and vs λ per P_max (on the means).

    Judged on online greedy and offline ``global``.  The λ part compares
    different realisations (the user sets are not nested), so it is judged on
    the mean over seeds, each P_max counting once.
    """
    parts, good, total = [], 0, 0
    lambdas = sorted({r.run.params["lambda"] for r in rows})
    powers = sorted({r.run.params["P_max_w"] for r in rows})
    for variant in ("online-greedy", "global"):
        for rate in lambdas:
            mine = [r for r in rows if r.run.params["lambda"] == rate]
            g, t, _ = monotone(mine, variant, "P_max_w", increasing=True, strict=True)
            good, total = good + g, total + t
            curve_text = _fmt_curve(mine, variant, "P_max_w")
            parts.append(f"`{variant}` λ={rate:g} by P_max ({curve_text}): grows on {g}/{t} seeds")
        for power in powers:
            at_power = [r for r in rows if r.run.params["P_max_w"] == power]
            means = np.array([m for _, m, *_ in curve(at_power, variant, "lambda")])
            rises = np.diff(means) > MONOTONE_RTOL * np.abs(means[:-1])
            good, total = good + (len(means) > 1 and not rises.any()), total + (len(means) > 1)
        at_2w = [r for r in rows if r.run.params["P_max_w"] == 2.0]
        if at_2w:
            parts.append(f"`{variant}` at 2 W by λ ({_fmt_curve(at_2w, variant, 'lambda')})")
    failed = sum(not r.outcome.ok for r in rows)
    if failed:
        parts.append(f"{failed} run(s) infeasible or failed (see the CSV)")
    return Verdict("fig13new", EXPERIMENTS["fig13new"].claim, "; ".join(parts), _grade(good, total))


def energy_verdict(rows: Sequence[Row]) -> Verdict:
    """Issue 12: rate non-decreasing in the budget (global judged, asm reported)."""
    experiment = EXPERIMENTS["energy"]
    parts = []
    for method in ("global", "asm"):
        good, total, worst = monotone(rows, method, "budget_J", True)
        points = curve(rows, method, "budget_J")
        if not points:
            parts.append(f"`{method}`: no result")
            continue
        used = [
            r.outcome.propulsion_energy_j / r.run.task.request["uav"]["energy_budget_j"]
            for r in ok_rows(rows, method)
            if r.outcome.propulsion_energy_j is not None
        ]
        parts.append(
            f"`{method}` mean rate {points[0][1]:.2f} at the least energy "
            f"({points[0][0]:.0f} J) to {points[-1][1]:.2f} unconstrained "
            f"({points[-1][0]:.0f} J); non-decreasing on {good}/{total} seeds (worst step "
            f"against: {100 * worst:.2f} %); energy used / budget at most {max(used):.6f}"
        )
    failed = sum(not r.outcome.ok for r in rows)
    if failed:
        parts.append(f"{failed} run(s) infeasible or failed (see the CSV)")
    good, total, _ = monotone(rows, "global", "budget_J", True)
    return Verdict("energy", experiment.claim, "; ".join(parts), _grade(good, total))


def altitude_verdict(rows: Sequence[Row]) -> Verdict:
    """Issue 12: per environment, rate non-decreasing in H_max; where the UAV flies."""
    from service.reproduce.experiments import ENVIRONMENTS

    experiment = EXPERIMENTS["altitude"]
    parts, good_all, total_all = [], 0, 0
    for e, env in enumerate(ENVIRONMENTS):
        mine = [r for r in rows if r.run.params.get("environment") == float(e)]
        good, total, worst = monotone(mine, "global", "H_max_m", True)
        good_all, total_all = good_all + good, total_all + total
        top = max((r.run.params["H_max_m"] for r in mine), default=0.0)
        widest = [r for r in ok_rows(mine, "global") if r.run.params["H_max_m"] == top]
        heights = [z for r in widest for z in r.outcome.altitudes_m[1:]]
        where = (
            f"altitudes {min(heights):.1f}-{max(heights):.1f} m (mean {np.mean(heights):.1f})"
            if heights
            else "no result"
        )
        parts.append(
            f"{env}: mean rate by H_max ({_fmt_curve(mine, 'global', 'H_max_m')}); "
            f"non-decreasing on {good}/{total} seeds (worst {100 * worst:.2f} %); "
            f"range [20, {top:g}] m: {where}"
        )
    return Verdict("altitude", experiment.claim, "; ".join(parts), _grade(good_all, total_all))


def _fleet_curve(rows: Sequence[Row], variant: str, least: bool) -> list[tuple[float, float]]:
    """``(K, mean over seeds)`` of the total (or the least group's mean) rate."""
    by_k: dict[float, list[float]] = defaultdict(list)
    for r in ok_rows(rows, variant):
        o = r.outcome
        by_k[r.run.params["K"]].append(o.least_group_rate_bps_hz if least else o.total_rate_bps_hz)
    return [(k, float(np.mean(v))) for k, v in sorted(by_k.items())]


def _fmt_pairs(points: Sequence[tuple[float, float]]) -> str:
    return ", ".join(f"{k:g}: {v:.3f}" for k, v in points) or "no result"


def _unverified(rows: Sequence[Row]) -> str:
    bad = sum(not (r.outcome.ok and r.outcome.verified) for r in rows)
    above = sum(
        r.outcome.ok
        and r.outcome.upper_bound_bps_hz is not None
        and r.outcome.total_rate_bps_hz > r.outcome.upper_bound_bps_hz * (1 + BOUND_RTOL)
        for r in rows
    )
    text = f"; {bad} run(s) failed or not confirmed by the fleet evaluation" if bad else ""
    if above:
        text += f"; on {above} run(s) the total exceeds the reported upper bound (an invalid bound)"
    return text + (" (see the CSV)" if text else "")


def fleet_verdict(rows: Sequence[Row]) -> Verdict:
    """Issue 25: per seed, the total non-decreasing in K and the least group's rate higher at
    the largest K than with one UAV; judged on both band modes."""
    from service.reproduce.experiments import BANDS

    parts, good, total = [], 0, 0
    for bands in BANDS:
        mine = ok_rows(rows, bands)
        g, t, worst = monotone(rows, bands, "K", True)
        least: dict[int, dict[float, float]] = defaultdict(dict)
        for r in mine:
            least[r.run.seed][r.run.params["K"]] = r.outcome.least_group_rate_bps_hz
        raised = sum(
            1
            for series in least.values()
            if len(series) > 1 and series[max(series)] > series[min(series)]
        )
        seps = [r.outcome.min_separation_m for r in mine if r.outcome.min_separation_m is not None]
        good, total = good + g + raised, total + t + len(least)
        parts.append(
            f"`{bands}`: mean total by K ({_fmt_pairs(_fleet_curve(rows, bands, False))}), "
            f"non-decreasing on {g}/{t} seeds (worst step against {100 * worst:.2f} %); "
            f"mean least group rate by K ({_fmt_pairs(_fleet_curve(rows, bands, True))}), "
            f"raised on {raised}/{len(least)} seeds"
            + (f"; least UAV distance {min(seps):.1f} m" if seps else "")
        )
    measured = "; ".join(parts) + _unverified(rows)
    return Verdict("fleet", EXPERIMENTS["fleet"].claim, measured, _grade(good, total))


def wzz_verdict(rows: Sequence[Row]) -> Verdict:
    """Issue 25: Wu–Zeng–Zhang's bound beside the fleet's per-user rates (NOMA multicast)."""
    from service.reproduce.experiments import BANDS
    from service.reproduce.fleet_scenarios import WZZ_USERS, wzz_tdma_bound_bps_hz

    bound = wzz_tdma_bound_bps_hz()
    parts, good, total = [f"TDMA bound for one UAV {bound:.4f} bit/s/Hz per user"], 0, 0
    for bands in BANDS:
        least = _fleet_curve(rows, bands, True)
        slots = rows[0].run.task.request["horizon"]["slots"] if rows else 1
        mean = [(k, v / (WZZ_USERS * slots)) for k, v in _fleet_curve(rows, bands, False)]
        if not least:
            parts.append(f"`{bands}`: no result")
            continue
        one, one_mean = dict(least).get(1.0), dict(mean).get(1.0)
        ratio = (
            f"; one UAV's least user / bound {one / bound:.3f}, its mean per user / bound "
            f"{one_mean / bound:.3f}"
            if one is not None and one_mean is not None
            else ""
        )
        parts.append(
            f"`{bands}`: least user's mean rate by K ({_fmt_pairs(least)}), mean over users "
            f"and slots by K ({_fmt_pairs(mean)}){ratio}"
        )
        values = [v for _, v in least]
        good += int(all(b >= a * (1 - MONOTONE_RTOL) for a, b in pairwise(values)))
        total += 1
    parts.append(
        "skycast maximises the sum rate above a per-group floor by NOMA superposition, "
        "not the least user's rate by TDMA: an operating point beside the bound, not a bound check"
    )
    measured = "; ".join(parts) + _unverified(rows)
    return Verdict("fleet_wzz", EXPERIMENTS["fleet_wzz"].claim, measured, _grade(good, total))


def verdicts(rows_by_experiment: dict[str, list[Row]], methods: Sequence[str]) -> list[Verdict]:
    """One :class:`Verdict` per experiment present in ``rows_by_experiment``."""

    def rising(name: str, strict: bool = False) -> Callable[[list[Row]], Verdict]:
        return lambda rows: monotone_verdict(name, rows, True, methods, strict)

    judges: dict[str, Callable[[list[Row]], Verdict]] = {
        "fig3new": rising("fig3new"),
        "fig5new": rising("fig5new"),
        "fig71": lambda rows: monotone_verdict("fig71", rows, False, methods),
        "unicast3": rising("unicast3", strict=True),
        "mobileuser": lambda rows: mobile_verdict(rows, methods),
        "fig8": online_verdict,
        "fig9": reachability_verdict,
        "fig13new": poisson_verdict,
        "energy": energy_verdict,  # issue 12
        "altitude": altitude_verdict,
        "fleet": fleet_verdict,  # issue 25
        "fleet_wzz": wzz_verdict,
    }
    return [judges[name](rows) for name, rows in rows_by_experiment.items()]
