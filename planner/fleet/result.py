"""Issue 25: a fleet plan's outcome, :class:`FleetResult`, and its JSON (CONTRACTS.md).

A fleet of one never builds one: it is today's :class:`planner.plan.PlanResult`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from planner.kinematics.spline import Samples
from planner.model import FloatArray, IntArray
from planner.plan import relative_gap


@dataclass(frozen=True)
class FleetUav:
    """One UAV of a fleet plan: its path, powers and rates over all G groups (0 elsewhere)."""

    name: str
    breaking_points_m: FloatArray  # (N+1, 2)
    power_w: FloatArray  # (N, G), 0 for groups it does not serve
    rates_bps_hz: FloatArray  # (N, G), its own groups' rates, 0 elsewhere
    altitude_m: float
    propulsion_energy_j: float
    propulsion_power_w: FloatArray  # (N,)
    #: Kinematics only: velocities at the breaking points and the sampled trajectory.
    velocities_mps: FloatArray | None = None
    trajectory: Samples | None = None

    @property
    def total_rate_bps_hz(self) -> float:
        return float(self.rates_bps_hz.sum())

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "breaking_points_m": self.breaking_points_m.tolist(),
            "power_w": self.power_w.tolist(),
            "rates_bps_hz": self.rates_bps_hz.tolist(),
            "total_rate_bps_hz": self.total_rate_bps_hz,
            "altitude_m": self.altitude_m,
            "propulsion_energy_j": self.propulsion_energy_j,
            "propulsion_power_w": self.propulsion_power_w.tolist(),
        }
        if self.velocities_mps is not None:
            out["velocities_mps"] = self.velocities_mps.tolist()
        if self.trajectory is not None:
            out["trajectory"] = self.trajectory.to_dict()
        return out


@dataclass(frozen=True)
class FleetResult:
    """The outcome of :func:`planner.fleet.plan.plan_fleet` (K >= 2)."""

    method: str
    status: str  # "converged" | "iteration_limit"
    group_names: tuple[str, ...]
    slot_duration_s: float
    uavs: tuple[FleetUav, ...]
    association: IntArray  # (N, G) UAV index
    rates_bps_hz: FloatArray  # (N, G) each group's rate from its server
    min_separation_m: float  # the least distance of any two UAVs over the horizon
    upper_bound_bps_hz: float | None
    fleet: dict[str, Any]  # the options as requested (FleetProblem.options_dict)
    iterations: list[float]
    solve_time_s: float
    notes: list[str] = field(default_factory=list)

    @property
    def total_rate_bps_hz(self) -> float:
        return float(self.rates_bps_hz.sum())

    @property
    def optimality_gap(self) -> float | None:
        """``(bound - total) / bound`` as :attr:`planner.plan.PlanResult.optimality_gap`."""
        return relative_gap(self.upper_bound_bps_hz, self.total_rate_bps_hz)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary: the fleet result shape of CONTRACTS.md."""
        names = [u.name for u in self.uavs]
        return {
            "status": self.status,
            "method": self.method,
            "groups": list(self.group_names),
            "slot_duration_s": self.slot_duration_s,
            "uavs": [u.to_dict() for u in self.uavs],
            "association": [[names[k] for k in row] for row in self.association.tolist()],
            "rates_bps_hz": self.rates_bps_hz.tolist(),
            "total_rate_bps_hz": self.total_rate_bps_hz,
            "min_separation_m": self.min_separation_m,
            "upper_bound_bps_hz": self.upper_bound_bps_hz,
            "optimality_gap": self.optimality_gap,
            "fleet": dict(self.fleet),
            "iterations": [
                {"iteration": k, "total_rate_bps_hz": v} for k, v in enumerate(self.iterations)
            ],
            "solve_time_s": self.solve_time_s,
            "notes": list(self.notes),
        }


__all__ = ["FleetResult", "FleetUav"]
