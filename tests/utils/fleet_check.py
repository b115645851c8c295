"""An independent check of a fleet plan (issue 25), written from the model in CONTRACTS.md.

It does not import the planner.  From a fleet request (``uavs`` + ``fleet``) and a
fleet result it recomputes, loop by loop,

* every group's rate from its server's breaking point and the powers, in both band
  modes: ``orthogonal`` (each UAV its own band: today's NOMA rate among the UAV's own
  groups, SIC order by group gain from that UAV) and ``shared`` (one band: per user

  .. math:: \\mathrm{SINR}_u = \\frac{p_g h_{ku}}{h_{ku} \\sum_{j \\in O^k_g} p_j
            + \\sum_{l \\ne k} P_l[n] h_{lu} + 1},

  the group's rate the least over its present users of ``log2(1 + SINR_u)``);
* the reported per-UAV, per-group and total rates, the power budgets, zero power
  (and zero rate) where a UAV does not serve, the minimum rates;
* the association rules (a known server per slot and group; a fixed association
  respected; no change between slots unless ``reassociate``);
* each UAV's reachability (V_max·τ per slot, its start and end), with kinematics its
  sampled trajectory (:mod:`tests.utils.kinematics_check`) and, with an ``airspace``,
  its path clear of it (:mod:`tests.utils.airspace_check`);
* the separation: the least distance between every pair of constant-speed chords
  of every slot (closed form) is at least ``d`` and ``min_separation_m`` is the
  least of them (with kinematics: the sampled trajectories, sample by sample).

A fleet of one is today's single-UAV result: it is checked by
:func:`tests.utils.reference.check_result` on the request with ``uav`` = that entry.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from tests.utils.airspace_check import assert_path_clear, segment_clearances_m
from tests.utils.kinematics_check import check_trajectory
from tests.utils.reference import check_result, db, slot_users

Point = Sequence[float]
#: Relative slack of the separation and budget checks (the contract's ``d - 1e-9 d``).
SEPARATION_RTOL = 1e-9
FLEET_DEFAULTS: dict[str, Any] = {
    "bands": "orthogonal",
    "min_separation_m": 10.0,
    "association": "auto",
    "reassociate": False,
}


def fleet_planner_present() -> bool:
    """Whether the fleet planner (``planner.fleet``, issue 25) is installed in this tree."""
    try:
        import planner.fleet  # noqa: F401 - only asked whether it imports
    except ImportError:
        return False
    return True


def fleet_settings(request: dict[str, Any]) -> dict[str, Any]:
    """The request's ``fleet`` object with the contract's defaults filled in."""
    return {**FLEET_DEFAULTS, **(request.get("fleet") or {})}


def pair_min_distance_m(a0: Point, a1: Point, b0: Point, b1: Point) -> float:
    """Least distance between two points moving at constant speed a0->a1 and b0->b1 over [0, 1].

    The relative position ``w(t) = w0 + t dw`` is linear in t, so the least of ``|w|``
    is at ``t* = clip(-w0·dw / |dw|², 0, 1)``.
    """
    w0 = (a0[0] - b0[0], a0[1] - b0[1])
    dw = (a1[0] - a0[0] - (b1[0] - b0[0]), a1[1] - a0[1] - (b1[1] - b0[1]))
    dd = dw[0] ** 2 + dw[1] ** 2
    t = 0.0 if dd == 0.0 else min(1.0, max(0.0, -(w0[0] * dw[0] + w0[1] * dw[1]) / dd))
    return math.hypot(w0[0] + t * dw[0], w0[1] + t * dw[1])


def _altitude(uav_request: dict[str, Any], uav_result: dict[str, Any], slot: int) -> float:
    """UAV altitude in ``slot`` (1-based): the request's, or the result's for an altitude range."""
    fixed = uav_request.get("altitude_m")
    if isinstance(fixed, (int, float)):
        return float(fixed)
    profile = uav_result.get("altitudes_m")
    if profile is not None:
        return float(profile[slot] if len(profile) > slot else profile[slot - 1])
    return float(uav_result["altitude_m"])


def user_gain(q: Point, user: Point, altitude_m: float, mu0: float, sigma2: float) -> float:
    """Normalised free-space gain h = μ0 / ((H² + |q - r|²) σ²)."""
    return mu0 / ((altitude_m**2 + (q[0] - user[0]) ** 2 + (q[1] - user[1]) ** 2) * sigma2)


def slot_rates(
    bands: str,
    points: Sequence[Point],
    altitudes_m: Sequence[float],
    users: list[list[Point]],
    server: Sequence[int],
    power_w: Sequence[Sequence[float]],
    mu0: float,
    sigma2: float,
) -> list[float]:
    """Each group's rate in one slot, from its server ``server[g]`` (0 for an absent group).

    ``points[k]`` and ``altitudes_m[k]`` are UAV k's position and altitude,
    ``power_w[k][g]`` its power to group g.
    """
    n_uavs, n_groups = len(points), len(users)
    # gain[k][g][u] of every user from every UAV; group gain from k = its worst user's
    gain = [
        [[user_gain(points[k], r, altitudes_m[k], mu0, sigma2) for r in group] for group in users]
        for k in range(n_uavs)
    ]
    group_gain = [[min(gs) if gs else 0.0 for gs in gain[k]] for k in range(n_uavs)]
    total_w = [sum(power_w[k][g] for g in range(n_groups)) for k in range(n_uavs)]
    out = []
    for g in range(n_groups):
        if not users[g]:
            out.append(0.0)
            continue
        k = server[g]
        own = [j for j in range(n_groups) if server[j] == k and users[j]]
        # the SIC order: the larger gain, on an exact tie the lower index (planner.model)
        gg = group_gain[k]
        stronger = sum(power_w[k][j] for j in own if gg[j] > gg[g] or (gg[j] == gg[g] and j < g))
        best = math.inf
        for u in range(len(users[g])):
            h = gain[k][g][u]
            other = 0.0
            if bands == "shared":
                other = sum(total_w[m] * gain[m][g][u] for m in range(n_uavs) if m != k)
            sinr = power_w[k][g] * h / (h * stronger + other + 1.0)
            best = min(best, math.log2(1.0 + sinr))
        out.append(best)
    return out


def _close(got: float, want: float, rtol: float) -> bool:
    return math.isclose(got, want, rel_tol=rtol, abs_tol=1e-9)


def _check_association(
    request: dict[str, Any], result: dict[str, Any], names: list[str], n: int
) -> list[list[int]]:
    settings = fleet_settings(request)
    groups = [g["name"] for g in request["groups"]]
    assoc = result["association"]
    assert len(assoc) == n and all(len(row) == len(groups) for row in assoc), (
        f"association: shape is not {n} x {len(groups)}"
    )
    server = []
    for s, row in enumerate(assoc):
        for g, who in enumerate(row):
            assert who in names, f"association[{s}][{g}]: {who!r} is not a UAV of the fleet"
        server.append([names.index(who) for who in row])
    fixed = settings["association"]
    if isinstance(fixed, dict):
        for g, group in enumerate(groups):
            for s in range(n):
                assert assoc[s][g] == fixed[group], (
                    f"association: slot {s + 1} group {group} served by {assoc[s][g]}, "
                    f"fixed to {fixed[group]}"
                )
    if not settings["reassociate"]:
        for g, group in enumerate(groups):
            changed = {assoc[s][g] for s in range(n)}
            assert len(changed) == 1, (
                f"association: group {group} changes server between slots ({sorted(changed)}) "
                "with reassociate false"
            )
    assert result["fleet"]["bands"] == settings["bands"], "fleet.bands: not the requested bands"
    assert math.isclose(result["fleet"]["min_separation_m"], settings["min_separation_m"]), (
        "fleet.min_separation_m: not the requested d"
    )
    assert result["fleet"]["reassociate"] == settings["reassociate"], "fleet.reassociate"
    return server


def _check_reachability(request: dict[str, Any], result: dict[str, Any], n: int) -> None:
    horizon = request["horizon"]
    tau = horizon["duration_s"] / n
    for k, (spec, got) in enumerate(zip(request["uavs"], result["uavs"], strict=True)):
        q = got["breaking_points_m"]
        assert len(q) == n + 1, f"uavs[{k}].breaking_points_m: {len(q)} points, not {n + 1}"
        assert math.dist(q[0], spec["start_m"]) <= 1e-9, f"reachability: uavs[{k}] not at start"
        assert math.dist(q[-1], spec["end_m"]) <= 1e-9, f"reachability: uavs[{k}] not at end"
        step = spec["max_speed_mps"] * tau
        for s in range(1, n + 1):
            length = math.dist(q[s], q[s - 1])
            assert length <= step * (1 + 1e-9), (
                f"reachability: uavs[{k}] slot {s} flies {length:.6g} m > V_max·τ = {step:.6g} m"
            )
        if "max_accel_mps2" in spec:  # kinematics: the UAV's sampled trajectory (issue 21)
            assert "trajectory" in got, f"kinematics: uavs[{k}] has no trajectory"
            try:
                check_trajectory(
                    got["trajectory"],
                    q,
                    got["velocities_mps"],
                    tau,
                    spec["max_speed_mps"],
                    spec["max_accel_mps2"],
                    spec.get("max_jerk_mps3"),
                    spec.get("start_velocity_mps", [0.0, 0.0]),
                    spec.get("end_velocity_mps", [0.0, 0.0]),
                )
            except AssertionError as exc:
                raise AssertionError(f"kinematics: uavs[{k}]: {exc}") from exc
        if request.get("airspace"):
            try:
                assert_path_clear(request["airspace"], q)
            except AssertionError as exc:
                raise AssertionError(f"airspace: uavs[{k}]: {exc}") from exc


def _positions(result: dict[str, Any], uav: dict[str, Any]) -> list[list[float]]:
    """A UAV's sampled trajectory; without kinematics (a mixed fleet) its constant-speed
    chords sampled at the same instants as the fleet's trajectories."""
    if "trajectory" in uav:
        return list(uav["trajectory"]["position_m"])
    dt = next(u["trajectory"]["dt_s"] for u in result["uavs"] if "trajectory" in u)
    per_slot = round(result["slot_duration_s"] / dt)
    q = uav["breaking_points_m"]
    out = []
    for s in range((len(q) - 1) * per_slot + 1):
        n, r = divmod(s, per_slot)
        if n == len(q) - 1:
            out.append(list(q[-1]))
            continue
        f = r / per_slot
        out.append([q[n][c] + f * (q[n + 1][c] - q[n][c]) for c in range(2)])
    return out


