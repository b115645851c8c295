"""Issue 22: the C extension's kernels (planner/_native.pyx) against their numba kernels.

Each C kernel must give what its numba kernel gives, to the bit (the numba kernels stay
tested against their numpy twins elsewhere): on the very calls that ``global`` plans
make (every call checked, :func:`_checking`), on random and edge inputs (NaN, inf, ties,
empty layers), and through whole plans, C path against numba path.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner import _jit, plan, problem_from_request
from planner._slot_kernels import maximise_kernel, polish_kernel, scorer_parts
from planner.alternation._worst_users import _candidates_loop
from planner.certificate import _kernels as cert
from planner.lattice._kernels import row_dilation, tube_round_many, worst_sq_distance
from tests.planner.conftest import paper_request

pytestmark = pytest.mark.skipif(
    not (_jit.NATIVE and _jit.AVAILABLE), reason="the C extension or numba is missing"
)

ROOT = Path(__file__).resolve().parents[2]


def _same(a: Any, b: Any) -> bool:
    """Equal to the bit: arrays by dtype, shape and bytes (NaN payloads, signed zeros)."""
    if isinstance(a, tuple):
        return isinstance(b, tuple) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, np.ndarray):
        return (
            isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()
        )
    return bool(np.float64(a).tobytes() == np.float64(b).tobytes())


def _copy(args: tuple[Any, ...]) -> list[Any]:
    return [x.copy() if isinstance(x, np.ndarray) else x for x in args]


def both(kernel: Any, *args: Any) -> Any:
    """Run ``kernel``'s C function and its numba dispatcher on copies of ``args``; assert
    the results and every argument afterwards (kernels write into some) equal to the bit."""
    c_args, n_args = _copy(args), _copy(args)
    got = kernel.native(*c_args)
    want = _jit.compiled(kernel)(*n_args)
    assert _same(got, want), kernel.name
    for c_arg, n_arg in zip(c_args, n_args, strict=True):
        assert _same(c_arg, n_arg), f"{kernel.name} wrote its arguments differently"
    return got


@contextmanager
def _checking() -> Iterator[list[str]]:
    """Every C kernel call checked against numba on the same inputs (:func:`both`)."""
    calls: list[str] = []
    _jit.compiled(scorer_parts)  # numba's dispatchers made first (that re-routes every kernel)
    routed = [k for k in _jit._KERNELS.values() if k.native is not None]
    saved = {k.name: k.impl for k in routed}

    def checked(kernel: Any) -> Callable[..., Any]:
        def call(*args: Any) -> Any:
            calls.append(kernel.name)
            out_args = _copy(args)
            result = both(kernel, *args)
            kernel.native(*out_args)
            for arg, done in zip(args, out_args, strict=True):
                if isinstance(arg, np.ndarray) and arg.flags.writeable:
                    arg[...] = done
            return result

        return call

    try:
        for k in routed:
            k.impl = checked(k)
        yield calls
    finally:
        for k in routed:
            k.impl = saved[k.name]


def _without_timing(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in result.items() if k not in ("solve_time_s", "kernel_load_s")}


def _requests() -> list[dict[str, Any]]:
    example = json.loads((ROOT / "planner/examples/paper.json").read_text())
    example.setdefault("solver", {})["method"] = "global"
    unequal = paper_request(7)
    for g, rate in zip(unequal["groups"], (0.1, 0.25, 0.6), strict=True):
        g["min_rate_bps_hz"] = rate  # the general scorer (_value), not the uniform one
    seeds = [paper_request(s) for s in (*range(10), 100, 101, 102)]
    return [example, unequal, *seeds, paper_request(3, groups=2, users=3, slots=4)]


@pytest.mark.parametrize("index", range(len(_requests())))
def test_global_plans_call_c_kernels_that_equal_numba_on_every_call(index: int) -> None:
    """The paper setting's seeds 0-9 and 100-102, the example, unequal minimum rates: every
    kernel call a ``global`` plan makes gives numba's result to the bit, and the plan is
    the numba path's plan."""
    request = _requests()[index]
    with _checking() as calls:
        result = plan(problem_from_request(request)).to_dict()
    assert "planner._slot_kernels.maximise_kernel" in calls
    with _jit.native_switched(False):
        numba_result = plan(problem_from_request(request)).to_dict()
    assert _without_timing(result) == _without_timing(numba_result)


