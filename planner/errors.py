"""Planner-owned exceptions.

Every failure the planner reports is one of these; a dependency's exception
(cvxpy, Clarabel, numpy) is re-raised as one of them ``from`` the original so
that callers never depend on the solver stack.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field


class PlannerError(Exception):
    """Base class of every planner error."""


class InvalidProblem(PlannerError):
    """The request is malformed; ``field`` is the dotted path of the culprit.

    Examples of ``field``: ``"uav.max_power_w"``, ``"groups[1].users[0].track_m"``.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True)
class SlotInfeasibility:
    """Why one slot cannot serve every group's minimum rate.

    ``slot`` is 1-based (slot n uses breaking point q[n]); ``groups`` are the
    names of the groups that cannot get their minimum rate even at the most
    favourable reachable position; ``required_power_w`` is the least total
    power that position would need.
    """

    slot: int
    groups: tuple[str, ...]
    required_power_w: float


@dataclass
class Infeasible(PlannerError):
    """No trajectory and power allocation meets every group's minimum rate.

    ``max_common_min_rate_bps_hz`` is the largest minimum rate which, imposed
    on every group in every slot, would be feasible (0 when even that is not).
    """

    slots: Sequence[SlotInfeasibility]
    max_common_min_rate_bps_hz: float
    detail: str = field(default="")
    #: Issue 12: set when the energy budget is the cause; the least propulsion energy (J)
    #: any plan needs to reach the end point within the horizon.
    least_energy_j: float | None = None

    def __post_init__(self) -> None:
        super().__init__(str(self))

    def __str__(self) -> str:
        if self.least_energy_j is not None:
            return (
                f"infeasible energy budget: {self.detail}; the least propulsion energy that "
                f"reaches the end point within the horizon is {self.least_energy_j:.6g} J"
            )
        parts = [
            f"slot {s.slot}: groups {', '.join(s.groups)} "
            f"(needs {s.required_power_w:.4g} W at best)"
            for s in self.slots
        ]
        where = "; ".join(parts) if parts else self.detail
        return (
            f"infeasible QoS: {where}; the largest common minimum rate that would be "
            f"feasible is {self.max_common_min_rate_bps_hz:.6g} bit/s/Hz"
        )


@dataclass
class AirspaceInfeasible(Infeasible):
    r"""The zones and the boundary leave no path from start to end within the horizon.

    ``shortest_path_m`` is the shortest allowed path (``inf``: the end is cut
    off); ``max_path_m`` is :math:`N S_{\max}`, the longest path the horizon allows.
    """

    shortest_path_m: float = math.inf
    max_path_m: float = 0.0

    def __str__(self) -> str:
        if not math.isfinite(self.shortest_path_m):
            return (
                "infeasible airspace: no allowed path joins uav.start_m and uav.end_m "
                "(the no-fly zones and the boundary cut the end off)"
            )
        if self.detail:
            return (
                f"infeasible airspace: the shortest allowed path from uav.start_m to uav.end_m "
                f"is {self.shortest_path_m:.6g} m (N*S_max = {self.max_path_m:.6g} m), but "
                f"{self.detail}"
            )
        return (
            f"infeasible airspace: the shortest allowed path from uav.start_m to uav.end_m is "
            f"{self.shortest_path_m:.6g} m, but N*S_max = {self.max_path_m:.6g} m can be flown"
        )


class SeparationInfeasible(Infeasible):
    """Issue 25: no reachable breaking points keep every pair of UAVs of a fleet
    ``min_separation_m`` apart (``detail`` names the slot and the pair)."""

    def __str__(self) -> str:
        return f"infeasible separation: {self.detail}"


@dataclass(init=False)
class KinematicsInfeasible(Infeasible):
    """Issue 21: the kinematic limits cannot hold (``field_name`` names what cannot).

    E.g. a start velocity above V_max, or an end that no trajectory of the
    parametrisation (:mod:`planner.kinematics.spline`) reaches in T under A (and J).
    """

    field_name: str = ""
    reason: str = ""

    def __init__(self, field_name: str, reason: str) -> None:
        self.field_name = field_name
        self.reason = reason
        Infeasible.__init__(self, slots=[], max_common_min_rate_bps_hz=0.0, detail=reason)

    def __str__(self) -> str:
        return f"infeasible kinematics: {self.field_name} {self.reason}"


class SolverFailed(PlannerError):
    """A convex solver did not return a usable solution."""
