"""What an online session fixes at creation: :class:`OnlineConfig` (no users).

The bottom of the online family: the receding horizon
(:mod:`planner.online.receding`) and the decision (:mod:`planner.online.decision`)
both take a config, so it lives below them both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from planner.errors import InvalidProblem
from planner.problem import PLATFORM_KEYS, Platform, Problem, parse_platform

POLICIES = ("greedy", "receding")
#: Top-level keys of an online session request (planner.strict: anything else is an error).
SESSION_KEYS = PLATFORM_KEYS | {"policy", "reachability"}


@dataclass(frozen=True)
class OnlineConfig(Platform):
    """Everything an online session fixes at creation (no users)."""

    policy: str = "greedy"
    reachability: bool = True

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise InvalidProblem(
                "policy", f"must be one of {', '.join(POLICIES)}, got {self.policy!r}"
            )
        if not self.reachability and self.policy != "greedy":
            raise InvalidProblem("reachability", "can only be dropped with the greedy policy")

    @classmethod
    def from_request(cls, request: Any) -> OnlineConfig:
        """Build from a session request: ``uav``, ``horizon``, ``channel``, ``groups``
        (``name``, ``min_rate_bps_hz``, optional ``users``), optional ``policy``
        (``"greedy"`` default, ``"receding"``) and ``reachability`` (default true).
        """
        platform, _ = parse_platform(request, users_required=False, top_keys=SESSION_KEYS)
        if platform.energy_budget_j is not None:
            raise InvalidProblem(
                "uav.energy_budget_j", "is not supported by online sessions (offline plans only)"
            )
        if platform.altitude_range is not None:
            raise InvalidProblem(
                "uav.altitude_m", "online sessions fly at a fixed altitude (a number)"
            )
        policy = request.get("policy", "greedy")
        reachability = request.get("reachability", True)
        if not isinstance(reachability, bool):
            raise InvalidProblem("reachability", "must be true or false")
        if platform.kinematics is not None and not reachability:  # issue 21
            raise InvalidProblem(
                "reachability",
                "cannot be dropped with uav.max_accel_mps2 (every decision keeps the end, "
                "stopping included, reachable)",
            )
        return cls(**platform.fields(), policy=policy, reachability=reachability)

    @classmethod
    def from_problem(
        cls, problem: Problem, policy: str = "greedy", reachability: bool = True
    ) -> OnlineConfig:
        return cls(**problem.fields(), policy=policy, reachability=reachability)
