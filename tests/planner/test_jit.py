"""The compiled kernels' switch, the pure path and the warm-up (planner._jit)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from planner import _jit, plan, problem_from_request
from planner.warmup import example_request, warm_up

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def pure() -> Iterator[None]:
    """The numpy twins only, for the duration of a test."""
    with _jit.switched(False):
        yield


def test_kernels_are_on_by_default_where_numba_is_installed() -> None:
    assert _jit.AVAILABLE, "numba is a dependency of skycast"
    env = {k: v for k, v in os.environ.items() if k != _jit.ENV}
    out = subprocess.run(
        [sys.executable, "-c", "from planner import _jit; print(_jit.enabled())"],
        cwd=ROOT, env=env, capture_output=True, text=True, check=True, timeout=120,
    )
    assert out.stdout.strip() == "True"


def test_the_environment_switches_the_kernels_off() -> None:
    env = dict(os.environ, **{_jit.ENV: "0"})
    code = (
        "import json; from planner import _jit, plan, problem_from_request, warm_up\n"
        "from planner.warmup import example_request\n"
        "r = plan(problem_from_request(example_request())).to_dict()\n"
        "print(json.dumps([_jit.enabled(), warm_up(), r['total_rate_bps_hz']]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT, env=env, capture_output=True, text=True, check=True, timeout=300,
    )
    on, warm_s, total = json.loads(out.stdout)
    assert on is False and warm_s == 0.0
    compiled = plan(problem_from_request(example_request())).to_dict()["total_rate_bps_hz"]
    assert total == pytest.approx(compiled, rel=1e-9)


def test_set_enabled_returns_the_previous_setting(pure: None) -> None:
    assert not _jit.enabled()
    assert _jit.set_enabled(True) is False
    assert _jit.enabled()
    assert _jit.set_enabled(False) is True


def test_warm_up_plans_the_example_and_says_how_long(pure: None) -> None:
    assert warm_up() == 0.0  # off: nothing to compile
    _jit.set_enabled(True)
    seconds = warm_up()
    assert 0.0 < seconds < 300.0


def test_the_pure_path_plans_the_example_as_the_kernels_do() -> None:
    request = example_request()
    compiled = plan(problem_from_request(request)).to_dict()
    previous = _jit.set_enabled(False)
    try:
        twin = plan(problem_from_request(request)).to_dict()
    finally:
        _jit.set_enabled(previous)
    assert twin["total_rate_bps_hz"] == pytest.approx(compiled["total_rate_bps_hz"], rel=1e-9)
    assert twin["upper_bound_bps_hz"] == pytest.approx(compiled["upper_bound_bps_hz"], rel=1e-9)


#: A fresh process: numba is materialised by a kernel of one module, then a kernel module
#: imported only afterwards (the airspace's, as a plan with an airspace imports it) must
#: compile its kernels that call its other kernels (``_segments_allowed_loop`` calls
#: ``_scale``), from an empty cache.
_LATE_MODULE = r"""
import sys
import numpy as np
from planner import _jit
from planner.lattice import _kernels as lattice
assert "planner.airspace._kernels" not in sys.modules
lattice._first_max(np.array([1.0, 3.0, 2.0]))  # a numba kernel: materialises numba
assert _jit.loaded()
from planner.airspace import _kernels as airspace
assert not isinstance(airspace._scale, _jit.Kernel), airspace._scale
a = np.array([[0.0, 0.0]]); b = np.array([[10.0, 0.0]])
ok = airspace._segments_allowed_loop(
    a, b, np.array([[5.0, 0.0]]), np.array([1.0]), np.empty((0, 4)), np.empty((0, 4)),
    np.zeros(1, dtype=np.intp), np.empty((0, 4)), 1.0, 1e-9,
)
print(bool(ok[0]))
"""


def test_a_kernel_module_imported_after_numba_compiles_its_kernels_calls(
    tmp_path: Path,
) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "SKYCAST_JIT": "1"}
    done = subprocess.run(
        [sys.executable, "-c", _LATE_MODULE], capture_output=True, text=True, env=env,
        timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "False"  # the segment crosses the disk at (5, 0)