def least_separation_m(result: dict[str, Any]) -> tuple[float, str]:
    """The least distance between any two UAVs over the horizon, and where it is."""
    uavs = result["uavs"]
    best, where = math.inf, "no pair"
    for i in range(len(uavs)):
        for j in range(i + 1, len(uavs)):
            if "trajectory" in uavs[i] or "trajectory" in uavs[j]:
                pi, pj = _positions(result, uavs[i]), _positions(result, uavs[j])
                for s, (a, b) in enumerate(zip(pi, pj, strict=True)):
                    d = math.dist(a, b)
                    if d < best:
                        best, where = d, f"{uavs[i]['name']}/{uavs[j]['name']} sample {s}"
                continue
            qi, qj = uavs[i]["breaking_points_m"], uavs[j]["breaking_points_m"]
            for s in range(1, len(qi)):
                d = pair_min_distance_m(qi[s - 1], qi[s], qj[s - 1], qj[s])
                if d < best:
                    best, where = d, f"{uavs[i]['name']}/{uavs[j]['name']} slot {s}"
    return best, where


def _check_separation(request: dict[str, Any], result: dict[str, Any], rtol: float) -> None:
    d = float(fleet_settings(request)["min_separation_m"])
    least, where = least_separation_m(result)
    assert least >= d * (1 - SEPARATION_RTOL), (
        f"separation: {where} comes {least:.6g} m close, below d = {d:g} m"
    )
    assert math.isclose(result["min_separation_m"], least, rel_tol=rtol, abs_tol=1e-9), (
        f"min_separation_m: reported {result['min_separation_m']!r}, least distance {least!r}"
    )


