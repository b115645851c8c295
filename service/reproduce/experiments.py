"""The experiments of the paper's Section VI (``sec:simulation``), as lists of runs.

Each experiment is named after the paper's figure label and expands, for a
:class:`Settings`, into :class:`Run` objects: one planner :class:`Task` with
the figure's parameters, the seed and the *variant* (a method, ``paper``,
``asm``, ``global``, or an online policy).  Parameters follow the paper:
P_max = 2 W, users uniform in a disk of radius 50 m around the origin,
σ² = −90 dBW, H = 25 m, V_max = 10 m/s, μ0 = −30 dB (the stopping rules
ε1 = 1e-2 m, ε2 = 1e-3 W are the planner's own).  The paper does not state
the start and end points; they are :class:`Settings` fields.

Users are drawn once per seed from a fixed pool so that experiments share
scenarios and nested sets are really nested: group g's user u is pool point
``g * POOL_PER_GROUP + u``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.reproduce.fleet_scenarios import MAX_UAVS, WZZ_USERS, wide_request, wzz_request
from service.reproduce.tasks import Mobility, Task

METHODS = ("paper", "asm", "global")
ONLINE = ("online-greedy", "online-receding")
POOL_PER_GROUP = 16
AREA_RADIUS_M = 50.0
USER_SPEED_MPS = (0.0, 3.0)


@dataclass(frozen=True)
class Settings:
    """What a reproduction runs: seeds, start/end points, and full or quick sweeps.

    ``paper_budget`` caps the number of distinct ``paper`` instances (the
    published algorithm takes tens of seconds each); ``None`` runs it wherever
    the other methods run.  See :func:`limit_paper`.
    """

    seeds: tuple[int, ...] = (0, 1, 2)
    start_m: tuple[float, float] = (-20.0, 0.0)
    end_m: tuple[float, float] = (20.0, 0.0)
    quick: bool = False
    methods: tuple[str, ...] = METHODS
    paper_budget: int | None = None


@dataclass(frozen=True)
class Run:
    """One point of one figure: parameters, seed, variant, and the task computing it."""

    experiment: str
    seed: int
    params: dict[str, float]
    variant: str
    task: Task


@dataclass(frozen=True)
class Experiment:
    """A figure: its label, the paper's claim, the swept parameter and its runs."""

    name: str
    title: str
    claim: str
    x: str  # the swept parameter's key in Run.params ("" when nothing is swept)
    build: Callable[[Settings], list[Run]] = field(repr=False)


def user_pool(seed: int, groups: int = 12) -> Any:
    """``(groups, POOL_PER_GROUP, 2)`` users uniform in the disk, a pure function of ``seed``."""
    rng = np.random.default_rng([seed, 2202_06127])
    count = groups * POOL_PER_GROUP
    radius = AREA_RADIUS_M * np.sqrt(rng.uniform(size=count))
    theta = rng.uniform(0.0, 2.0 * np.pi, size=count)
    points = np.stack([radius * np.cos(theta), radius * np.sin(theta)], axis=-1)
    return points.reshape(groups, POOL_PER_GROUP, 2)


def request(
    settings: Settings,
    groups: list[Any],
    *,
    duration_s: float,
    slots: int,
    min_rate_bps_hz: float,
    method: str,
    max_power_w: float = 2.0,
) -> dict[str, Any]:
    """A planner request (the ``skycast plan`` contract) with the paper's constants."""
    return {
        "uav": {
            "start_m": list(settings.start_m),
            "end_m": list(settings.end_m),
            "altitude_m": 25.0,
            "max_speed_mps": 10.0,
            "max_power_w": max_power_w,
        },
        "horizon": {"duration_s": duration_s, "slots": slots},
        "channel": {"ref_gain_db": -30.0, "noise_power_dbw": -90.0},
        "groups": [
            {
                "name": f"g{g + 1}",
                "min_rate_bps_hz": min_rate_bps_hz,
                "users": [
                    {"name": f"u{u + 1}", "position_m": [float(p[0]), float(p[1])]}
                    for u, p in enumerate(np.asarray(users).reshape(-1, 2))
                ],
            }
            for g, users in enumerate(groups)
        ],
        "solver": {"method": method},
    }


def reachable(settings: Settings, duration_s: float) -> bool:
    """Start and end can be joined within the horizon at V_max (otherwise the point is skipped)."""
    gap = float(
        np.hypot(settings.end_m[0] - settings.start_m[0], settings.end_m[1] - settings.start_m[1])
    )
    return gap <= 10.0 * duration_s


