"""The planning problem as plain data, and its construction from a request.

A request is the JSON object of the ``skycast plan`` contract (also the body
of ``POST /v1/plans``)::

    {"uav": {"start_m": [x, y], "end_m": [x, y], "altitude_m": H,
             "max_speed_mps": V, "max_power_w": P},
     "horizon": {"duration_s": T, "slots": N},
     "channel": {"ref_gain_db": mu0_db, "noise_power_dbw": sigma2_dbw},
     "groups": [{"name": "g1", "min_rate_bps_hz": c,
                 "users": [{"name": "u1", "position_m": [x, y]},
                           {"name": "u2", "track_m": [[x, y], null, ...N rows]}]}],
     "solver": {"method": "global" | "asm" | "paper", "max_iterations": 50}}

A ``null`` entry of ``track_m`` means that the user is absent in that slot
(users who join and leave); a group with nobody present in a slot gets no
power, no rate and no minimum rate there.  Every number anywhere in the
request must be finite: ``NaN``, ``Infinity`` and ``-Infinity`` (which
Python's ``json`` module reads and writes) are rejected naming their dotted
path, e.g. ``groups[1].users[0].track_m[3][0]``.

:func:`problem_from_request` checks everything and raises
:class:`~planner.errors.InvalidProblem` naming the first bad field.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.altitude import AltitudeRange, parse_altitude
from planner.altitude import check_reachable as check_climb_reachable
from planner.channel import FREE_SPACE, ChannelModel, parse_channel_model
from planner.energy import DEFAULT_PROPULSION, Propulsion, parse_propulsion
from planner.errors import AirspaceInfeasible, InvalidProblem, KinematicsInfeasible
from planner.kinematics import KINEMATIC_KEYS, Kinematics, parse_kinematics
from planner.kinematics.limits import Boundary, Limits
from planner.model import BoolArray, FloatArray, db_to_linear
from planner.strict import check_keys
from planner.uavs import parse_uavs, renamed, single_request

if TYPE_CHECKING:  # the airspace stack (shapely, scipy) loads with an airspace only (issue 22)
    from planner.airspace.zones import Airspace

METHODS = ("global", "asm", "paper")
DEFAULT_METHOD = "global"
DEFAULT_MAX_ITERATIONS = {"global": 50, "asm": 50, "paper": 30}
#: Relative slack allowed when comparing a distance with a limit.
DISTANCE_RTOL = 1e-9

# The keys each request object may hold (planner.strict: anything else is an error).
# A parser that reads a new field adds its name here, next to the code that reads it.
#: Top-level keys shared by plan requests and online sessions.
PLATFORM_KEYS = frozenset(
    {"uav", "horizon", "channel", "groups", "airspace"}  # airspace: issue 9
    | {"uavs", "fleet"}  # issue 25: a fleet (planner.uavs)
)
#: Top-level keys of a plan request (``skycast plan``, ``POST /v1/plans``).
REQUEST_KEYS = PLATFORM_KEYS | {"solver"}
UAV_KEYS = frozenset(
    {"start_m", "end_m", "altitude_m", "max_speed_mps", "max_power_w"}
    | {"propulsion", "energy_budget_j"}  # issue 12
    | {"max_climb_mps", "start_altitude_m", "end_altitude_m"}  # issue 12: altitude range
    | KINEMATIC_KEYS  # issue 21
)
HORIZON_KEYS = frozenset({"duration_s", "slots"})
CHANNEL_KEYS = frozenset(
    {"ref_gain_db", "noise_power_dbw"} | {"model", "environment", "los"}  # issue 12
)
GROUP_KEYS = frozenset({"name", "min_rate_bps_hz", "users"})
USER_KEYS = frozenset({"name", "position_m", "track_m"})
SOLVER_KEYS = frozenset({"method", "max_iterations"} | {"rate_model"})  # issue 21
#: Issue 21: what ``global`` and ``asm`` maximise (``solver.rate_model``).
RATE_MODELS = ("breaking_points", "path")


@dataclass(frozen=True)
class Platform:
    """What offline plans and online sessions share: UAV, horizon, channel and groups."""

    start_m: FloatArray
    end_m: FloatArray
    altitude_m: float
    max_speed_mps: float
    max_power_w: float
    duration_s: float
    slots: int
    ref_gain_db: float
    noise_power_dbw: float
    group_names: tuple[str, ...]
    min_rate_bps_hz: FloatArray
    #: The allowed airspace (:mod:`planner.airspace`); None: fly anywhere (as before it existed).
    airspace: Airspace | None = field(default=None, kw_only=True)
    # --- issue 12 (research extensions): propulsion energy; defaults keep the paper's model.
    propulsion: Propulsion = field(default=DEFAULT_PROPULSION, kw_only=True)
    energy_budget_j: float | None = field(default=None, kw_only=True)
    channel_model: ChannelModel = field(default=FREE_SPACE, kw_only=True)
    altitude_range: AltitudeRange | None = field(default=None, kw_only=True)
    #: A fixed altitude profile for slots 1..N (N values) that replaces ``altitude_m``
    #: (set by planner.research.altitude_plan while it searches; never parsed from a request).
    slot_altitudes_m: FloatArray | None = field(default=None, kw_only=True)
    # --- end issue 12
    #: Issue 21: acceleration (and jerk) limits, start and end velocity; None: the paper's
    #: velocity-limited point mass (every result as before).
    kinematics: Kinematics | None = field(default=None, kw_only=True)

    def kinematic_limits(self) -> Limits:
        """Issue 21: V, A, J and tau for :mod:`planner.kinematics.fit` (kinematics only)."""
        assert self.kinematics is not None
        return Limits(
            self.max_speed_mps,
            self.kinematics.max_accel_mps2,
            self.kinematics.max_jerk_mps3,
            self.slot_duration_s,
        )

    def kinematic_boundary(self) -> Boundary:
        """Issue 21: the start and end state of the whole horizon (kinematics only)."""
        assert self.kinematics is not None
        return Boundary(
            start_m=self.start_m,
            start_velocity_mps=self.kinematics.start_velocity_mps,
            start_accel_mps2=np.zeros(2),
            end_m=self.end_m,
            end_velocity_mps=self.kinematics.end_velocity_mps,
            end_at_rest_accel=True,
        )

    @property
    def n_groups(self) -> int:
        return len(self.group_names)

    @property
    def slot_duration_s(self) -> float:
        return self.duration_s / self.slots

    @property
    def max_step_m(self) -> float:
        r""":math:`S_{\max} = V_{\max} T / N` (eq. ``speed``)."""
        return self.max_speed_mps * self.duration_s / self.slots

    @property
    def gamma0(self) -> float:
        r""":math:`\mu_0 / \sigma^2`, the reference gain over the noise power (1/W)."""
        return db_to_linear(self.ref_gain_db) / db_to_linear(self.noise_power_dbw)

    def fields(self) -> dict[str, Any]:
        """The platform's fields, to build a :class:`Problem` or an online configuration."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(Platform)}


