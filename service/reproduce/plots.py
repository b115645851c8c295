"""One PNG per figure, drawn with matplotlib's object API (no pyplot, no global state).

matplotlib is the optional extra ``plots``: this module is imported only
when figures are drawn, after :func:`service.reproduce.require_matplotlib`
has turned a missing matplotlib into a clear message.  Trajectories are drawn over
the users (one colour per group), the start as a triangle and the end as a
square; line plots show the mean over seeds with the min-max spread.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from planner.simulation.mobility import present_users
from service.reproduce.claims import Row, curve, ok_rows
from service.reproduce.experiments import EXPERIMENTS, METHODS

STYLE = {
    "paper": "tab:red",
    "asm": "tab:orange",
    "global": "tab:blue",
    "online-greedy": "tab:green",
    "online-receding": "tab:purple",
    "online-greedy-noreach": "tab:brown",
}


def _figure(width: float, height: float) -> Any:
    return Figure(figsize=(width, height), layout="constrained")


def _slot_users(row: Row, slot: int = 0) -> list[Any]:
    """Group g's ``(U, 2)`` users in ``slot`` (0-based) for fixed users or realised tracks."""
    if row.outcome.tracks_m:
        return present_users([row.outcome.tracks_m[slot]])[0]
    groups = row.run.task.request["groups"]
    return [np.array([u["position_m"] for u in g["users"]], float).reshape(-1, 2) for g in groups]


def _group_colours(count: int) -> list[Any]:
    cmap = colormaps["tab20" if count > 10 else "tab10"]
    return [cmap(g % cmap.N) for g in range(count)]


def _users(
    ax: Any, groups: Sequence[Any], marker: str = "o", alpha: float = 0.9, label: bool = True
) -> None:
    for g, (users, colour) in enumerate(zip(groups, _group_colours(len(groups)), strict=True)):
        if len(users):
            ax.scatter(
                users[:, 0],
                users[:, 1],
                s=18,
                color=colour,
                marker=marker,
                alpha=alpha,
                label=f"group {g + 1}" if label else None,
            )


def _tracks(ax: Any, row: Row) -> None:
    """Each user's realised track as a faint line (broken where the user is absent)."""
    tracks = row.outcome.tracks_m
    colours = _group_colours(len(tracks[0]))
    for g, colour in enumerate(colours):
        for u in range(len(tracks[0][g])):
            path = np.array(
                [slot[g][u] if slot[g][u] is not None else [np.nan, np.nan] for slot in tracks]
            )
            ax.plot(path[:, 0], path[:, 1], color=colour, lw=0.8, alpha=0.5)


def _frame(ax: Any, row: Row, title: str) -> None:
    """Coverage disk, start and end, equal axes."""
    uav = row.run.task.request["uav"]
    theta = np.linspace(0.0, 2.0 * np.pi, 200)
    ax.plot(50 * np.cos(theta), 50 * np.sin(theta), color="0.8", lw=0.8, ls="--")
    ax.plot(*uav["start_m"], marker="^", color="k", ms=9, ls="none", label="start")
    ax.plot(*uav["end_m"], marker="s", color="k", ms=8, ls="none", mfc="none", label="end")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")


#: Line style and marker per method, so that paths lying on top of each other stay visible.
LINES = {"paper": (":", "x"), "asm": ("--", "."), "global": ("-", ".")}


def _path(ax: Any, points: Any, colour: Any, label: str, ls: str = "-", marker: str = ".") -> None:
    q = np.asarray(points, float)
    ax.plot(q[:, 0], q[:, 1], marker=marker, color=colour, ls=ls, lw=1.5, label=label)


def _method_path(ax: Any, row: Row) -> None:
    ls, marker = LINES[row.run.variant]
    _path(ax, row.outcome.breaking_points_m, STYLE[row.run.variant], row.run.variant, ls, marker)


#: Marker shape, size and fill per method: curves that coincide stay distinguishable.
MARKERS = {"paper": ("s", 10, "none"), "asm": ("^", 7, None), "global": ("o", 4, None)}
#: Axis labels (with units) of the swept parameters.
XLABELS = {
    "T_s": "T (s)",
    "N": "N (slots)",
    "U_g": "users per group U_g",
    "G": "number of groups G",
    "P_max_w": "P_max (W)",
    "budget_J": "propulsion-energy budget (J)",
    "H_max_m": "H_max (m), range [20 m, H_max]",
    "seed": "seed",
}