def _offline(
    name: str, settings: Settings, params: dict[str, float], groups: list[Any], seed: int, **kw: Any
) -> list[Run]:
    if not reachable(settings, float(kw["duration_s"])):
        return []
    return [
        Run(name, seed, params, m, Task("plan", request(settings, groups, method=m, **kw)))
        for m in settings.methods
    ]


#: Swept values, full and ``--quick``.
SWEEPS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "T_s": ((5, 10, 15, 20, 25), (5, 15, 25)),
    "N": ((4, 6, 8, 10, 12), (4, 8, 12)),
    "lambda": ((3, 6, 9), (3, 9)),
    "P_max_w": ((0.5, 1.0, 2.0, 4.0), (0.5, 2.0)),
}


def sweep(settings: Settings, key: str) -> tuple[float, ...]:
    """The values of swept parameter ``key`` for these settings."""
    full, quick = SWEEPS[key]
    return quick if settings.quick else full


def fig3new(s: Settings) -> list[Run]:
    runs: list[Run] = []
    for seed in s.seeds:
        groups = list(user_pool(seed)[:3, :5])
        for t in sweep(s, "T_s"):
            kw = {"duration_s": float(t), "slots": 5, "min_rate_bps_hz": 0.25}
            runs += _offline("fig3new", s, {"T_s": float(t)}, groups, seed, **kw)
    return runs


def fig5new(s: Settings) -> list[Run]:
    runs: list[Run] = []
    for seed in s.seeds:
        groups = list(user_pool(seed)[:3, :5])
        for n in sweep(s, "N"):
            kw = {"duration_s": 12.5 * n / 10.0, "slots": int(n), "min_rate_bps_hz": 0.25}
            runs += _offline("fig5new", s, {"N": float(n)}, groups, seed, **kw)
    return runs


def fig71(s: Settings) -> list[Run]:
    runs: list[Run] = []
    for seed in s.seeds:
        pool = user_pool(seed)
        for users in (3, 5, 7):
            kw = {"duration_s": 10.0, "slots": 6, "min_rate_bps_hz": 0.25}
            runs += _offline("fig71", s, {"U_g": float(users)}, list(pool[:3, :users]), seed, **kw)
    return runs