# ------------------------------------------------------------------ random and edge inputs


def _poison(rng: np.random.Generator, a: np.ndarray, share: float = 0.05) -> np.ndarray:
    """``a`` with a share of its entries NaN, inf or -inf."""
    out = a.copy()
    flat = out.reshape(-1)
    picks = rng.random(flat.shape) < share
    flat[picks] = rng.choice([np.nan, np.inf, -np.inf], size=int(picks.sum()))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_scorer_parts_and_worst_sq_distance_on_random_and_non_finite_inputs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    gains = rng.choice([0.0, 1e-3, 1.0, 5.0], size=(40, 3)) * rng.random((40, 3))
    scorer = np.array([1.0, 0.25, 2.0**-0.25, 2.0**0.25 - 1.0, 2.0, 1e-6])
    both(scorer_parts, gains, scorer)
    both(scorer_parts, _poison(rng, gains, 0.2), scorer)
    both(scorer_parts, np.zeros((0, 3)), scorer)
    points = rng.normal(0.0, 30.0, (4, 9, 2))
    users = rng.normal(0.0, 30.0, (4, 3, 5, 2))
    both(worst_sq_distance, points, users)
    both(worst_sq_distance, _poison(rng, points), _poison(rng, users))


@pytest.mark.parametrize("seed", range(6))
def test_row_dilation_and_tube_round_many_with_ties_nan_and_inf(seed: int) -> None:
    rng = np.random.default_rng(seed)
    values = rng.integers(0, 4, (13, 11)).astype(np.float64)  # many ties
    for reach in (0, 1, 3):
        widths = np.array(
            [int(np.sqrt(reach * reach - d * d)) for d in range(-reach, reach + 1)], np.int64
        )
        for v in (values, _poison(rng, values, 0.1)):
            both(row_dilation, v, widths, np.empty_like(v))
    cand = rng.normal(0.0, 5.0, (3, 4, 9, 2))
    vals = rng.integers(0, 3, (3, 4, 9)).astype(np.float64)
    start, end = np.array([-8.0, 0.0]), np.array([8.0, 0.0])
    for step in (2.0, 6.0, 40.0):
        both(tube_round_many, cand, vals, start, end, step)
        both(tube_round_many, cand, _poison(rng, vals, 0.1), start, end, step)


@pytest.mark.parametrize("seed", range(6))
def test_candidates_loop_with_repeats_trust_regions_and_lenses(seed: int) -> None:
    rng = np.random.default_rng(seed)
    users = rng.normal(0.0, 20.0, (6, 7, 2))
    users[:, 3] = users[:, 1]  # a repeated position
    points = rng.normal(0.0, 5.0, (6, 2))
    wanted = rng.random((6, 7)) < 0.85
    wanted[:, 0] = True
    ca, cb = rng.normal(0.0, 5.0, (6, 2)), rng.normal(0.0, 5.0, (6, 2))
    ra, rb = rng.uniform(2.0, 15.0, 6), rng.uniform(2.0, 15.0, 6)
    ra[0] = -1.0  # a row without a lens
    for trust in (-1.0, 0.0, 3.0, 50.0):
        both(_candidates_loop, users, points, wanted, trust, ca, ra, cb, rb)
    both(_candidates_loop, _poison(rng, users), points, wanted, -1.0, ca, ra, cb, rb)
    both(_candidates_loop, users[:, :1], points, wanted[:, :1], -1.0, ca, ra, cb, rb)