def check_fleet_result(
    request: dict[str, Any], result: dict[str, Any], *, rtol: float = 1e-6
) -> float:
    """Assert that ``result`` is a valid plan of the fleet ``request``; return the recomputed total.

    Raises
    ------
    AssertionError
        naming the first check that fails (``rate``, ``power budget``, ``unserved power``,
        ``min rate``, ``association``, ``reachability``, ``separation``,
        ``min_separation_m``, ``total``).
    """
    if "uavs" not in request:  # today's single-UAV request
        return check_result(request, result, rtol=rtol)
    if len(request["uavs"]) == 1:  # a fleet of one is today's request and result
        assert "uavs" not in result, "fleet of one: result is not today's single-UAV shape"
        single = {k: v for k, v in request.items() if k not in ("uavs", "fleet")}
        single["uav"] = {k: v for k, v in request["uavs"][0].items() if k != "name"}
        return check_result(single, result, rtol=rtol)
    channel = request["channel"]
    model = channel.get("model", "free_space")
    assert model == "free_space", f"fleet_check: channel model {model!r} is not modelled here"
    mu0, sigma2 = db(channel["ref_gain_db"]), db(channel["noise_power_dbw"])
    bands = fleet_settings(request)["bands"]
    n = request["horizon"]["slots"]
    names = [u["name"] for u in request["uavs"]]
    assert [u["name"] for u in result["uavs"]] == names, "uavs: not the request's UAVs in order"
    assert result["groups"] == [g["name"] for g in request["groups"]], "groups: names differ"
    server = _check_association(request, result, names, n)
    _check_reachability(request, result, n)
    _check_separation(request, result, rtol)
    uavs = result["uavs"]
    total, own_totals = 0.0, [0.0] * len(uavs)
    for s in range(1, n + 1):
        present = slot_users(request, s)
        power = [uav["power_w"][s - 1] for uav in uavs]
        for k, spec in enumerate(request["uavs"]):
            assert all(p >= 0.0 for p in power[k]), f"power: uavs[{k}] slot {s} negative power"
            used = sum(power[k])
            assert used <= spec["max_power_w"] * (1 + 1e-9), (
                f"power budget: uavs[{k}] slot {s} uses {used:.9g} W > {spec['max_power_w']} W"
            )
            for g in range(len(present)):
                if server[s - 1][g] != k:
                    assert power[k][g] == 0.0, (
                        f"unserved power: uavs[{k}] slot {s} gives {power[k][g]} W to group "
                        f"{g} it does not serve"
                    )
                    assert uavs[k]["rates_bps_hz"][s - 1][g] == 0.0, (
                        f"rate: uavs[{k}] slot {s} reports a rate for group {g} it does not serve"
                    )
        points = [uav["breaking_points_m"][s] for uav in uavs]
        heights = [_altitude(spec, uav, s) for spec, uav in zip(request["uavs"], uavs, strict=True)]
        got = slot_rates(bands, points, heights, present, server[s - 1], power, mu0, sigma2)
        for g, group in enumerate(request["groups"]):
            k = server[s - 1][g]
            assert _close(got[g], result["rates_bps_hz"][s - 1][g], rtol), (
                f"rate: slot {s} group {group['name']} reported "
                f"{result['rates_bps_hz'][s - 1][g]!r}, the model gives {got[g]!r}"
            )
            assert _close(got[g], uavs[k]["rates_bps_hz"][s - 1][g], rtol), (
                f"rate: uavs[{k}] slot {s} group {group['name']} reported "
                f"{uavs[k]['rates_bps_hz'][s - 1][g]!r}, the model gives {got[g]!r}"
            )
            assert not present[g] or got[g] >= group["min_rate_bps_hz"] - 1e-9, (
                f"min rate: slot {s} group {group['name']} at {got[g]:.6g} below "
                f"{group['min_rate_bps_hz']}"
            )
            own_totals[k] += got[g]
        total += sum(got)
    for k, uav in enumerate(uavs):
        assert _close(uav["total_rate_bps_hz"], own_totals[k], rtol), (
            f"total: uavs[{k}].total_rate_bps_hz {uav['total_rate_bps_hz']!r}, "
            f"the model gives {own_totals[k]!r}"
        )
    assert _close(result["total_rate_bps_hz"], total, rtol), (
        f"total: total_rate_bps_hz {result['total_rate_bps_hz']!r}, the model gives {total!r}"
    )
    bound = result.get("upper_bound_bps_hz")
    if bound is not None:
        assert bound >= total * (1 - rtol), f"total: upper bound {bound!r} below the total {total}"
    return total