def _legend_below(ax: Any, ncol: int = 3, fontsize: float = 6) -> None:
    """The legend under the axes (never over the data)."""
    handles, _labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(
            fontsize=fontsize,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.2),
            ncol=ncol,
            frameon=False,
        )


def _band(ax: Any, points: Any, colour: Any, label: str, ls: str = "-", method: str = "") -> None:
    """A mean line over ``points[:, 0]`` with the min-max band (columns of :func:`curve`)."""
    if len(points) == 0:
        return
    marker, size, face = MARKERS.get(method, ("o", 5, None))
    ax.plot(
        points[:, 0],
        points[:, 1],
        marker=marker,
        ms=size,
        mfc=face,
        color=colour,
        ls=ls,
        label=label,
    )
    ax.fill_between(points[:, 0], points[:, 2], points[:, 3], color=colour, alpha=0.15)


def _rate_axes(ax: Any, xlabel: str) -> None:
    ax.set_xlabel(XLABELS.get(xlabel, xlabel))
    ax.set_ylabel("total rate (bit/s/Hz)")
    ax.grid(alpha=0.3)
    _legend_below(ax, ncol=1, fontsize=7)


def _rate_curve(ax: Any, rows: Sequence[Row], x: str) -> None:
    """Mean and spread per method; the label says over how many seeds (``paper`` is budgeted)."""
    for method in METHODS:
        points = np.array(curve(rows, method, x))
        if len(points):
            lo, hi = int(points[:, 4].min()), int(points[:, 4].max())
            count = f"{lo}" if lo == hi else f"{lo}-{hi}"
            _band(ax, points, STYLE[method], f"{method} ({count} seed(s) per point)", method=method)
    _rate_axes(ax, x)


def _first(rows: Sequence[Row], variant: str, **params: float) -> Row | None:
    """The first successful row of ``variant`` with these parameters (the plotted seed)."""
    for r in ok_rows(rows, variant):
        if all(r.run.params.get(k) == v for k, v in params.items()):
            return r
    return None


def sweep_figure(name: str, rows: Sequence[Row]) -> Any:
    """fig3new, fig5new: every trajectory of one seed in one panel, and rate vs the swept value."""
    x = EXPERIMENTS[name].x
    fig = _figure(11, 4.5)
    left, right = fig.subplots(1, 2)
    values = sorted({r.run.params[x] for r in rows})
    shades = colormaps["viridis"](np.linspace(0.0, 0.9, max(1, len(values))))
    shown = None
    for value, shade in zip(values, shades, strict=True):
        row = _first(rows, "global", **{x: value})
        if row is not None:
            shown = shown or row
            _path(left, row.outcome.breaking_points_m, shade, f"{x} = {value:g}")
    if shown is not None:
        _users(left, _slot_users(shown))
        _frame(left, shown, f"{name}: global trajectories, seed {shown.run.seed}")
    _legend_below(left, ncol=3)
    _rate_curve(right, rows, x)
    right.set_title(f"{name}: total rate vs {x} (mean, min-max over seeds)", fontsize=9)
    return fig


def panels_figure(name: str, rows: Sequence[Row]) -> Any:
    """fig71 (with fig:three graphs), unicast3: a trajectory panel per value, then the rates."""
    x = EXPERIMENTS[name].x
    values = sorted({r.run.params[x] for r in rows})
    fig = _figure(4.2 * (len(values) + 1), 4.4)
    axes = fig.subplots(1, len(values) + 1)
    for ax, value in zip(axes, values, strict=False):
        for method in METHODS:
            row = _first(rows, method, **{x: value})
            if row is not None:
                _method_path(ax, row)
        row = _first(rows, "global", **{x: value})
        if row is not None:
            _users(ax, _slot_users(row))
            _frame(ax, row, f"{x} = {value:g} (seed {row.run.seed})")
        _legend_below(ax, ncol=4 if value > 6 else 3)
    _rate_curve(axes[-1], rows, x)
    axes[-1].set_title(f"{name}: total rate vs {x}", fontsize=9)
    return fig


