"""skycast planner: trajectory and NOMA power for a multicasting UAV.

The model and methods of S. Salarhosseini, M. R. Javan, A. Nazari,
"Multicasting in NOMA-Based UAV Networks: Path Design and Throughput
Maximization" (arXiv 2202.06127), plus exact and global methods beyond it.

Public API (plain data in, plain data out)::

    from planner import problem_from_request, plan, plan_request
    problem = problem_from_request(request_dict)   # InvalidProblem names the field
    result = plan(problem)                         # PlanResult; Infeasible / SolverFailed
    result.to_dict()                               # the result JSON

    from planner import OnlineConfig, OnlinePlanner, decide
    decision = decide(config, slot, previous_point_m, users_per_group)

    from planner import simulate                   # online vs offline on simulated users

    from planner import warm_up                    # compile the kernels before serving

Methods (``request["solver"]["method"]``): ``"paper"`` (Algorithm 1 as
published), ``"asm"`` (exact power + SOCP trajectory step), ``"global"``
(default: lattice dynamic programme, then ``asm`` refinement, with a
certified upper bound).  Units: metres (local east-north), seconds, watts,
dB / dBW for the channel, bit/s/Hz for rates.
"""

from typing import TYPE_CHECKING, Any

# The errors, the request and the single-UAV plan are what every caller uses (and
# ``planner.plan`` is both a submodule and the function: it must be bound here, before
# anything imports the submodule).  The rest loads on first use (issue 22: a one-shot
# ``skycast plan`` of a single UAV imports neither the fleet, nor the simulation, nor
# the warm-up), through :func:`__getattr__` below.
from planner.errors import (
    AirspaceInfeasible,
    Infeasible,
    InvalidProblem,
    PlannerError,
    SlotInfeasibility,
    SolverFailed,
)
from planner.plan import PlanResult, plan
from planner.problem import METHODS, Problem, check_finite, pack_users, problem_from_request

if TYPE_CHECKING:
    from planner.evaluation import Evaluation, evaluate
    from planner.fleet.plan import plan_request  # issue 25: a fleet request goes to plan_fleet
    from planner.online.config import OnlineConfig
    from planner.online.decision import OnlinePlanner, SlotDecision, decide
    from planner.simulation.simulate import simulate
    from planner.warmup import warm_up

#: The public names that load on first use, and the module that defines each.
_LAZY = {
    "Evaluation": "planner.evaluation",
    "evaluate": "planner.evaluation",
    "plan_request": "planner.fleet.plan",
    "OnlineConfig": "planner.online.config",
    "OnlinePlanner": "planner.online.decision",
    "SlotDecision": "planner.online.decision",
    "decide": "planner.online.decision",
    "simulate": "planner.simulation.simulate",
    "warm_up": "planner.warmup",
}


def __getattr__(name: str) -> Any:
    """A public name of :data:`_LAZY`, imported from its module on first use (PEP 562)."""
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value  # later look-ups are plain module attributes
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "METHODS",
    "AirspaceInfeasible",
    "Evaluation",
    "Infeasible",
    "InvalidProblem",
    "OnlineConfig",
    "OnlinePlanner",
    "PlanResult",
    "PlannerError",
    "Problem",
    "SlotDecision",
    "SlotInfeasibility",
    "SolverFailed",
    "check_finite",
    "decide",
    "evaluate",
    "pack_users",
    "plan",
    "plan_request",
    "problem_from_request",
    "simulate",
    "warm_up",
]
