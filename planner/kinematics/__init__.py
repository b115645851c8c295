"""Issue 21: the vehicle's kinematics (acceleration and jerk limits, start and end velocities).

:mod:`~planner.kinematics.limits` parses ``uav.max_accel_mps2``, ``uav.max_jerk_mps3``,
``uav.start_velocity_mps`` and ``uav.end_velocity_mps`` into :class:`Kinematics`;
:mod:`~planner.kinematics.spline` is the one trajectory representation (a cubic
Hermite piece per slot, sampled at ``d = tau / m``); :mod:`~planner.kinematics.fit`
finds the kinematically feasible trajectory nearest to given breaking points (a
second-order cone programme whose cones certify the limits at every instant);
:mod:`~planner.kinematics.path` integrates rates and propulsion along the samples.
"""

from planner.kinematics.limits import KINEMATIC_KEYS, Kinematics, parse_kinematics
from planner.kinematics.spline import Spline, samples_per_slot

__all__ = ["KINEMATIC_KEYS", "Kinematics", "Spline", "parse_kinematics", "samples_per_slot"]