@dataclass(frozen=True)
class Problem(Platform):
    """One planning instance (Section II), all in SI units.

    ``users_m`` has shape ``(N, G, U, 2)``: slot ``n`` (1-based) is row ``n-1``;
    groups with fewer users are padded with a copy of one of their users;
    ``present[n-1, g]`` is False when group g has no user in slot n.
    """

    users_m: FloatArray
    present: BoolArray
    method: str = DEFAULT_METHOD
    max_iterations: int = 50
    #: Issue 21: ``breaking_points`` (the paper's rates at q[n]) or ``path`` (each slot's
    #: rates time-averaged along the flown path; :mod:`planner.path_model`).
    rate_model: str = field(default="breaking_points", kw_only=True)
    user_names: tuple[tuple[str, ...], ...] = field(default=())

    @property
    def users_fixed(self) -> bool:
        """True when every slot sees the same user positions (no tracks, no churn)."""
        return bool(
            np.all(self.users_m == self.users_m[:1]) and np.all(self.present == self.present[:1])
        )


def pack_users(
    per_slot: Sequence[Sequence[FloatArray]],
) -> tuple[FloatArray, BoolArray]:
    """Pad ragged users ``per_slot[n][g] -> (U_ng, 2)`` into ``(N, G, U, 2)`` and a mask."""
    n_slots = len(per_slot)
    n_groups = len(per_slot[0]) if n_slots else 0
    width = max([1] + [len(users) for slot in per_slot for users in slot])
    packed = np.zeros((n_slots, n_groups, width, 2))
    present = np.zeros((n_slots, n_groups), dtype=bool)
    for n, slot in enumerate(per_slot):
        for g, users in enumerate(slot):
            arr = np.asarray(users, dtype=np.float64).reshape(-1, 2)
            if len(arr) == 0:
                continue
            present[n, g] = True
            packed[n, g, : len(arr)] = arr
            packed[n, g, len(arr) :] = arr[0]
    return packed, present