# --- Online fleet sessions (issue 25 "Online", issue 21 "Online sessions") -----------------

#: Absolute tolerance of positions and velocities joined between slots.
STATE_ATOL = 1e-6


#: Points between two samples where the Hermite cubic through them is evaluated.
BETWEEN = [i / 8 for i in range(9)]


def _sampled_pair_least_m(
    a: tuple[list[Point], list[Point]], b: tuple[list[Point], list[Point]], dt: float
) -> float:
    """Two segments sampled at the same times (positions, velocities): the least distance at
    the samples and, between them, along the cubics through each pair of samples' positions
    and velocities (the curve itself when the trajectory is piecewise cubic; the chord
    without kinematics), at :data:`BETWEEN`."""

    def at(p: list[Point], v: list[Point], k: int, s: float) -> tuple[float, float]:
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        return (
            h00 * p[k - 1][0] + h10 * dt * v[k - 1][0] + h01 * p[k][0] + h11 * dt * v[k][0],
            h00 * p[k - 1][1] + h10 * dt * v[k - 1][1] + h01 * p[k][1] + h11 * dt * v[k][1],
        )

    return min(
        math.dist(at(*a, k, s), at(*b, k, s)) for k in range(1, len(a[0])) for s in BETWEEN
    )


def _segment(
    previous: Point, answer_uav: dict[str, Any], m: int, tau: float
) -> tuple[list[Point], list[Point]]:
    """The slot's positions and velocities every τ/m (the chord at constant speed without
    kinematics)."""
    if "trajectory" in answer_uav:
        traj = answer_uav["trajectory"]
        return [list(p) for p in traj["position_m"]], [list(v) for v in traj["velocity_mps"]]
    q = answer_uav["breaking_point_m"]
    speed = [(q[0] - previous[0]) / tau, (q[1] - previous[1]) / tau]
    return [
        [previous[0] + s / m * (q[0] - previous[0]), previous[1] + s / m * (q[1] - previous[1])]
        for s in range(m + 1)
    ], [speed] * (m + 1)


