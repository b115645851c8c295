"""Issue 22: a fresh process's first plan (kernel loading apart, lazy imports, no cache).

Each check runs in a fresh interpreter (a subprocess), since what is pinned here is what
a process pays before its first plan; nothing is timed against a threshold.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from planner import _jit

ROOT = Path(__file__).resolve().parents[2]

#: Plan the bundled example twice in one fresh process; print both results and the wall
#: time around the first plan() call.
_TWICE = r"""
import json, sys, time
from planner import plan, problem_from_request
request = json.loads(open("planner/examples/paper.json").read())
request.setdefault("solver", {})["method"] = sys.argv[1]
problem = problem_from_request(request)
started = time.perf_counter()
first = plan(problem).to_dict()
wall = time.perf_counter() - started
second = plan(problem_from_request(request)).to_dict()
print(json.dumps({"first": first, "second": second, "wall": wall}))
"""


def fresh(script: str, *args: str, env: dict[str, str] | None = None) -> Any:
    """Run ``script`` in a fresh interpreter at the repository root; its last line as JSON."""
    done = subprocess.run(
        [sys.executable, "-c", script, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=None if env is None else {**os.environ, **env},
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _without_timing(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k not in ("solve_time_s", "kernel_load_s")}


@pytest.mark.skipif(not _jit.enabled(), reason="the compiled kernels are off")
@pytest.mark.parametrize("method", ["global", "asm"])
def test_a_fresh_process_reports_kernel_loading_apart_from_the_solve(method: str) -> None:
    out = fresh(_TWICE, method, env={_jit.NATIVE_ENV: "0"})
    first, second = out["first"], out["second"]
    # The first plan of the process loaded numba's kernels (from the cache or by compiling
    # them): reported apart, and not inside solve_time_s (both fit in the call's wall time).
    assert first["kernel_load_s"] > 0.0
    assert first["solve_time_s"] + first["kernel_load_s"] <= out["wall"]
    # The second plan loads nothing: no key, as in a warm process (results as before).
    assert "kernel_load_s" not in second
    assert _without_timing(first) == _without_timing(second)


#: Plan and decide without an airspace; print which heavy packages got imported.
_IMPORTS = r"""
import json, sys
from planner import OnlineConfig, decide, plan, problem_from_request
request = json.loads(open("planner/examples/paper.json").read())
for method in ("global", "asm"):
    request.setdefault("solver", {})["method"] = method
    problem = problem_from_request(request)
    plan(problem)
for policy in ("greedy", "receding"):
    config = OnlineConfig.from_problem(problem, policy=policy)
    users = [problem.users_m[0, g] for g in range(problem.n_groups)]
    decide(config, 1, config.start_m, users)
heavy = ("shapely", "cvxpy", "scipy.sparse", "scipy.ndimage", "scipy.linalg",
         "numba.np.arraymath", "planner.airspace.zones", "planner.paper", "pydantic", "fastapi")