# --------------------------------------------------------------------------- parsing


def non_finite(value: Any, path: str = "") -> tuple[str, float] | None:
    """The dotted path and value of the first non-finite number in a JSON document.

    ``{"uav": {"altitude_m": nan}}`` -> ``("uav.altitude_m", nan)``; list items
    are ``[i]`` (``groups[1].users[0].track_m[3][0]``); the document itself
    is ``"request"``.  ``None`` when every number is finite.
    """
    if isinstance(value, float):
        return None if math.isfinite(value) else (path or "request", value)
    items: Any = ()
    if isinstance(value, Mapping):
        items = ((f"{path}.{key}" if path else str(key), item) for key, item in value.items())
    elif isinstance(value, list | tuple):
        items = ((f"{path}[{i}]", item) for i, item in enumerate(value))
    for subpath, item in items:
        found = non_finite(item, subpath)
        if found is not None:
            return found
    return None


def check_finite(request: Any) -> None:
    """Raise :class:`InvalidProblem` naming the first ``NaN``/``Infinity`` in ``request``."""
    found = non_finite(request)
    if found is not None:
        path, number = found
        constant = "NaN" if math.isnan(number) else ("Infinity" if number > 0 else "-Infinity")
        raise InvalidProblem(path, f"must be finite, got {constant}")


def _get(obj: Any, key: str, path: str) -> Any:
    if not isinstance(obj, Mapping):
        raise InvalidProblem(path, "must be an object")
    if key not in obj:
        raise InvalidProblem(f"{path}.{key}" if path else key, "is required")
    return obj[key]


