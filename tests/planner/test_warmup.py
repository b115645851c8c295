"""After :func:`planner.warm_up`, the plans and decisions users ask for compile nothing.

A kernel that meets a new argument type (or is reached for the first time) compiles
on the spot: a few hundred milliseconds in a request or a live slot.  The check runs
in a fresh process, so that no earlier test has compiled a signature for it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_SCRIPT = r"""
import copy, importlib, json, pkgutil
import planner
from numba.core.registry import CPUDispatcher
from planner import OnlineConfig, decide, plan, problem_from_request, warm_up
from tests.planner.conftest import paper_request
from tests.planner.airspace.test_airspace_kernels import _airspaces

warm_up()
# Every module of the planner, its subpackages' too (the kernels live in the families).
names = [m.name for m in pkgutil.walk_packages(planner.__path__, "planner.")]
modules = [importlib.import_module(name) for name in names]
assert len(modules) > 40 and "planner.lattice._kernels" in names, names

def signatures():
    return {
        f"{m.__name__}.{name}": sorted(map(str, obj.signatures))
        for m in modules for name, obj in vars(m).items() if isinstance(obj, CPUDispatcher)
    }

before = signatures()
zones = next(_airspaces())  # the airspace benchmark's kind: a disk and two quadrilaterals
requests = []
for seed in range(3):
    requests.append(paper_request(seed))
    requests.append(paper_request(seed, users=10))
    with_zones = paper_request(seed)
    with_zones["airspace"] = copy.deepcopy(zones)
    requests.append(with_zones)
requests.append(paper_request(0, groups=4, users=10, slots=100))
for request in requests:
    problem = problem_from_request(request)
    plan(problem)
    for policy in ("greedy", "receding"):
        config = OnlineConfig.from_problem(problem, policy=policy)
        users = [problem.users_m[0, g] for g in range(problem.n_groups)]
        q = config.start_m
        # Six slots each, but receding at N=100 decides its first slot only: each of its
        # slots re-plans ~100 slots (15 s on a loaded machine) through the same kernels.
        last = 1 if policy == "receding" and config.slots > 6 else min(config.slots, 6)
        for n in range(1, last + 1):
            q = decide(config, n, q, users).breaking_point_m
after = signatures()
print(json.dumps({k: v for k, v in after.items() if v != before.get(k)}))
"""


def test_warm_up_leaves_nothing_to_compile_for_plans_and_decisions() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _SCRIPT],
        cwd=ROOT, capture_output=True, text=True, check=True, timeout=600,
    )  # fmt: skip
    compiled_late = json.loads(out.stdout.strip().splitlines()[-1])
    assert compiled_late == {}, f"compiled after warm_up: {compiled_late}"