def unicast3(s: Settings) -> list[Run]:
    runs: list[Run] = []
    for seed in s.seeds:
        twelve = user_pool(seed)[:3, :4].reshape(12, 2)  # the 12 users of the 3 x 4 split
        for n_groups in (3, 6, 12):
            groups = list(twelve.reshape(n_groups, 12 // n_groups, 2))
            kw = {"duration_s": 10.0, "slots": 6, "min_rate_bps_hz": 0.08}
            runs += _offline("unicast3", s, {"G": float(n_groups)}, groups, seed, **kw)
    return runs


def _mobile(
    name: str,
    s: Settings,
    seed: int,
    variants: tuple[str, ...],
    *,
    params: dict[str, float] | None = None,
    groups: list[Any] | None = None,
    max_power_w: float = 2.0,
    poisson_rate: float | None = None,
) -> list[Run]:
    """Offline plans on realised tracks and online runs, all on the same mobility draw.

    T = 12 s, N = 6, C_rsv = 0.25 bit/s/Hz; by default G = 3 groups of 5 users.
    """
    if not reachable(s, 12.0):
        return []
    if groups is None:
        groups = list(user_pool(seed)[:3, :5])
    mobility = Mobility(seed, USER_SPEED_MPS, poisson_rate, AREA_RADIUS_M)
    kw: dict[str, Any] = {"duration_s": 12.0, "slots": 6, "min_rate_bps_hz": 0.25}
    runs = []
    for variant in variants:
        if variant in METHODS:
            req = request(s, groups, method=variant, max_power_w=max_power_w, **kw)
            task = Task("plan", req, mobility)
        else:
            req = request(s, groups, method="global", max_power_w=max_power_w, **kw)
            policy = variant.removeprefix("online-").removesuffix("-noreach")
            reach = not variant.endswith("-noreach")
            task = Task("online", req, mobility, policy=policy, reachability=reach)
        runs.append(Run(name, seed, params or {}, variant, task))
    return runs


def mobileuser(s: Settings) -> list[Run]:
    return [r for seed in s.seeds for r in _mobile("mobileuser", s, seed, s.methods)]


def fig8(s: Settings) -> list[Run]:
    return [r for seed in s.seeds for r in _mobile("fig8", s, seed, (*s.methods, *ONLINE))]


def fig9(s: Settings) -> list[Run]:
    variants = ("online-greedy", "online-greedy-noreach")
    return [r for seed in s.seeds for r in _mobile("fig9", s, seed, variants)]


def initial_poisson_groups(seed: int, rate: float) -> list[Any]:
    """Slot-1 users of fig13new: Poisson(λ) per group (at least one), uniform in the disk."""
    rng = np.random.default_rng([seed, 13, round(rate * 1000)])
    sizes = np.maximum(1, rng.poisson(rate, size=3))
    pool = user_pool(seed)
    return [pool[g, : int(sizes[g])] if sizes[g] <= POOL_PER_GROUP else pool[g] for g in range(3)]


def fig13new(s: Settings) -> list[Run]:
    runs: list[Run] = []
    variants = (*s.methods, *ONLINE)
    for seed in s.seeds:
        for rate in sweep(s, "lambda"):
            groups = initial_poisson_groups(seed, float(rate))
            for power in sweep(s, "P_max_w"):
                params = {"lambda": float(rate), "P_max_w": float(power)}
                runs += _mobile(
                    "fig13new",
                    s,
                    seed,
                    variants,
                    params=params,
                    groups=groups,
                    max_power_w=float(power),
                    poisson_rate=float(rate),
                )
    return runs


# --- issue 12: research extensions (energy budget, altitude range per environment)
#: Budgets of ``energy``: from the least energy any plan needs to the most any plan can
#: use (every slot at the worst speed up to V_max), i.e. to unconstrained.
ENERGY_STEPS = ((0.0, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0), (0.0, 0.2, 0.5, 1.0))
ENVIRONMENTS = ("free_space", "urban", "dense_urban")
ALTITUDE_MAX = ((20.0, 40.0, 60.0, 100.0, 150.0), (20.0, 60.0, 150.0))
ALTITUDE_MIN_M = 20.0


def energy_budgets(settings: Settings, duration_s: float, slots: int) -> list[float]:
    """The swept budgets (J): least energy to the largest any plan can use."""
    from planner.energy import DEFAULT_PROPULSION, least_energy_j

    gap = float(
        np.hypot(settings.end_m[0] - settings.start_m[0], settings.end_m[1] - settings.start_m[1])
    )
    tau = duration_s / slots
    least = least_energy_j(DEFAULT_PROPULSION, gap, slots, tau, 10.0)
    most = float(np.max(DEFAULT_PROPULSION.power_w(np.linspace(0.0, 10.0, 1001)))) * duration_s
    steps = ENERGY_STEPS[1] if settings.quick else ENERGY_STEPS[0]
    return [least + f * (most - least) for f in steps]


def energy(s: Settings) -> list[Run]:
    runs: list[Run] = []
    kw: dict[str, Any] = {"duration_s": 10.0, "slots": 6, "min_rate_bps_hz": 0.25}
    if not reachable(s, 10.0):
        return runs
    budgets = energy_budgets(s, 10.0, 6)
    for seed in s.seeds:
        groups = list(user_pool(seed)[:3, :5])
        for k, budget in enumerate(budgets):
            for method in ("global", "asm"):
                req = request(s, groups, method=method, **kw)
                req["uav"]["energy_budget_j"] = float(budget)
                params = {"budget_J": round(float(budget), 3), "step": float(k)}
                runs.append(Run("energy", seed, params, method, Task("plan", req)))
    return runs


def altitude(s: Settings) -> list[Run]:
    runs: list[Run] = []
    kw: dict[str, Any] = {"duration_s": 10.0, "slots": 6, "min_rate_bps_hz": 0.1}
    if not reachable(s, 10.0):
        return runs
    tops = ALTITUDE_MAX[1] if s.quick else ALTITUDE_MAX[0]
    for seed in s.seeds:
        groups = list(user_pool(seed)[:3, :5])
        for e, env in enumerate(ENVIRONMENTS):
            for top in tops:
                req = request(s, groups, method="global", **kw)
                req["uav"]["altitude_m"] = {"min": ALTITUDE_MIN_M, "max": float(top)}
                if env != "free_space":
                    req["channel"].update(model="probabilistic_los", environment=env)
                params = {"H_max_m": float(top), "environment": float(e)}
                runs.append(Run("altitude", seed, params, "global", Task("plan", req)))
    return runs


# --- issue 25: fleets
#: The fleet experiments' variants: the band mode (every plan by ``global``).
BANDS = ("orthogonal", "shared")
#: Fleet sizes of ``fleet_wzz`` (at most one UAV per two of its six users).
WZZ_FLEETS = (1, 2, 3)


def fleet(s: Settings) -> list[Run]:
    """Total and least group rate vs the number of UAVs (1 to 4) on the wide scenario."""
    runs = []
    for seed in s.seeds:
        for k in range(1, MAX_UAVS + 1):
            for bands in BANDS:
                task = Task("fleet", wide_request(seed, k, bands))
                runs.append(Run("fleet", seed, {"K": float(k)}, bands, task))
    return runs


def fleet_wzz(s: Settings) -> list[Run]:
    """Wu–Zeng–Zhang's K = 6 single-user groups (deterministic: the first seed only)."""
    seed = s.seeds[0] if s.seeds else 0
    return [
        Run("fleet_wzz", seed, {"K": float(k)}, bands, Task("fleet", wzz_request(k, bands)))
        for k in WZZ_FLEETS
        for bands in BANDS
    ]


def limit_paper(runs: dict[str, list[Run]], budget: int | None) -> dict[str, list[Run]]:
    """Keep at most ``budget`` distinct ``paper`` instances, spread over the experiments.

    The instances are taken round-robin across the experiments (in their
    order), each experiment's in its own order (seed by seed, sweep order),
    so that every experiment gets a ``paper`` comparison before any gets a
    second one.  Runs sharing a task (``mobileuser`` and ``fig8``) share the cost.
    """
    if budget is None:
        return runs
    queues = [[r for r in batch if r.variant == "paper"] for batch in runs.values()]
    kept: set[str] = set()
    for depth in range(max((len(q) for q in queues), default=0)):
        for queue in queues:
            if depth < len(queue) and len(kept) < budget:
                kept.add(queue[depth].task.key)
    return {
        name: [r for r in batch if r.variant != "paper" or r.task.key in kept]
        for name, batch in runs.items()
    }


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            "fig3new",
            "Trajectories and total rate vs T (N = 5)",
            "As the communication time T grows at fixed N, the total rate increases.",
            "T_s",
            fig3new,
        ),
        Experiment(
            "fig5new",
            "Trajectories and total rate vs N at S_max = 12.5 m",
            "With S_max fixed, more breaking points (and a longer T) give a higher total rate.",
            "N",
            fig5new,
        ),
        Experiment(
            "fig71",
            "Trajectories and total rate vs users per group (nested sets)",
            "Adding users to the multicast groups lowers the total rate or leaves it unchanged.",
            "U_g",
            fig71,
        ),
        Experiment(
            "unicast3",
            "Multicast to unicast: the same 12 users in 3, 6 and 12 groups",
            "Splitting the 12 users into more, smaller groups (towards unicast) raises the "
            "total rate.",
            "G",
            unicast3,
        ),
        Experiment(
            "mobileuser",
            "Mobile users with known tracks: time lapse and trajectory",
            "With the users' tracks known in advance, the same algorithm plans the whole "
            "trajectory before take-off.",
            "",
            mobileuser,
        ),
        Experiment(
            "fig8",
            "Online vs offline on the same realised tracks",
            "The online trajectory and total rate are the same as the offline ones, "
            "and both reach the end point.",
            "",
            fig8,
        ),
        Experiment(
            "fig9",
            "Online without the reachability constraint (qmobile)",
            "Without constraint qmobile the UAV does not reach its end point; with it, it does.",
            "",
            fig9,
        ),
        Experiment(
            "fig13new",
            "Poisson-varying group sizes online: total rate vs P_max for several λ",
            "The total rate grows with P_max, and a larger λ (more users) lowers it or leaves "
            "it unchanged.",
            "P_max_w",
            fig13new,
        ),
        Experiment(
            "energy",
            "Research extension: total rate vs propulsion-energy budget (Zeng et al. 2019)",
            "A larger energy budget never lowers the optimal total rate (the feasible sets are "
            "nested), from the least energy any plan needs up to the unconstrained plan.",
            "budget_J",
            energy,
        ),
        Experiment(
            "altitude",
            "Research extension: total rate vs altitude range [20 m, H_max] per environment",
            "A wider altitude range never lowers the optimal total rate; under free space the "
            "lowest altitude is optimal, under probabilistic LoS (Al-Hourani et al. 2014) the "
            "UAV climbs in denser environments.",
            "H_max_m",
            altitude,
        ),
        Experiment(
            "fleet",
            "Fleet (issue 25): total and least group rate vs the number of UAVs, "
            "groups 300 m apart",
            "More UAVs never lower the total rate, and they raise the least group's rate: one "
            "UAV cannot serve groups 300 m apart well.",
            "K",
            fleet,
        ),
        Experiment(
            "fleet_wzz",
            f"Fleet (issue 25) in Wu–Zeng–Zhang's setting: {WZZ_USERS} single-user groups, "
            "H = 100 m, P = 0.1 W",
            "Wu–Zeng–Zhang (TDMA unicast) bound one UAV's max-min rate by "
            "log2(1 + Pρ0/(H²σ²))/K = 1.6612 bit/s/Hz; more UAVs raise the per-user rate.",
            "K",
            fleet_wzz,
        ),
    )
}