@pytest.mark.parametrize("seed", range(6))
def test_certificate_kernels_with_empty_layers_and_non_finite_values(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 30
    centre, half = rng.normal(0.0, 20.0, (n, 2)), rng.uniform(0.5, 4.0, (n, 2))
    users = rng.normal(0.0, 20.0, (3, 3, 5, 2))
    present = rng.random((3, 3)) < 0.8
    rows = rng.integers(0, 3, n).astype(np.intp)
    both(cert.gain_bounds, centre, half, centre[:0], rows, users, present, 625.0, 1e6)
    both(cert.gain_bounds, centre, half, centre, rows, _poison(rng, users), present, 625.0, 1e6)
    cells = rng.normal(0.0, 20.0, (n, 2))
    values = rng.integers(0, 5, n).astype(np.float64)  # ties among the sources
    for bounds in ([0, 5, 12, 12, 20, 30], [0, 30], [0, 10, 20, 30]):
        b = np.array(bounds, dtype=np.int64)
        for v in (values, _poison(rng, values, 0.2)):
            for reach in (0.0, 5.0, 100.0):
                forward = both(cert.chain_forward, cells, b, v, 1.5, reach, -30.0, 0.0)
                last = forward[b[-2] : b[-1]].copy()
                both(cert.chain_backward, cells, b, v, 1.5, reach, last)
    upper = _poison(rng, rng.normal(5.0, 1.0, n), 0.1)
    value = _poison(rng, upper - rng.uniform(0.0, 1.0, n), 0.1)
    problems = 4
    for common in (True, False):
        centres = rng.normal(0.0, 20.0, (1 if common else problems, 2, 2))
        radii_sq = rng.uniform(100.0, 2000.0, (problems, 2))
        state = (
            np.full(problems, -np.inf),
            np.zeros((problems, 2)),
            np.full(problems, -np.inf),
            np.full(problems, -np.inf),
            np.array([True, False, True, True]),
        )
        both(cert.shared_step, centre, half, upper, value, centres, radii_sq, *state, 1e-4, 1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_the_chain_kernels_on_layers_large_enough_for_the_bucketed_search(seed: int) -> None:
    """Past a few thousand source-destination pairs the C kernels let the sources claim
    the destinations in their reach, best first (planner/_native.pyx): the same values as
    numba's scan, with clustered good cells, ties, -inf and NaN values, cells far apart
    or all within reach, and non-finite coordinates (which take the scan)."""
    rng = np.random.default_rng(seed)
    sizes = [0, 150, 700, 900, 400, 1200]
    bounds = np.cumsum(sizes).astype(np.int64)
    n = int(bounds[-1])
    cells = rng.uniform(-40.0, 40.0, (n, 2))
    values = np.round(rng.normal(3.0, 1.0, n), 1)  # ties
    values[cells[:, 0] > 25.0] += 5.0  # the best cells far to one side
    values[rng.random(n) < 0.05] = -np.inf
    for reach in (0.3, 4.0, 16.7, 200.0):
        for v in (values, _poison(rng, values, 0.05)):
            forward = both(cert.chain_forward, cells, bounds, v, 0.2, reach, -40.0, 0.0)
            last = forward[bounds[-2] : bounds[-1]].copy()
            both(cert.chain_backward, cells, bounds, v, 0.2, reach, last)
    both(cert.chain_forward, _poison(rng, cells, 0.01), bounds, values, 0.2, 16.7, -40.0, 0.0)


def _slot_inputs(rng: np.random.Generator, uniform: bool) -> tuple[Any, ...]:
    groups = 3
    users = rng.normal(0.0, 25.0, (2, groups, 5))
    present = np.array([True, True, rng.random() < 0.7])
    channel = np.array([625.0, 10.0 ** (-3.0 + 9.0)])
    rates = np.array([0.25, 0.25, 0.25]) if uniform else np.array([0.1, 0.3, 0.6])
    scorer = np.array(
        [float(uniform), 0.25, 2.0**-0.25, 2.0**0.25 - 1.0, 2.0, 0.0 if uniform else 1e-3]
    )
    centres = rng.normal(0.0, 10.0, (rng.integers(1, 4), 2))
    radii = rng.uniform(15.0, 60.0, centres.shape[0])
    return users, present, channel, rates, scorer, centres, radii


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("uniform", [True, False])
def test_the_slot_search_kernels_on_random_regions(seed: int, uniform: bool) -> None:
    rng = np.random.default_rng(seed)
    users, present, channel, rates, scorer, centres, radii = _slot_inputs(rng, uniform)
    box = np.array([-30.0, -25.0, 30.0, 25.0])
    for cells in (64, 8192):  # the budget binds (the stable ranking) or not
        out = both(
            maximise_kernel,
            users, present, channel, rates, scorer, centres, radii, box,
            np.array([8, 7], dtype=np.int64), np.array([1e-4, 1e-9]),
            np.array([40, cells, 2], dtype=np.int64),
        )  # fmt: skip
    ticks = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    point = out[:2] if np.isfinite(out[0]) else centres[0]
    both(
        polish_kernel,
        users, present, channel, rates, scorer, point, ticks, np.array([4.0, 0.5]),
        centres, radii, 24,
    )  # fmt: skip


# ------------------------------------------------------------------ processes


_NO_NUMBA = r"""
import json, sys
from planner import _jit, plan, problem_from_request
request = json.loads(open("planner/examples/paper.json").read())
request.setdefault("solver", {})["method"] = "global"
result = plan(problem_from_request(request)).to_dict()
print(json.dumps({"numba": "numba" in sys.modules, "path": _jit.path(),
                  "kernel_load_s": result.get("kernel_load_s", 0.0)}))
"""


def test_a_fresh_global_plan_never_imports_numba() -> None:
    """Issue 22: with the C extension a plain ``global`` plan imports no numba at all, and
    loads nothing on its clock (``kernel_load_s`` 0, so absent from the result)."""
    done = subprocess.run(
        [sys.executable, "-c", _NO_NUMBA],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out == {"numba": False, "path": "C extension + numba", "kernel_load_s": 0.0}


def test_the_kernels_path_follows_the_switches() -> None:
    """``SKYCAST_JIT_NATIVE=0`` hands every kernel to numba; the in-process switch does the
    same for every holder of a kernel; ``SKYCAST_JIT=0`` is the numpy path."""
    names = sys.modules["planner.plan"].GLOBAL_KERNELS
    assert _jit.path(names) == "C extension"
    with _jit.native_switched(False):
        assert _jit.path(names) == "numba"
        assert scorer_parts.impl is _jit.compiled(scorer_parts)
    assert scorer_parts.impl is scorer_parts.native
    with _jit.switched(False):
        assert _jit.path(names) == "numpy"
    script = "from planner import _jit; print(_jit.NATIVE, _jit.path())"
    for env, want in (({"SKYCAST_JIT_NATIVE": "0"}, "False numba"), ({"SKYCAST_JIT": "0"},
                      "True numpy")):  # fmt: skip
        done = subprocess.run(
            [sys.executable, "-c", script],
            cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
            env={**__import__("os").environ, **env},
        )  # fmt: skip
        assert done.stdout.strip() == want, done.stderr


def test_without_a_c_compiler_the_build_goes_on_and_says_so(tmp_path: Path) -> None:
    """setup.py's build of the extension is optional: with a compiler that fails (``CC``
    set to ``false``) the build still succeeds, writes no extension and warns; the
    planner then runs numba's kernels (``SKYCAST_JIT_NATIVE=0`` is that path)."""
    env = {
        **__import__("os").environ,
        "CC": "false",
        "LDSHARED": "false",
        "PYTHONDONTWRITEBYTECODE": "1",
    }
    done = subprocess.run(
        [sys.executable, "setup.py", "-q", "build_ext",
         "--build-lib", str(tmp_path / "lib"), "--build-temp", str(tmp_path / "tmp")],
        cwd=ROOT, capture_output=True, text=True, timeout=600, env=env, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "planner._native (the C kernels) was not built" in done.stderr
    assert not list((tmp_path / "lib").rglob("_native*.so"))


_THREADS = r"""
import json, threading
import numpy as np
from planner import _jit
from planner.lattice import _kernels
row = np.array([1.0, 3.0, 2.0])
barrier, got = threading.Barrier(4), []
def first_call():
    barrier.wait()
    got.append(int(_kernels._first_max(row)))  # no C version: numba, made on this call
threads = [threading.Thread(target=first_call) for _ in range(4)]
for t in threads:
    t.start()
for t in threads:
    t.join()
print(json.dumps({"got": got, "loaded": _jit.loaded()}))
"""


def test_threads_calling_numba_kernels_first_at_once_make_the_dispatchers_once() -> None:
    """Four threads' first calls of a numba kernel in a fresh process: one makes every
    dispatcher (under a lock), the others wait for it; all get the kernel's answer."""
    done = subprocess.run(
        [sys.executable, "-c", _THREADS],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.strip().splitlines()[-1]) == {"got": [1] * 4, "loaded": True}