def _check_end_reachable(
    spec: dict[str, Any], k: int, slot: int, n: int, tau: float, q: Point, v: Point
) -> None:
    """Necessary conditions for the end state to stay reachable from (q, v) in the remaining
    time T_r under ‖p''‖ ≤ A and ‖p'‖ ≤ V: ‖end − q − v T_r‖ ≤ A T_r²/2,
    ‖v_end − v‖ ≤ A T_r and ‖end − q‖ ≤ V T_r (every such trajectory meets them)."""
    rest = (n - slot) * tau
    end, accel, speed = spec["end_m"], spec["max_accel_mps2"], spec["max_speed_mps"]
    drift = math.dist(end, (q[0] + v[0] * rest, q[1] + v[1] * rest))
    assert drift <= accel * rest**2 / 2 * (1 + 1e-6) + 1e-6, (
        f"kinematics: uavs[{k}] slot {slot}: the end is out of reach from (q, v) "
        f"(drift {drift:.6g} m > A T²/2)"
    )
    assert math.dist(end, q) <= speed * rest * (1 + 1e-9) + 1e-6, (
        f"kinematics: uavs[{k}] slot {slot}: the end is farther than V_max allows"
    )
    end_v = spec.get("end_velocity_mps", [0.0, 0.0])
    if end_v is not None:
        assert math.dist(end_v, v) <= accel * rest * (1 + 1e-6) + 1e-6, (
            f"kinematics: uavs[{k}] slot {slot}: the end velocity (stopping) is out of reach"
        )


