"""Comparing results that came out of a third-party solver, with the tolerance it states.

skycast's own arithmetic (the closed-form power, the lattice, the kernels and their twins,
the encodings) is compared bit for bit: nothing outside the repository can move it.  What
comes out of Clarabel (directly in ``asm``'s SOCP step and ``global``'s refinement, through
cvxpy in ``paper``'s GP and D.C. steps) moves with a solver release or another CPU's BLAS
path, within the solver's stated accuracy, and a stored value can only be compared to that.

The tolerances, from the stated accuracies:

- Clarabel stops at a relative duality gap and feasibility of 1e-8 (its ``tol_gap_rel`` /
  ``tol_feas`` defaults, which ``alternation._socp`` sets explicitly).  An optimum's *value* is
  fixed to that; its *argument* only to about the square root (the objective is flat to
  first order there), 1e-4 of the problem's length scale, 1e-2 m on the 100 m of these
  instances.  ``asm`` accepts a step by skycast's own evaluation, so the total rate of a
  converged ascent moves by the value's accuracy: 1e-8 relative.  (Measured here: Clarabel's
  tolerances 10x looser or 100x tighter moved breaking points by <= 1e-3 m, powers by
  <= 2.6e-9 W, a slot's rate by <= 3.8e-6 and the total by <= 3e-10 relative.)
- ``paper`` stops on its own criteria, eps1 = 1e-2 m on the stacked breaking points and
  eps2 = 1e-3 W on the powers (the paper's Algorithm 1), or at its iteration limit, and its
  GP and D.C. steps are only as exact as those; a slot's rate is then fixed to about
  ``dR/dp * eps2`` <= 1e-2 bit/s/Hz and the total, a sum at a near-stationary point, to 1e-5
  relative.  (Measured: the tolerance changes above moved breaking points by <= 2.3e-3 m,
  powers by <= 2.6e-4 W, a slot's rate by <= 7.5e-3 and the total by <= 9.3e-7 relative.)

The iteration log is the solver's path, not its answer: only its last total is compared.
Strings (status, notes, group names) are compared exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SolverTolerance:
    """Absolute tolerances per result field, and a relative one for the totals."""

    position_m: float
    power_w: float
    rate_bps_hz: float
    total_rtol: float


#: ``global`` and ``asm``: Clarabel's SOCP at 1e-8 (see the module docstring).
SOCP = SolverTolerance(position_m=1e-2, power_w=1e-4, rate_bps_hz=1e-4, total_rtol=1e-8)
#: ``paper``: the paper's eps1 = 1e-2 m and eps2 = 1e-3 W on top of Clarabel's accuracy.
PAPER = SolverTolerance(position_m=1e-2, power_w=1e-3, rate_bps_hz=1e-2, total_rtol=1e-5)

_FIELD_KIND = {
    "breaking_points_m": "position_m",
    "power_w": "power_w",
    "rates_bps_hz": "rate_bps_hz",
}
_TOTALS = {"total_rate_bps_hz", "upper_bound_bps_hz"}


def for_method(method: str) -> SolverTolerance:
    """The tolerance of a planning method's output (``paper`` or the SOCP-based ones)."""
    return PAPER if method == "paper" else SOCP


def _close_leaves(got: Any, want: Any, atol: float, where: str) -> None:
    if isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: shape differs"
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _close_leaves(g, w, atol, f"{where}[{i}]")
        return
    assert math.isclose(float(got), float(want), rel_tol=0.0, abs_tol=atol), (
        f"{where}: {got!r} vs {want!r} (tolerance {atol:g})"
    )


def assert_result_close(got: dict[str, Any], want: dict[str, Any], method: str) -> None:
    """``got`` equals the stored ``want`` to the solver's stated accuracy, key by key."""
    tol = for_method(method)
    for key, value in want.items():
        if key in _FIELD_KIND:
            _close_leaves(got[key], value, getattr(tol, _FIELD_KIND[key]), key)
        elif key in _TOTALS and value is not None:
            assert math.isclose(got[key], value, rel_tol=tol.total_rtol), (key, got[key], value)
        elif key == "iterations":
            last, stored_last = got[key][-1]["total_rate_bps_hz"], value[-1]["total_rate_bps_hz"]
            assert math.isclose(last, stored_last, rel_tol=tol.total_rtol), (key, last)
        else:
            assert got[key] == value, key
