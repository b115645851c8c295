"""What a kinematic plan adds to a result (issue 21): velocities, samples, path rates."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from planner.kinematics.spline import Samples
from planner.model import FloatArray


@dataclass(frozen=True)
class KinematicResult:
    """``velocities_mps`` (N+1, 2), the sampled ``trajectory`` and the path-averaged rates."""

    velocities_mps: FloatArray
    trajectory: Samples
    path_rates_bps_hz: FloatArray  # (N, G)

    def to_dict(self) -> dict[str, Any]:
        return {
            "velocities_mps": self.velocities_mps.tolist(),
            "trajectory": self.trajectory.to_dict(),
            "path_rates_bps_hz": self.path_rates_bps_hz.tolist(),
            "path_total_rate_bps_hz": float(self.path_rates_bps_hz.sum()),
        }