def mobile_figure(name: str, rows: Sequence[Row]) -> Any:
    """mobileuser: the time lapse (UAV and users per slot) and the whole trajectory."""
    row = _first(rows, "global")
    if row is None:
        return None
    q = np.asarray(row.outcome.breaking_points_m, float)
    slots = len(q) - 1
    fig = _figure(3.3 * (slots + 1) / 2 + 1, 6.6)
    axes = fig.subplots(2, (slots + 2) // 2).ravel()
    for n in range(slots):
        ax = axes[n]
        _users(ax, _slot_users(row, n), label=n == 0)
        _path(ax, q[: n + 2], STYLE["global"], "UAV so far")
        ax.plot(*q[n + 1], marker="*", color="gold", mec="k", ms=12, ls="none")
        _frame(ax, row, f"slot {n + 1}")
    last = axes[slots]
    _tracks(last, row)
    for method in METHODS:
        other = _first(rows, method)
        if other is not None:
            _method_path(last, other)
    _frame(last, row, f"{name}: trajectories on known tracks (seed {row.run.seed})")
    _legend_below(last, ncol=3)
    handles, labels = axes[0].get_legend_handles_labels()
    groups = [(h, t) for h, t in zip(handles, labels, strict=True) if t.startswith("group")]
    if groups:
        fig.legend(
            [h for h, _ in groups],
            [f"users of {t}" for _, t in groups],
            loc="outside lower center",
            ncol=len(groups),
            fontsize=7,
        )
    for ax in axes[slots + 1 :]:
        ax.set_axis_off()
    return fig


def online_figure(name: str, rows: Sequence[Row]) -> Any:
    """fig8, fig9: the online paths against the offline one, and the per-seed rates."""
    variants = [
        v
        for v in (*METHODS, "online-greedy", "online-receding", "online-greedy-noreach")
        if ok_rows(rows, v)
    ]
    online = _first(rows, "online-greedy")
    if online is None:
        return None
    fig = _figure(11, 4.6)
    left, right = fig.subplots(1, 2)
    _tracks(left, online)
    _users(left, _slot_users(online, len(online.outcome.tracks_m) - 1))
    _path(
        left, online.outcome.offline_breaking_points_m, STYLE["global"], "offline global", ls="--"
    )
    for variant in variants:
        row = _first(rows, variant)
        if row is not None and variant.startswith("online"):
            miss = row.outcome.end_miss_m or 0.0
            label = f"{variant} (misses the end by {miss:.1f} m)" if miss > 0 else variant
            _path(left, row.outcome.breaking_points_m, STYLE[variant], label)
            last = row.outcome.breaking_points_m[-1]
            left.plot(*last, marker="x", color=STYLE[variant], ms=9, mew=2, ls="none")
    _frame(left, online, f"{name}: seed {online.run.seed} (users at slot N, tracks faint)")
    _legend_below(left, ncol=2)
    # Every seed, as a dot per seed and the mean with the min-max spread, on an axis from 0.
    rng = np.random.default_rng(0)
    for k, variant in enumerate(variants):
        rates = np.array([r.outcome.total_rate_bps_hz for r in ok_rows(rows, variant)])
        if not len(rates):
            continue
        jitter = k + rng.uniform(-0.12, 0.12, size=len(rates))
        right.scatter(jitter, rates, s=14, color=STYLE[variant], alpha=0.7)
        mean = float(rates.mean())
        right.errorbar(
            [k + 0.3],
            [mean],
            yerr=[[mean - rates.min()], [rates.max() - mean]],
            fmt="D",
            color=STYLE[variant],
            capsize=4,
            label=f"{variant}: mean {mean:.2f} over {len(rates)} seed(s)",
        )
    right.set_xticks(range(len(variants)), variants, rotation=20, fontsize=7)
    right.set_xlim(-0.5, len(variants) - 0.3)
    right.set_ylim(bottom=0.0, top=1.1 * max(right.get_ylim()[1], 1e-9))
    right.set_ylabel("total rate (bit/s/Hz)")
    right.grid(alpha=0.3)
    _legend_below(right, ncol=1, fontsize=7)
    right.set_title("total rate, every seed (dots), mean and min-max; axis from 0", fontsize=9)
    return fig


def poisson_figure(name: str, rows: Sequence[Row]) -> Any:
    """fig13new: users in slots 1 and 2 (largest λ), and rate vs P_max per λ."""
    lambdas = sorted({r.run.params["lambda"] for r in rows})
    sample = next(
        (r for r in ok_rows(rows, "online-greedy") if r.run.params["lambda"] == lambdas[-1]), None
    )
    fig = _figure(14, 4.6)
    axes = fig.subplots(1, 3)
    if sample is not None:
        q = np.asarray(sample.outcome.breaking_points_m, float)
        for n, ax in enumerate(axes[:2]):
            groups = _slot_users(sample, n)
            _users(ax, groups)
            _path(ax, q[: n + 2], STYLE["online-greedy"], "online greedy so far")
            sizes = ", ".join(str(len(g)) for g in groups)
            _frame(ax, sample, f"λ = {lambdas[-1]:g}, slot {n + 1}: users per group {sizes}")
            _legend_below(ax, ncol=3)
    shades = colormaps["plasma"](np.linspace(0.0, 0.8, len(lambdas)))
    ax = axes[2]
    for rate, shade in zip(lambdas, shades, strict=True):
        mine = [r for r in rows if r.run.params["lambda"] == rate]
        for variant, ls in (("online-greedy", "-"), ("global", "--")):
            points = np.array(curve(mine, variant, "P_max_w"))
            _band(ax, points, shade, f"λ={rate:g} {variant}", ls)
    ax.plot([], [], color="k", ls="-", label="solid: online greedy")
    ax.plot([], [], color="k", ls="--", label="dashed: offline global")
    ax.set_xscale("log", base=2)
    _rate_axes(ax, "P_max_w")
    ax.set_title(f"{name}: online greedy (solid), offline global (dashed)", fontsize=9)
    return fig


def energy_figure(name: str, rows: Sequence[Row]) -> Any:
    """Issue 12: rate vs budget (global, asm) and the trajectories at three budgets."""
    fig = _figure(11, 4.8)
    left, right = fig.subplots(1, 2)
    budgets = sorted({r.run.params["budget_J"] for r in rows})
    picks = [budgets[0], budgets[len(budgets) // 2], budgets[-1]] if budgets else []
    shades = colormaps["viridis"](np.linspace(0.0, 0.85, max(1, len(picks))))
    shown = None
    for budget, shade in zip(picks, shades, strict=True):
        row = _first(rows, "global", budget_J=budget)
        if row is not None:
            shown = shown or row
            energy = row.outcome.propulsion_energy_j or float("nan")
            _path(
                left,
                row.outcome.breaking_points_m,
                shade,
                f"budget {budget:.0f} J (uses {energy:.0f} J)",
            )
    if shown is not None:
        _users(left, _slot_users(shown))
        _frame(left, shown, f"{name}: global trajectories, seed {shown.run.seed}")
    _legend_below(left, ncol=2)
    for method in ("global", "asm"):
        points = np.array(curve(rows, method, "budget_J"))
        if len(points):
            _band(
                ax=right,
                points=points,
                colour=STYLE[method],
                label=f"{method} ({int(points[:, 4].min())} seed(s) per point)",
                method=method,
            )
    if budgets:
        right.axvline(budgets[0], color="0.5", ls=":", lw=1)
        right.annotate(
            "least energy",
            (budgets[0], 0.02),
            xycoords=("data", "axes fraction"),
            fontsize=7,
            color="0.4",
            rotation=90,
            ha="right",
        )
    _rate_axes(right, "budget_J")
    right.set_title(f"{name}: total rate vs energy budget (mean, min-max over seeds)", fontsize=9)
    return fig


def altitude_figure(name: str, rows: Sequence[Row]) -> Any:
    """Issue 12: rate vs H_max per environment, and the altitude profiles of one seed."""
    from service.reproduce.experiments import ENVIRONMENTS

    fig = _figure(11, 4.8)
    left, right = fig.subplots(1, 2)
    shades = {"free_space": "tab:blue", "urban": "tab:orange", "dense_urban": "tab:red"}
    marks = {"free_space": "o", "urban": "^", "dense_urban": "s"}
    seed = min((r.run.seed for r in ok_rows(rows, "global")), default=None)
    for e, env in enumerate(ENVIRONMENTS):
        mine = [r for r in rows if r.run.params.get("environment") == float(e)]
        points = np.array(curve(mine, "global", "H_max_m"))
        if len(points):
            left.plot(points[:, 0], points[:, 1], marker=marks[env], color=shades[env], label=env)
            left.fill_between(
                points[:, 0], points[:, 2], points[:, 3], color=shades[env], alpha=0.15
            )
        top = max((r.run.params["H_max_m"] for r in mine), default=None)
        for r in ok_rows(mine, "global"):
            if r.run.seed == seed and r.run.params["H_max_m"] == top and r.outcome.altitudes_m:
                z = r.outcome.altitudes_m
                right.plot(
                    range(len(z)),
                    z,
                    marker=marks[env],
                    color=shades[env],
                    label=f"{env}: range [20, {top:g}] m",
                )
    _rate_axes(left, "H_max_m")
    left.set_title(f"{name}: total rate vs altitude range (global, mean, min-max)", fontsize=9)
    right.set_xlabel("breaking point n")
    right.set_ylabel("altitude z[n] (m)")
    right.grid(alpha=0.3)
    right.set_ylim(bottom=0.0)
    _legend_below(right, ncol=1, fontsize=7)
    right.set_title(f"chosen altitude profiles, seed {seed}", fontsize=9)
    return fig


def _fleet_paths(ax: Any, row: Row, title: str) -> None:
    """Every UAV's breaking points over the users, start triangles and end squares."""
    _users(ax, _slot_users(row), label=False)
    shades = colormaps["Dark2"](np.arange(max(1, len(row.outcome.uav_breaking_points_m))))
    for k, (points, shade) in enumerate(
        zip(row.outcome.uav_breaking_points_m, shades, strict=True)
    ):
        q = np.asarray(points, float)
        ax.plot(q[:, 0], q[:, 1], marker=".", color=shade, lw=1.5, label=f"UAV {k + 1}")
        ax.plot(*q[0], marker="^", color=shade, ms=8, ls="none")
        ax.plot(*q[-1], marker="s", color=shade, ms=7, ls="none", mfc="none")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    _legend_below(ax, ncol=4)


def _fleet_rates(ax: Any, rows: Sequence[Row], least: bool, ylabel: str) -> None:
    from service.reproduce.experiments import BANDS

    for bands, colour in zip(BANDS, ("tab:blue", "tab:orange"), strict=True):
        by_k: dict[float, list[float]] = {}
        for r in ok_rows(rows, bands):
            o = r.outcome
            value = o.least_group_rate_bps_hz if least else o.total_rate_bps_hz
            by_k.setdefault(r.run.params["K"], []).append(value)
        if by_k:
            ks = sorted(by_k)
            points = np.array(
                [(k, np.mean(by_k[k]), np.min(by_k[k]), np.max(by_k[k])) for k in ks], float
            )
            _band(ax, points, colour, f"{bands} bands")
            ax.set_xticks(ks)
    ax.set_xlabel("number of UAVs K")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    _legend_below(ax, ncol=2, fontsize=7)


def fleet_figure(name: str, rows: Sequence[Row]) -> Any:
    """Issue 25: the largest fleet's paths, then total and least group rate vs K."""
    fig = _figure(14, 4.8)
    paths, totals, leasts = fig.subplots(1, 3)
    top = max((r.run.params["K"] for r in ok_rows(rows, "orthogonal")), default=None)
    shown = _first(rows, "orthogonal", K=top) if top is not None else None
    if shown is not None:
        _fleet_paths(paths, shown, f"{name}: {top:g} UAVs (orthogonal), seed {shown.run.seed}")
    _fleet_rates(totals, rows, False, "total rate (bit/s/Hz)")
    totals.set_title(f"{name}: total rate vs K (mean, min-max over seeds)", fontsize=9)
    per_user = name == "fleet_wzz"
    _fleet_rates(leasts, rows, True, "least group's mean rate (bit/s/Hz)")
    if per_user:
        from service.reproduce.fleet_scenarios import wzz_tdma_bound_bps_hz

        bound = wzz_tdma_bound_bps_hz()
        leasts.axhline(bound, color="0.3", ls=":", lw=1)
        leasts.annotate(
            f"TDMA bound, one UAV: {bound:.4f}", (0.02, bound), xycoords=("axes fraction", "data"),
            fontsize=7, va="bottom",
        )
    leasts.set_title(f"{name}: least {'user' if per_user else 'group'} rate vs K", fontsize=9)
    return fig


DRAW: dict[str, Callable[[str, Sequence[Row]], Any]] = {
    "fig3new": sweep_figure,
    "fig5new": sweep_figure,
    "fig71": panels_figure,
    "unicast3": panels_figure,
    "mobileuser": mobile_figure,
    "fig8": online_figure,
    "fig9": online_figure,
    "fig13new": poisson_figure,
    "energy": energy_figure,
    "altitude": altitude_figure,
    "fleet": fleet_figure,  # issue 25
    "fleet_wzz": fleet_figure,
}


def draw(name: str, rows: Sequence[Row], out_dir: Path) -> Path | None:
    """Write ``out_dir/NAME.png``; None when the experiment has nothing to plot."""
    fig = DRAW[name](name, rows)
    if fig is None:
        return None
    fig.suptitle(EXPERIMENTS[name].title, fontsize=11)
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=110)
    return path
