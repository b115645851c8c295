r"""A slot the UAV serves nobody in: hold position, transmit nothing (issue 23).

When a session's clock must move on but a slot cannot be decided (its solve timed out,
or no reachable point serves even a relaxed problem), the safe decision is to stay
where the UAV is, with zero power, moving towards the end point only as far as
the reachability constraint (eq. ``qmobile``) needs,

.. math::

    \lVert q[n] - q[N] \rVert \le S_{\max} (N - n),

so that every later slot still has a feasible answer.  Like :func:`~planner.online.decide`
it is a pure function of the configuration, the slot and the previous breaking point;
it needs no solver.  With kinematics (the velocity is not free) or an airspace (the way
to the end is not straight) the hold is not planned here: :class:`InvalidProblem`.
"""

from __future__ import annotations

import numpy as np

from planner.energy import slot_energy_j
from planner.errors import InvalidProblem
from planner.model import FloatArray
from planner.online.config import OnlineConfig
from planner.online.decision import SlotDecision


def hold(config: OnlineConfig, slot: int, previous_m: FloatArray) -> SlotDecision:
    """Stay at ``q[slot-1]`` with zero power (the least move that keeps the end reachable).

    At slot ``N`` the UAV flies to the end point as :func:`~planner.online.decide` does
    (at most :math:`S_{\\max}`, ``end_miss_m`` the distance left).
    """
    n, total = slot, config.slots
    if not 1 <= n <= total:
        raise InvalidProblem("slot", f"must be between 1 and {total}, got {n}")
    if config.kinematics is not None:
        raise InvalidProblem("uav.max_accel_mps2", "a hold is not planned with kinematics")
    if config.airspace is not None:
        raise InvalidProblem("airspace", "a hold is not planned with an airspace")
    previous_m = np.asarray(previous_m, dtype=np.float64)
    step = config.max_step_m
    gap = float(np.linalg.norm(config.end_m - previous_m))
    if n == total:
        need = gap
    elif config.reachability:
        need = max(0.0, gap - step * (total - n))
    else:
        need = 0.0
    move = min(need, step)
    if gap > 0.0 and move >= gap * (1 - 1e-12):
        point = config.end_m.copy()
    elif move > 0.0:
        # A hair more than needed, so that rounding never leaves the next slot's disks apart.
        move = min(step, move * (1 + 1e-12))
        point = previous_m + (config.end_m - previous_m) * (move / gap)
    else:
        point = previous_m.copy()
    miss = float(np.linalg.norm(config.end_m - point)) if n == total else 0.0
    groups = len(config.group_names)
    energy = slot_energy_j(config.propulsion, previous_m, point, config.slot_duration_s)
    return SlotDecision(
        slot=n,
        breaking_point_m=point,
        power_w=np.zeros(groups),
        rates_bps_hz=np.zeros(groups),
        end_miss_m=miss,
        propulsion_power_w=energy / config.slot_duration_s,
        propulsion_energy_j=energy,
    )