loaded = [h for h in heavy if any(m == h or m.startswith(h + ".") for m in sys.modules)]
print(json.dumps(sorted(loaded)))
"""


@pytest.mark.parametrize("jit", ["1", "0"])
def test_planning_without_an_airspace_loads_neither_the_airspace_stack_nor_cvxpy(
    jit: str,
) -> None:
    """The airspace stack (shapely, scipy.sparse's graphs), cvxpy (``paper``), scipy.ndimage
    (the numpy twins' filters) load only for a request that uses them; loading the kernels
    from the cache imports neither numba's ``np.linalg`` support nor scipy.linalg."""
    assert fresh(_IMPORTS, env={_jit.ENV: jit}) == (
        ["scipy.ndimage"] if jit == "0" else []  # the twin of the lattice's row maxima
    )


def test_an_airspace_or_paper_still_loads_what_it_needs() -> None:
    script = r"""
import json, sys
from planner import plan, problem_from_request
from planner.warmup import _AIRSPACE
request = json.loads(open("planner/examples/paper.json").read())
request["airspace"] = _AIRSPACE
plan(problem_from_request(request))
loaded = [m for m in ("shapely", "scipy.sparse.csgraph", "cvxpy") if m in sys.modules]
print(json.dumps(sorted(loaded)))
"""
    assert fresh(script) == ["scipy.sparse.csgraph", "shapely"]


#: Plan the example with the package found first on sys.path; what ran and what it cost.
_PLAN_FROM = r"""
import json, sys
import planner
from planner import plan, problem_from_request
from planner.lattice import _kernels
request = json.loads(open(sys.argv[1]).read())
request.setdefault("solver", {})["method"] = sys.argv[2]
result = plan(problem_from_request(request)).to_dict()
from planner import _jit
numba_kernel = _jit._KERNELS["planner.lattice._kernels.tube_round_many"].dispatcher
cache = getattr(numba_kernel, "_cache", None)
print(json.dumps({"package": planner.__file__, "result": result,
                  "cache": None if cache is None else type(cache).__name__}))
"""


def _read_only_run(copy: Path, method: str, jit: str) -> Any:
    """:data:`_PLAN_FROM` on a copy of the package mounted read-only (a mount namespace of
    its own), with a read-only home and cache directory: no cache location is writable."""
    home = copy / "home"
    mount = f"mount --bind {copy} {copy} && mount -o remount,ro,bind {copy}"
    env = {
        "HOME": str(home),
        "XDG_CACHE_HOME": str(home),
        "PYTHONPATH": str(copy),
        "PYTHONDONTWRITEBYTECODE": "1",
        _jit.ENV: jit,
    }
    exports = " ".join(f"{k}={v}" for k, v in env.items())
    command = (
        f"{mount} && cd {copy} && env -u NUMBA_CACHE_DIR {exports} {sys.executable} "
        f"-c '{_PLAN_FROM}' {ROOT / 'planner/examples/paper.json'} {method}"
    )
    done = subprocess.run(
        ["unshare", "-m", "sh", "-c", command],
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _can_mount_read_only(tmp_path: Path) -> bool:
    probe = tmp_path / "probe"
    probe.mkdir()
    try:
        done = subprocess.run(
            ["unshare", "-m", "sh", "-c",
             f"mount --bind {probe} {probe} && mount -o remount,ro,bind {probe} && "
             f"! touch {probe}/x 2>/dev/null"],
            capture_output=True, timeout=60, check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return False
    return done.returncode == 0


def test_a_read_only_install_without_any_writable_cache_still_plans_the_same(
    tmp_path: Path,
) -> None:
    """Issue 22: numba cannot cache anywhere (package, home and cache directory read-only):
    each process compiles the kernels it uses (``kernel_load_s``, outside ``solve_time_s``)
    and plans exactly what a process with a cache plans; ``SKYCAST_JIT=0`` runs the numpy
    twins there as anywhere."""
    if not _can_mount_read_only(tmp_path):
        pytest.skip("no mount namespace here (unshare -m) for a read-only file system")
    copy = tmp_path / "install"
    skip = shutil.ignore_patterns("__pycache__")
    shutil.copytree(ROOT / "planner", copy / "planner", ignore=skip)
    (copy / "home").mkdir()
    method = "asm"  # the fewest kernels to compile: the check is about where they come from
    here = fresh(_PLAN_FROM, str(ROOT / "planner/examples/paper.json"), method)
    there = _read_only_run(copy, method, "1")
    assert there["package"].startswith(str(copy)) and here["package"].startswith(str(ROOT))
    if _jit.enabled():
        assert there["cache"] == "NullCache"  # compiled in the process, cached nowhere
        assert there["result"]["kernel_load_s"] > 0.0
    assert _without_timing(there["result"]) == _without_timing(here["result"])
    assert not any((copy / "planner").rglob("*.nbi"))  # nothing was written
    pure_here = fresh(_PLAN_FROM, str(ROOT / "planner/examples/paper.json"), method,
                      env={_jit.ENV: "0"})  # fmt: skip
    pure_there = _read_only_run(copy, method, "0")
    assert "kernel_load_s" not in pure_there["result"]
    assert _without_timing(pure_there["result"]) == _without_timing(pure_here["result"])


@pytest.mark.skipif(not _jit.enabled(), reason="the compiled kernels are off")
def test_loading_without_numbas_target_set_up_gives_the_same_plans(tmp_path: Path) -> None:
    """``planner._jit``'s load-only cache against numba's own loading (and compiling): a
    cache directory of its own, empty (every kernel misses and compiles), then loaded by
    the load-only cache, then by numba's own way; every plan equal to the last bit."""
    example = str(ROOT / "planner/examples/paper.json")
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache"), _jit.NATIVE_ENV: "0"}
    compiled = fresh(_PLAN_FROM, example, "asm", env=env)
    assert any((tmp_path / "cache").rglob("*.nbi"))
    loaded = fresh(_PLAN_FROM, example, "asm", env=env)
    numbas = fresh(_PLAN_FROM, example, "asm", env={**env, "SKYCAST_JIT_FAST_LOAD": "0"})
    assert compiled["cache"] == loaded["cache"] == "LoadOnlyCache"
    assert numbas["cache"] == "FunctionCache"
    assert compiled["result"]["kernel_load_s"] > 0.0 and loaded["result"]["kernel_load_s"] > 0.0
    want = _without_timing(compiled["result"])
    assert _without_timing(loaded["result"]) == want == _without_timing(numbas["result"])


#: What ``import planner`` loads, and what each public name is once asked for.
_PACKAGE = r"""
import json, sys
import planner
loaded = sorted(m for m in ("planner.fleet", "planner.simulation", "planner.warmup")
                if m in sys.modules)
names = {name: type(getattr(planner, name)).__name__ for name in planner.__all__}
try:
    planner.no_such_name
    missing = None
except AttributeError as exc:
    missing = str(exc)
print(json.dumps({"loaded": loaded, "names": names, "missing": missing,
                  "dir": all(name in dir(planner) for name in planner.__all__),
                  "plan": planner.plan.__module__, "warm_up": planner.warm_up.__module__}))
"""


def test_the_package_loads_the_fleet_the_simulation_and_the_warm_up_on_first_use() -> None:
    """Issue 22: ``import planner`` (every single-UAV plan, every ``skycast plan``) does not
    import what only fleets, simulations and the warm-up use; each public name is still
    there, the one its module defines (``planner.plan`` is the function, not the module)."""
    out = fresh(_PACKAGE)
    assert out["loaded"] == []
    assert out["plan"] == "planner.plan" and out["warm_up"] == "planner.warmup"
    assert out["names"]["plan"] == "function" and out["names"]["plan_request"] == "function"
    assert out["names"]["OnlineConfig"] == "type"
    assert "module" not in out["names"].values()
    assert out["dir"] is True
    assert out["missing"] is not None and "no_such_name" in out["missing"]


def test_the_lazy_names_are_the_defining_modules_objects() -> None:
    import planner
    from planner.fleet.plan import plan_request
    from planner.online.decision import decide
    from planner.simulation.simulate import simulate
    from planner.warmup import warm_up

    assert planner.plan_request is plan_request and planner.decide is decide
    assert planner.simulate is simulate and planner.warm_up is warm_up


@pytest.mark.skipif(not _jit.enabled(), reason="the compiled kernels are off")
def test_the_set_up_before_the_clock_imports_what_a_first_kernel_call_would() -> None:
    """numba's typeof of an array argument imports numpy.ma on first use (10-15 ms): the
    set-up (:func:`planner._jit.prepare`, before a solve's clock) does it, timed as
    loading; a process that plans has it either way."""
    script = r"""
import json, sys
from planner import _jit
before = "numpy.ma" in sys.modules
took = _jit.prepare()
print(json.dumps([before, "numpy.ma" in sys.modules, took > 0.0, _jit.prepare()]))
"""
    assert fresh(script) == [False, True, True, 0.0]


@pytest.mark.skipif(not _jit.enabled(), reason="the compiled kernels are off")
def test_loading_quiets_numbas_llvm_lock_events_and_puts_them_back() -> None:
    import numba  # noqa: F401 - the kernels import it lazily (issue 22)
    from llvmlite.binding import ffi

    lock = ffi.lib._lock
    callbacks = list(lock._cblist)
    assert callbacks, "numba registers its llvm_lock event callbacks on import"
    with _jit._quiet_llvm_lock():
        assert lock._cblist == []
    assert lock._cblist == callbacks
    with pytest.raises(KeyError), _jit._quiet_llvm_lock():
        raise KeyError("a failed load")
    assert lock._cblist == callbacks


#: ``skycast plan`` of a request in a fresh process, and the collector's state after the
#: import it does.
_CLI_GC = r"""
import gc, json, sys
from service.cli.plan import import_planner_once
gc.disable()
import_planner_once()
disabled_stays = not gc.isenabled()
gc.enable()
import_planner_once()
print(json.dumps([disabled_stays, gc.isenabled(), gc.get_freeze_count() > 0]))
"""


def test_the_cli_imports_the_planner_without_the_collector_and_plans_the_same(
    tmp_path: Path,
) -> None:
    """Issue 22: ``skycast plan`` imports the planner with the collector off, then freezes
    what the import made (a one-shot process); the collector is back on afterwards (left
    off where it was off), and the CLI's result is an in-process plan's, to the bit."""
    assert fresh(_CLI_GC) == [True, True, True]
    request = json.loads((ROOT / "planner/examples/paper.json").read_text())
    out = tmp_path / "result.json"
    done = subprocess.run(
        [sys.executable, "-m", "service", "plan", "planner/examples/paper.json", "-o", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    from planner import plan_request

    assert _without_timing(json.loads(out.read_text())) == _without_timing(plan_request(request))


#: A plain ``global`` plan in a fresh process: which kernels it loaded, and whether the
#: solve itself loaded any (the preload before the clock should have them all).
_PRELOAD = r"""
import json, sys
from planner import _jit, plan, problem_from_request
listed = sys.modules["planner.plan"].GLOBAL_KERNELS
request = json.loads(open("planner/examples/paper.json").read())
problem = problem_from_request(request)
seen = []
original = _jit.preload
def preload(names):
    original(names)
    seen.append(loaded())
def loaded():
    return sorted(k for k, d in _jit._KERNELS.items() if d.dispatcher and d.dispatcher.overloads)
_jit.preload = preload
result = plan(problem).to_dict()
after = loaded()
print(json.dumps({"listed": sorted(listed), "at_clock_start": seen, "after": after,
                  "unknown": sorted(set(listed) - set(_jit._KERNELS)),
                  "kernel_load_s": result.get("kernel_load_s", 0.0)}))
"""


@pytest.mark.skipif(not _jit.enabled(), reason="the compiled kernels are off")
def test_a_plain_global_plan_loads_its_kernels_before_the_clock_and_no_others() -> None:
    """Issue 22: ``planner.plan.GLOBAL_KERNELS`` is what a plain ``global`` plan calls; they
    load before its clock starts (counted in ``kernel_load_s``), and the solve loads no
    other kernel (a kernel added to the path or renamed fails here).  On the numba path:
    with the C extension nothing loads (``tests/planner/test_native.py``)."""
    out = fresh(_PRELOAD, env={_jit.NATIVE_ENV: "0"})
    assert out["unknown"] == []
    assert out["at_clock_start"] == [out["listed"]]  # all loaded before the clock
    assert out["after"] == out["listed"]  # and the solve loaded nothing else
    assert out["kernel_load_s"] > 0.0