def _number(value: Any, path: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidProblem(path, f"must be a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidProblem(path, "must be finite")
    if positive and number <= 0.0:
        raise InvalidProblem(path, f"must be positive, got {number:g}")
    if nonnegative and number < 0.0:
        raise InvalidProblem(path, f"must not be negative, got {number:g}")
    return number


def _point(value: Any, path: str) -> FloatArray:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise InvalidProblem(path, "must be a point [east_m, north_m]")
    return np.array([_number(v, f"{path}[{i}]") for i, v in enumerate(value)])


def _name(value: Any, path: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise InvalidProblem(path, "must be a non-empty string")
    return value


def _track(value: Any, path: str, slots: int) -> FloatArray:
    """A ``(N, 2)`` track; rows of NaN where the entry is ``null`` (the user is absent)."""
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise InvalidProblem(path, "must be a list of points")
    if len(value) != slots:
        raise InvalidProblem(
            path, f"must have one point per slot (null: absent): {slots} entries, got {len(value)}"
        )
    absent = np.full(2, np.nan)
    track = np.stack(
        [absent if p is None else _point(p, f"{path}[{i}]") for i, p in enumerate(value)]
    )
    if np.isnan(track[:, 0]).all():
        raise InvalidProblem(path, "is null in every slot: the user is never present")
    return track


def _users(
    group: Any, path: str, slots: int, *, allow_empty: bool = False
) -> tuple[list[FloatArray], list[str]]:
    users = _get(group, "users", path)
    if not isinstance(users, Sequence) or isinstance(users, str):
        raise InvalidProblem(f"{path}.users", "must be a list")
    if not users and not allow_empty:
        raise InvalidProblem(f"{path}.users", "must contain at least one user")
    tracks: list[FloatArray] = []
    names: list[str] = []
    for u, user in enumerate(users):
        upath = f"{path}.users[{u}]"
        if not isinstance(user, Mapping):
            raise InvalidProblem(upath, "must be an object")
        check_keys(user, USER_KEYS, upath)
        name = _name(user["name"], f"{upath}.name") if "name" in user else f"u{u + 1}"
        if name in names:
            raise InvalidProblem(f"{upath}.name", f"duplicate user name {name!r} in the group")
        has_pos, has_track = "position_m" in user, "track_m" in user
        if has_pos == has_track:
            raise InvalidProblem(upath, "needs exactly one of position_m or track_m")
        if has_pos:
            tracks.append(
                np.repeat(_point(user["position_m"], f"{upath}.position_m")[None], slots, 0)
            )
        else:
            tracks.append(_track(user["track_m"], f"{upath}.track_m", slots))
        names.append(name)
    return tracks, names


def _fleet_of_one(request: Any, top_keys: frozenset[str]) -> dict[str, Any] | None:
    """Issue 25: a request with ``uavs`` of one entry as today's request (``uav`` = the
    entry minus ``name``); None without ``uavs``.  More than one UAV is an error here:
    a fleet is planned by :mod:`planner.fleet` (:func:`planner.fleet.fleet_from_request`)."""
    check_finite(request)
    if not isinstance(request, Mapping):
        raise InvalidProblem("request", "must be a JSON object")
    check_keys(request, top_keys, "")
    fleet = parse_uavs(request)
    if fleet is None:
        return None
    if len(fleet.names) > 1:
        raise InvalidProblem(
            "uavs",
            f"has {len(fleet.names)} UAVs: a fleet is planned by planner.fleet "
            "(planner.plan_request), not as one single-UAV problem",
        )
    return single_request(request, 0)


def parse_platform(
    request: Any, *, users_required: bool = True, top_keys: frozenset[str] = REQUEST_KEYS
) -> tuple[Platform, list[Any]]:
    """Validate ``uav``, ``horizon``, ``channel`` and the groups' names and rates.

    Returns the platform and the raw group objects (for the caller to read users from).
    With ``users_required=False`` (online sessions) a group's ``users`` may be absent.
    ``top_keys`` are the top-level keys the caller accepts (every other one is an error).
    """
    single = _fleet_of_one(request, top_keys)
    if single is not None:  # issue 25: today's request with uav = the one entry
        with renamed(0):
            return parse_platform(single, users_required=users_required, top_keys=top_keys)
    uav = _get(request, "uav", "")
    check_keys(uav, UAV_KEYS, "uav")
    start = _point(_get(uav, "start_m", "uav"), "uav.start_m")
    end = _point(_get(uav, "end_m", "uav"), "uav.end_m")
    _get(uav, "altitude_m", "uav")
    altitude, altitude_range = parse_altitude(uav)  # issue 12: a number or {"min", "max"}
    speed = _number(_get(uav, "max_speed_mps", "uav"), "uav.max_speed_mps", positive=True)
    power = _number(_get(uav, "max_power_w", "uav"), "uav.max_power_w", positive=True)
    # issue 12: optional propulsion parameters and energy budget
    propulsion = parse_propulsion(uav["propulsion"]) if "propulsion" in uav else DEFAULT_PROPULSION
    budget = (
        _number(uav["energy_budget_j"], "uav.energy_budget_j", positive=True)
        if "energy_budget_j" in uav
        else None
    )

    horizon = _get(request, "horizon", "")
    check_keys(horizon, HORIZON_KEYS, "horizon")
    duration = _number(_get(horizon, "duration_s", "horizon"), "horizon.duration_s", positive=True)
    slots_raw = _get(horizon, "slots", "horizon")
    if isinstance(slots_raw, bool) or not isinstance(slots_raw, int) or slots_raw < 1:
        raise InvalidProblem("horizon.slots", "must be a positive integer")
    slots = int(slots_raw)

    channel = _get(request, "channel", "")
    check_keys(channel, CHANNEL_KEYS, "channel")
    ref_gain = _number(_get(channel, "ref_gain_db", "channel"), "channel.ref_gain_db")
    noise = _number(_get(channel, "noise_power_dbw", "channel"), "channel.noise_power_dbw")
    channel_model = parse_channel_model(channel)  # issue 12

    groups = _get(request, "groups", "")
    if not isinstance(groups, Sequence) or isinstance(groups, str) or not groups:
        raise InvalidProblem("groups", "must be a non-empty list")
    names: list[str] = []
    rates: list[float] = []
    for g, group in enumerate(groups):
        gpath = f"groups[{g}]"
        if not isinstance(group, Mapping):
            raise InvalidProblem(gpath, "must be an object")
        check_keys(group, GROUP_KEYS, gpath)
        name = _name(_get(group, "name", gpath), f"{gpath}.name")
        if name in names:
            raise InvalidProblem(f"{gpath}.name", f"duplicate group name {name!r}")
        names.append(name)
        rates.append(
            _number(
                _get(group, "min_rate_bps_hz", gpath), f"{gpath}.min_rate_bps_hz", nonnegative=True
            )
        )
        if not users_required and "users" not in group:
            continue
        _users(group, gpath, slots, allow_empty=not users_required)

    gap = float(np.linalg.norm(end - start))
    if gap > speed * duration * (1.0 + DISTANCE_RTOL):
        raise InvalidProblem(
            "uav.end_m",
            f"is {gap:.6g} m from uav.start_m but at most {speed * duration:.6g} m "
            f"can be flown in {duration:g} s at {speed:g} m/s",
        )
    kinematics = parse_kinematics(uav, speed)  # issue 21
    airspace = None
    if request.get("airspace") is not None:  # shapely and scipy load only for one (issue 22)
        from planner.airspace.zones import check_endpoint, parse_airspace

        airspace = parse_airspace(request.get("airspace"))
    if airspace is not None:
        check_endpoint(airspace, start, "uav.start_m")
        check_endpoint(airspace, end, "uav.end_m")
    platform = Platform(
        start_m=start,
        end_m=end,
        altitude_m=altitude,
        max_speed_mps=speed,
        max_power_w=power,
        duration_s=duration,
        slots=slots,
        ref_gain_db=ref_gain,
        noise_power_dbw=noise,
        group_names=tuple(names),
        min_rate_bps_hz=np.array(rates),
        airspace=airspace,
        propulsion=propulsion,
        energy_budget_j=budget,
        channel_model=channel_model,
        altitude_range=altitude_range,
        kinematics=kinematics,
    )
    if kinematics is not None:
        check_kinematics_reachable(platform)
    if altitude_range is not None:
        check_climb_reachable(altitude_range, slots, duration / slots)
    if airspace is not None:
        check_reachable(platform)
    return platform, list(groups)


def check_kinematics_reachable(platform: Platform) -> None:
    """Issue 21: raise :class:`KinematicsInfeasible` when no trajectory of the parametrisation
    (:mod:`planner.kinematics.spline`) joins the start state to the end state in T."""
    from planner.kinematics.fit import fit  # scipy.sparse and clarabel: kinematics only

    kin = platform.kinematics
    assert kin is not None
    if kin.max_jerk_mps3 is not None and kin.end_velocity_mps is not None and platform.slots < 3:
        raise KinematicsInfeasible(
            "horizon.slots",
            "must be at least 3 with uav.max_jerk_mps3 and a fixed end velocity (each slot is "
            "one cubic piece; the end position, velocity and zero acceleration need three)",
        )
    t = np.linspace(0.0, 1.0, platform.slots + 1)[:, None]
    line = platform.start_m + t * (platform.end_m - platform.start_m)
    # Feasibility only: with zero weights the objective is the smoothing term alone, whose
    # optimum (the least-acceleration trajectory) usually keeps every cone, which the fit's
    # direct solve proves without a conic solve (bench_planner.py --only kinematics).
    if (
        fit(
            line,
            np.zeros(platform.slots + 1),
            platform.kinematic_limits(),
            platform.kinematic_boundary(),
        )
        is None
    ):
        end_v = "free" if kin.end_velocity_mps is None else f"{kin.end_velocity_mps.tolist()} m/s"
        raise KinematicsInfeasible(
            "uav.end_m",
            f"cannot be reached in {platform.duration_s:g} s from uav.start_m with the start "
            f"velocity {kin.start_velocity_mps.tolist()} m/s, end velocity {end_v}, "
            f"max_speed_mps {platform.max_speed_mps:g}, max_accel_mps2 {kin.max_accel_mps2:g}"
            + ("" if kin.max_jerk_mps3 is None else f", max_jerk_mps3 {kin.max_jerk_mps3:g}")
            + " (one cubic piece per slot, limits certified at every instant)",
        )


def check_reachable(platform: Platform) -> None:
    r"""Raise :class:`AirspaceInfeasible` when no allowed path joins start and end in time.

    The shortest allowed path (visibility graph around the zones grown by the
    margin) must be at most :math:`N S_{\max}` long.
    """
    if platform.airspace is None:
        return
    length = shortest_length_m(platform.airspace, platform.start_m, platform.end_m)
    limit = platform.slots * platform.max_step_m
    if length > limit * (1.0 + DISTANCE_RTOL):
        raise AirspaceInfeasible(
            slots=[],
            max_common_min_rate_bps_hz=0.0,
            shortest_path_m=length,
            max_path_m=limit,
        )


def shortest_length_m(airspace: Airspace, start_m: FloatArray, end_m: FloatArray) -> float:
    """The length of the shortest allowed path from ``start_m`` to ``end_m`` (``inf``: cut
    off), over the visibility graph without step rings (:func:`planner.airspace.zones.geometry`).

    Remembered per airspace and end points (their exact floats): requests that share
    them (one operating area, one depot) do not search the graph again.
    """
    start = np.ascontiguousarray(start_m, dtype=np.float64).tobytes()
    end = np.ascontiguousarray(end_m, dtype=np.float64).tobytes()
    return _shortest_length_m(airspace, start, end)


@functools.lru_cache(maxsize=256)
def _shortest_length_m(airspace: Airspace, start: bytes, end: bytes) -> float:
    from planner.airspace.zones import geometry

    length, _ = geometry(airspace).shortest_path(np.frombuffer(start), np.frombuffer(end))
    return length


def problem_from_request(request: Any) -> Problem:
    """Validate a request (see module docstring) and build the :class:`Problem`.

    Raises
    ------
    InvalidProblem
        naming the first offending field, e.g. ``groups[0].users[1].track_m``.
    """
    single = _fleet_of_one(request, REQUEST_KEYS)
    if single is not None:  # issue 25: a fleet of one is today's request, by construction
        with renamed(0):
            return problem_from_request(single)
    platform, groups = parse_platform(request)
    tracks_by_group: list[list[FloatArray]] = []
    user_names: list[tuple[str, ...]] = []
    for g, group in enumerate(groups):
        tracks, unames = _users(group, f"groups[{g}]", platform.slots)
        tracks_by_group.append(tracks)
        user_names.append(tuple(unames))
    method, max_iterations = _solver_options(request.get("solver", {}))
    rate_model = _rate_model(request.get("solver", {}), method)
    if method == "paper" and platform.airspace is not None:
        raise InvalidProblem(
            "solver.method",
            "paper does not support airspace (its geometric programme cannot express "
            "no-fly zones or a boundary); use global or asm",
        )
    # Users absent in a slot (NaN rows, from ``null``) are left out of it.
    per_slot = [
        [
            np.array([t[n] for t in tracks if not np.isnan(t[n, 0])]).reshape(-1, 2)
            for tracks in tracks_by_group
        ]
        for n in range(platform.slots)
    ]
    users_m, present = pack_users(per_slot)
    if platform.energy_budget_j is not None and method == "paper":
        raise InvalidProblem(
            "uav.energy_budget_j",
            "is not supported by the paper method (use global or asm)",
        )
    if platform.kinematics is not None:  # issue 21
        _check_kinematic_options(platform, method)
    if platform.airspace is not None and platform.altitude_range is not None:  # issue 12 + 9
        raise InvalidProblem(
            "uav.altitude_m", "a range is not supported together with an airspace (yet)"
        )
    if platform.altitude_range is not None:
        if method == "paper":
            raise InvalidProblem(
                "uav.altitude_m", "the paper method supports only a fixed altitude (a number)"
            )
        if platform.energy_budget_j is not None:
            raise InvalidProblem(
                "uav.energy_budget_j", "is not supported together with an altitude range (yet)"
            )
    if not platform.channel_model.free_space and method == "paper":
        raise InvalidProblem(
            "channel.model",
            "the paper method supports only the paper's free_space model (use global or asm)",
        )
    return Problem(
        **platform.fields(),
        users_m=users_m,
        present=present,
        method=method,
        max_iterations=max_iterations,
        user_names=tuple(user_names),
        rate_model=rate_model,
    )


def _rate_model(solver: Mapping[str, Any], method: str) -> str:
    """Issue 21: ``solver.rate_model`` (checked after ``_solver_options``)."""
    model = solver.get("rate_model", RATE_MODELS[0])
    if model not in RATE_MODELS:
        raise InvalidProblem(
            "solver.rate_model", f"must be one of {', '.join(RATE_MODELS)}, got {model!r}"
        )
    if model == "path" and method == "paper":
        raise InvalidProblem(
            "solver.rate_model",
            "path is not supported by the paper method (its programmes rate the breaking "
            "points only); use global or asm",
        )
    return str(model)


def _check_kinematic_options(platform: Platform, method: str) -> None:
    """Issue 21: the combinations kinematics do not support (2 / 422 with the reason)."""
    if method == "paper":
        raise InvalidProblem(
            "solver.method",
            "paper does not support kinematics (its geometric programme has no velocity or "
            "acceleration); use global or asm",
        )
    if platform.energy_budget_j is not None:
        raise InvalidProblem(
            "uav.energy_budget_j", "is not supported together with uav.max_accel_mps2 (yet)"
        )
    if platform.altitude_range is not None:
        raise InvalidProblem(
            "uav.altitude_m", "a range is not supported together with uav.max_accel_mps2 (yet)"
        )


def _solver_options(solver: Any) -> tuple[str, int]:
    if not isinstance(solver, Mapping):
        raise InvalidProblem("solver", "must be an object")
    check_keys(solver, SOLVER_KEYS, "solver")
    method = solver.get("method", DEFAULT_METHOD)
    if method not in METHODS:
        raise InvalidProblem(
            "solver.method", f"must be one of {', '.join(METHODS)}, got {method!r}"
        )
    max_iterations = solver.get("max_iterations", DEFAULT_MAX_ITERATIONS[method])
    if (
        isinstance(max_iterations, bool)
        or not isinstance(max_iterations, int)
        or max_iterations < 1
    ):
        raise InvalidProblem("solver.max_iterations", "must be a positive integer")
    return str(method), int(max_iterations)