def check_fleet_session(
    request: dict[str, Any],
    users_per_slot: Sequence[Sequence[Sequence[Point]]],
    answers: Sequence[dict[str, Any]],
    *,
    rtol: float = 1e-6,
) -> float:
    """Assert that ``answers`` (the slot answers of slots 1, 2, ..., in order: ``uavs`` with
    ``breaking_point_m``, ``power_w``, ``rates_bps_hz`` and, with kinematics,
    ``velocity_mps`` and ``trajectory``; ``association`` by name; ``rates_bps_hz``;
    ``min_separation_m``) are valid decisions of the fleet session ``request`` for the users
    sent (``users_per_slot[s - 1][g]``: group g's positions); return the recomputed total.

    Checked, each named in the failure: ``association``, ``reachability`` (V_max·τ per slot,
    the end within V_max·τ per remaining slot, the end at slot N), ``kinematics`` (each
    slot's samples start at the previous decided state (q, v, a with J) and end at the
    answer's point and ``velocity_mps``; the joined trajectory by
    :func:`tests.utils.kinematics_check.check_trajectory`; the end reachable from every
    decided state), ``separation`` (every pair, every slot, at the samples and between them
    on the cubics through their positions and velocities; ``min_separation_m`` at least d
    and no more than the least found), ``airspace`` (each segment's samples clear by the margin plus
    the sag), ``rate``, ``power budget``, ``unserved power``, ``min rate``."""
    channel = request["channel"]
    assert channel.get("model", "free_space") == "free_space", "fleet_check: free space only"
    mu0, sigma2 = db(channel["ref_gain_db"]), db(channel["noise_power_dbw"])
    settings = fleet_settings(request)
    d = float(settings["min_separation_m"])
    specs = request["uavs"]
    names = [u["name"] for u in specs]
    n = int(request["horizon"]["slots"])
    tau = float(request["horizon"]["duration_s"]) / n
    m = 10
    while tau / m > 0.1 + 1e-15:
        m += 1
    dt = tau / m
    assert len(answers) == len(users_per_slot) <= n, "answers: one per slot sent"
    previous = [list(u["start_m"]) for u in specs]
    velocity = [list(u.get("start_velocity_mps", [0.0, 0.0])) for u in specs]
    accel: list[Point] = [[0.0, 0.0] for _ in specs]
    points: list[list[Point]] = [[p] for p in previous]
    velocities: list[list[Point]] = [[v] for v in velocity]
    segments: list[list[list[Point]]] = [[] for _ in specs]
    last_server: list[int] | None = None
    total = 0.0
    for s, (answer, users) in enumerate(zip(answers, users_per_slot, strict=True), start=1):
        assert answer["slot"] == s, f"slot: answer {answer['slot']} for slot {s}"
        got = answer["uavs"]
        assert [u["name"] for u in got] == names, "uavs: not the request's UAVs in order"
        # association
        assoc = answer["association"]
        assert len(assoc) == len(request["groups"]) and all(a in names for a in assoc), (
            f"association: slot {s} {assoc!r}"
        )
        server = [names.index(a) for a in assoc]
        fixed = settings["association"]
        if isinstance(fixed, dict):
            want = [fixed[g["name"]] for g in request["groups"]]
            assert assoc == want, f"association: slot {s} {assoc!r}, fixed {want!r}"
        elif last_server is not None and not settings["reassociate"]:
            assert server == last_server, f"association: slot {s} changed without reassociate"
        last_server = server
        segs = [_segment(previous[k], uav, m, tau) for k, uav in enumerate(got)]
        # separation along the sampled segments
        least = math.inf
        for i in range(len(specs)):
            for j in range(i + 1, len(specs)):
                gap = _sampled_pair_least_m(segs[i], segs[j], dt)
                assert gap >= d * (1 - SEPARATION_RTOL), (
                    f"separation: {names[i]}/{names[j]} slot {s} come {gap:.6g} m close, "
                    f"below d = {d:g} m"
                )
                least = min(least, gap)
        reported = answer["min_separation_m"]
        assert reported >= d * (1 - SEPARATION_RTOL) and reported <= least + 1e-6 * max(1, least), (
            f"min_separation_m: slot {s} reported {reported!r}, least sampled {least!r}, d {d}"
        )
        # reachability and kinematics, per UAV
        for k, (spec, uav) in enumerate(zip(specs, got, strict=True)):
            q = uav["breaking_point_m"]
            step = spec["max_speed_mps"] * tau
            assert math.dist(q, previous[k]) <= step * (1 + 1e-9), (
                f"reachability: uavs[{k}] slot {s} flies {math.dist(q, previous[k]):.6g} m"
            )
            if request.get("reachability", True):
                left = math.dist(q, spec["end_m"])
                assert left <= step * (n - s) * (1 + 1e-9) + 1e-9 or (s == n and left <= 1e-6), (
                    f"reachability: uavs[{k}] slot {s} leaves the end {left:.6g} m away"
                )
            if "max_accel_mps2" in spec:
                assert "velocity_mps" in uav and "trajectory" in uav, (
                    f"kinematics: uavs[{k}] slot {s} has no velocity_mps or trajectory"
                )
                traj = uav["trajectory"]
                assert math.isclose(traj["dt_s"], dt, rel_tol=1e-12), (
                    f"kinematics: uavs[{k}] slot {s} dt_s {traj['dt_s']} is not τ/{m}"
                )
                pos, vel, acc = traj["position_m"], traj["velocity_mps"], traj["acceleration_mps2"]
                assert len(pos) == len(vel) == len(acc) == m + 1, (
                    f"kinematics: uavs[{k}] slot {s} has {len(pos)} samples, not {m + 1}"
                )
                starts = [(pos[0], previous[k], "q"), (vel[0], velocity[k], "v")]
                if spec.get("max_jerk_mps3") is not None:
                    starts.append((acc[0], accel[k], "a"))
                ends = [(pos[-1], q, "q"), (vel[-1], uav["velocity_mps"], "v")]
                for got_x, want_x, what in starts:
                    assert math.dist(got_x, want_x) <= STATE_ATOL * max(1.0, math.hypot(*want_x)), (
                        f"kinematics: uavs[{k}] slot {s} starts at {what} {got_x}, "
                        f"not the previous decided {want_x}"
                    )
                for got_x, want_x, what in ends:
                    assert math.dist(got_x, want_x) <= STATE_ATOL * max(1.0, math.hypot(*want_x)), (
                        f"kinematics: uavs[{k}] slot {s} ends at {what} {got_x}, not {want_x}"
                    )
                velocity[k], accel[k] = list(uav["velocity_mps"]), list(acc[-1])
                velocities[k].append(velocity[k])
                segments[k].append(traj)
                _check_end_reachable(spec, k, s, n, tau, q, velocity[k])
            points[k].append(q)
        if s == n:
            for k, spec in enumerate(specs):
                assert math.dist(points[k][-1], spec["end_m"]) <= 1e-6 or not request.get(
                    "reachability", True
                ), f"reachability: uavs[{k}] not at its end after slot {n}"
        # airspace, every UAV's samples (the chord's ends without kinematics)
        if request.get("airspace"):
            margin = float(request["airspace"].get("margin_m", 0.0))
            for k, (spec, seg) in enumerate(zip(specs, segs, strict=True)):
                path = seg[0] if "max_accel_mps2" in spec else [seg[0][0], seg[0][-1]]
                sag = spec.get("max_accel_mps2", 0.0) * dt**2 / 8
                clear = min(segment_clearances_m(request["airspace"], path)) - sag
                assert clear >= margin - 1e-6, (
                    f"airspace: uavs[{k}] slot {s} clears {clear:.6g} m < margin {margin}"
                )
        # rates, budgets, unserved power, minimum rates
        present = [[list(p) for p in group] for group in users]
        power = [u["power_w"] for u in got]
        for k, spec in enumerate(specs):
            assert sum(power[k]) <= spec["max_power_w"] * (1 + 1e-9), (
                f"power budget: uavs[{k}] slot {s} uses {sum(power[k]):.9g} W"
            )
            for g in range(len(present)):
                if server[g] != k:
                    assert power[k][g] == 0.0, f"unserved power: uavs[{k}] slot {s} group {g}"
        heights = [float(spec["altitude_m"]) for spec in specs]
        pts = [u["breaking_point_m"] for u in got]
        rates = slot_rates(settings["bands"], pts, heights, present, server, power, mu0, sigma2)
        for g, group in enumerate(request["groups"]):
            assert _close(rates[g], answer["rates_bps_hz"][g], rtol), (
                f"rate: slot {s} group {group['name']} reported {answer['rates_bps_hz'][g]!r}, "
                f"the model gives {rates[g]!r}"
            )
            assert not present[g] or rates[g] >= group["min_rate_bps_hz"] - 1e-9, (
                f"min rate: slot {s} group {group['name']} at {rates[g]:.6g}"
            )
        total += sum(rates)
        previous = [list(u["breaking_point_m"]) for u in got]
    complete = len(answers) == n
    for k, spec in enumerate(specs):
        if "max_accel_mps2" not in spec or not segments[k]:
            continue
        try:
            check_trajectory(
                joined_segments_json(segments[k]),
                points[k],
                velocities[k],
                tau,
                spec["max_speed_mps"],
                spec["max_accel_mps2"],
                spec.get("max_jerk_mps3"),
                spec.get("start_velocity_mps", [0.0, 0.0]),
                spec.get("end_velocity_mps", [0.0, 0.0]) if complete else None,
            )
        except AssertionError as exc:
            raise AssertionError(f"kinematics: uavs[{k}]: {exc}") from exc
    return total


def joined_segments_json(segments: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Slot segments as sent (``trajectory`` objects, m + 1 samples each) joined into one
    trajectory; the sample at a breaking point carries the next slot's start acceleration."""
    position = [segments[0]["position_m"][0]]
    velocity = [segments[0]["velocity_mps"][0]]
    acceleration: list[Point] = []
    for seg in segments:
        position += seg["position_m"][1:]
        velocity += seg["velocity_mps"][1:]
        acceleration += seg["acceleration_mps2"][:-1]
    acceleration.append(segments[-1]["acceleration_mps2"][-1])
    return {
        "dt_s": segments[0]["dt_s"],
        "position_m": position,
        "velocity_mps": velocity,
        "acceleration_mps2": acceleration,
    }
