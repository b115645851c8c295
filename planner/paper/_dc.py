r"""The paper's SCA-D.C. power procedure (Algorithm 1, steps 2.2.1–2.2.6).

With the trajectory fixed, the normalised gains :math:`a_g[n] = \hat h_g[n] /
\sigma^2` and hence the SIC sets :math:`\mathcal O_g[n] = \{j : a_j[n] >
a_g[n]\}` are fixed.  Each rate is a difference of concave functions
(eqs. ``convexfun``, ``ffunc``, ``gfunc``), in nats and with noise 1:

.. math::
    C_g[n] = F_g[n] - G_g[n], \qquad
    F_g[n] = \ln\Big(1 + a_g[n]\big(p_g[n] + I_g[n]\big)\Big), \qquad
    G_g[n] = \ln\big(1 + a_g[n] I_g[n]\big), \qquad
    I_g[n] = \sum_{j \in \mathcal O_g[n]} p_j[n].

Iteration :math:`t_2` replaces :math:`G` by its tangent at
:math:`p^{t_2-1}` (eqs. ``concavefunc``, ``nabla``),

.. math::
    \hat G_g[n] = G_g[n](p^{t_2-1}) + \frac{a_g[n]}{1 + a_g[n] I_g[n](p^{t_2-1})}
    \big(I_g[n] - I_g[n](p^{t_2-1})\big) \;\ge\; G_g[n],

and solves the convex programme of eq. ``optmiationproblempowermaingp`` for
all N slots at once (Clarabel, exponential cones through ``cp.log``):

.. math::
    \max_{p \ge 0} \sum_{n,g} F_g[n] - \hat G_g[n] \quad \text{s.t.}\quad
    F_g[n] - \hat G_g[n] \ge C^{\rm rsv}_g \ln 2, \qquad
    \sum_g p_g[n] \le P_{\max},

until :math:`\lVert p^{t_2} - p^{t_2-1} \rVert \le \varepsilon_2`.  Since
:math:`\hat G \ge G` with equality at :math:`p^{t_2-1}`, every iterate is
feasible and the true sum rate never decreases (a minorise–maximise scheme).

Decisions
---------
* Only present groups (gain > 0) are variables; empty groups get 0 W and no
  QoS.  A zero minimum rate is left out (its surrogate would constrain).
* The interferer sums are one sparse block-diagonal matrix, the tangent
  slopes and offsets are ``cp.Parameter``\ s: the problem is DPP, built once
  per step and re-solved.
* Margins: :math:`P_{\max}(1 - 10^{-9})` and :math:`C^{\rm rsv} + 10^{-6}`
  bit/s/Hz, so that solver tolerances never leave the true constraints and
  the next trajectory step (whose QoS margin is :math:`10^{-7}` nats) starts
  with slack.  Negative solver noise is clipped to 0.
* Convergence is slow: the tangent overstates the cost of interference, and
  from the ASM's start power (most of :math:`P_{\max}` unused) the iterates
  move by ~4e-3 W per solve, needing 1000–2700 solves to meet
  :math:`\varepsilon_2 = 10^{-3}` W (then ~3e-5 below the closed-form optimum
  of :mod:`planner.power`, relative); after 50 they are ~3e-3 below it.
* Each solution is checked under the true order (rates :math:`\ge
  C^{\rm rsv} - 10^{-12}`, budget within :math:`10^{-12}` relative, as
  :func:`planner.evaluation.is_feasible`) and may not lower the true sum rate
  (1e-9 relative); an ``optimal_inaccurate`` one is accepted on the same
  terms.  Otherwise the solve is retried with other Clarabel settings; see
  :func:`dc_iterates` for what happens next.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from cvxpy.atoms.affine.binary_operators import multiply
from cvxpy.atoms.affine.sum import sum as cvx_sum
from cvxpy.atoms.elementwise.log import log as cvx_log

from planner.errors import InvalidProblem, SolverFailed
from planner.evaluation import POWER_RTOL, RATE_ATOL_BPS_HZ
from planner.model import FloatArray, rates_bps_hz

_RATE_MARGIN_BPS_HZ = 1e-6
_BUDGET_SHRINK = 1.0 - 1e-9
_VALUE_RTOL = 1e-9  # no iterate may lower the true sum rate by more (relative)
#: Clarabel settings tried in turn when a solve fails or its point is rejected
#: (shared with :mod:`planner.paper._gp`).
CLARABEL_ATTEMPTS: tuple[dict[str, float], ...] = (
    {},
    {
        "max_step_fraction": 0.9,
        "iterative_refinement_reltol": 1e-15,
        "iterative_refinement_abstol": 1e-15,
    },
    {"equilibrate_enable": False},
)


Candidate = TypeVar("Candidate")


@dataclass(frozen=True)
class Attempt(Generic[Candidate]):
    """Outcome of :func:`first_acceptable`: the candidate, or why there is none."""

    found: Candidate | None
    reason: str = ""
    cause: SolverFailed | None = None


def first_acceptable(
    solve: Callable[[Mapping[str, float]], tuple[Candidate, str]],
    defect: Callable[[Candidate], str],
) -> Attempt[Candidate]:
    """Solve with each of :data:`CLARABEL_ATTEMPTS` in turn until a solution passes ``defect``.

    ``solve(settings)`` returns a candidate and the solver status; ``defect``
    says why a candidate is unacceptable ('' when it is not).  Returns the
    first acceptable candidate, or none with the last reason and the last
    solver exception.
    """
    reason, cause = "no attempt", None
    for settings in CLARABEL_ATTEMPTS:
        try:
            cand, status = solve(settings)
        except SolverFailed as exc:
            cause, reason = exc, str(exc)
            continue
        why = defect(cand)
        if not why:
            return Attempt(cand)
        reason = f"status {status}: {why}"
    return Attempt(None, reason, cause)


@dataclass(frozen=True)
class DCStepResult:
    """Outcome of :func:`dc_power_step`."""

    power_w: FloatArray  # (N, G)
    iterations: int  # iterations performed (t2)
    converged: bool  # eps2 reached before max_iterations


class _DC:
    """The convex programme of eq. ``optmiationproblempowermaingp``, built once, re-solved."""

    def __init__(self, gains: FloatArray, min_rate_bps_hz: FloatArray, max_power_w: float) -> None:
        n_slots, n_groups = self.shape = gains.shape
        self.index = np.flatnonzero(gains.ravel() > 0.0)  # variables: present (slot, group)
        slot, group = np.divmod(self.index, n_groups)
        self.a, size = gains.ravel()[self.index], len(self.index)
        # interf[i, k] = 1: variable k is a group of variable i's slot with a larger gain.
        var = np.full(gains.shape, -1)
        var.flat[self.index] = np.arange(size)
        n, g, j = np.nonzero((gains[:, None, :] > gains[:, :, None]) & (gains[:, :, None] > 0.0))
        ones = np.ones(len(n))
        self.interf = sp.csr_array((ones, (var[n, g], var[n, j])), shape=(size, size))
        own = sp.csr_array(sp.eye_array(size) + self.interf)
        budget = sp.csr_array((np.ones(size), (slot, np.arange(size))), shape=(n_slots, size))
        self.p = cp.Variable(size, nonneg=True)
        self.slope = cp.Parameter(size, nonneg=True)  # eq. nabla
        self.offset = cp.Parameter(size)
        interf = self.interf @ self.p
        surrogate = (
            cvx_log(multiply(self.a, own @ self.p) + 1.0)
            - multiply(self.slope, interf)
            - self.offset
        )
        c_nats = np.asarray(min_rate_bps_hz, dtype=np.float64)[group] * np.log(2.0)
        qos = np.flatnonzero(c_nats > 0.0)
        cons = [budget @ self.p <= max_power_w * _BUDGET_SHRINK]
        if qos.size:
            cons.append(surrogate[qos] >= c_nats[qos] + _RATE_MARGIN_BPS_HZ * np.log(2.0))
        self.problem = cp.Problem(cp.Maximize(cvx_sum(surrogate)), cons)

    def solve(self, power_w: FloatArray, settings: Mapping[str, float]) -> tuple[FloatArray, str]:
        """One convex solve with :math:`\\hat G` expanded at ``power_w``: new power and status."""
        p0 = power_w.ravel()[self.index]
        i0 = self.interf @ p0
        self.slope.value = self.a / (1.0 + self.a * i0)
        self.offset.value = np.log1p(self.a * i0) - self.slope.value * i0
        try:
            with warnings.catch_warnings():
                # An inaccurate status is handled by the caller; no warm start, as in
                # planner.paper._gp (fresh solver objects, deterministic iterates).
                warnings.filterwarnings("ignore", "Solution may be inaccurate", UserWarning)
                self.problem.solve(  # type: ignore[no-untyped-call]
                    solver=cp.CLARABEL, warm_start=False, **settings
                )
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:
            raise SolverFailed(f"SCA-D.C.: the convex solve raised: {exc}") from exc
        status = str(self.problem.status)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.p.value is None:
            raise SolverFailed(f"SCA-D.C.: the convex solve returned status {status!r}")
        out = np.zeros(self.shape[0] * self.shape[1])
        out[self.index] = np.maximum(np.asarray(self.p.value, dtype=np.float64), 0.0)
        return out.reshape(self.shape), status


def _defect(
    gains: FloatArray, power_w: FloatArray, min_rate: FloatArray, max_power_w: float
) -> str:
    """Why ``power_w`` violates a true constraint under the true order ('' if it does not)."""
    if np.any(power_w < 0.0):
        return "a power is negative"
    excess = float(np.max(power_w.sum(axis=-1))) / max_power_w - 1.0
    if excess > POWER_RTOL:
        return f"a slot exceeds P_max by {excess:.3g} (relative)"
    short = np.where(gains > 0.0, min_rate - rates_bps_hz(gains, power_w), -np.inf)
    if float(np.max(short)) > RATE_ATOL_BPS_HZ:
        return f"a group misses its minimum rate by {float(np.max(short)):.3g} bit/s/Hz"
    return ""


def _value(gains: FloatArray, power_w: FloatArray) -> float:
    return float(np.sum(rates_bps_hz(gains, power_w)))


def dc_iterates(
    gains: FloatArray, power_w: FloatArray, *, min_rate_bps_hz: FloatArray, max_power_w: float
) -> Iterator[FloatArray]:
    r"""Yield the checked iterates :math:`p^1, p^2, \dots` (W) of steps 2.2.2–2.2.4.

    When no entry of ``CLARABEL_ATTEMPTS`` gives an acceptable point the iteration
    ends, except at the first iteration from a start with slack (every
    minimum rate exceeded by :math:`\ge 5 \cdot 10^{-7}` bit/s/Hz), which
    raises :class:`~planner.errors.SolverFailed`.  From a tight start (e.g. the
    closed-form optimum) the margins cost a little sum rate, so the first
    iterate is usually rejected and the iteration ends at once.

    Raises
    ------
    InvalidProblem
        At the first ``next``: the start is infeasible.
    """
    gains = np.asarray(gains, dtype=np.float64)
    p = np.asarray(power_w, dtype=np.float64)
    min_rate = np.asarray(min_rate_bps_hz, dtype=np.float64)
    if reason := _defect(gains, p, min_rate, max_power_w):
        raise InvalidProblem("power_w", f"the start is infeasible: {reason}")
    surplus = np.where((gains > 0.0) & (min_rate > 0.0), rates_bps_hz(gains, p) - min_rate, np.inf)
    tight = float(np.min(surplus, initial=np.inf)) < 0.5 * _RATE_MARGIN_BPS_HZ
    dc, value = _DC(gains, min_rate, max_power_w), _value(gains, p)

    def defect(cand: FloatArray) -> str:
        if reason := _defect(gains, cand, min_rate, max_power_w):
            return reason
        return (
            "the sum rate decreased"
            if _value(gains, cand) < value - _VALUE_RTOL * abs(value)
            else ""
        )

    def solve(settings: Mapping[str, float]) -> tuple[FloatArray, str]:
        return dc.solve(p, settings)

    for t2 in itertools.count(1):
        attempt = first_acceptable(solve, defect)
        if attempt.found is None:
            if t2 == 1 and not tight:
                raise SolverFailed(f"SCA-D.C. iteration 1: {attempt.reason}") from attempt.cause
            return
        p = attempt.found
        value = _value(gains, p)
        yield p


def dc_power_step(
    gains: FloatArray,
    power_w: FloatArray,
    *,
    min_rate_bps_hz: FloatArray,
    max_power_w: float,
    tol_w: float = 1e-3,
    max_iterations: int = 50,
) -> DCStepResult:
    r"""Run the SCA-D.C. procedure: solve eq. ``optmiationproblempowermaingp`` until

    .. math:: \lVert p^{t_2} - p^{t_2-1} \rVert \le \varepsilon_2.

    Parameters
    ----------
    gains : (N, G) normalised gains :math:`a = \gamma_0 / L` at the fixed
        trajectory (:func:`planner.model.normalised_gains`; 0 for empty groups).
    power_w : (N, G) start :math:`p^t`, feasible under the true order of ``gains``.
    min_rate_bps_hz : (G,) minimum rates.
    max_power_w : :math:`P_{\max}` per slot.
    tol_w, max_iterations : :math:`\varepsilon_2` (Euclidean norm over all
        slots and groups, W) and the most convex solves.

    Returns
    -------
    DCStepResult
        The last accepted iterate (the start if none), the solves run (a
        failed last one included) and whether :math:`\varepsilon_2` was
        reached.  A failed iteration (see :func:`dc_iterates`) ends the step
        with ``converged=False``.  Without a present group: the input, 0 solves.

    Raises
    ------
    InvalidProblem
        Shapes disagree, or the start is infeasible.
    SolverFailed
        The first iteration fails from a start with slack.
    """
    p_in = np.array(power_w, dtype=np.float64)
    if p_in.shape != np.shape(gains) or p_in.ndim != 2:
        raise InvalidProblem("power_w", "power and gains must both have shape (N, G)")
    if not np.any(np.asarray(gains) > 0.0):
        return DCStepResult(power_w=p_in, iterations=0, converged=True)
    iterates = dc_iterates(gains, p_in, min_rate_bps_hz=min_rate_bps_hz, max_power_w=max_power_w)
    previous, done = p_in, 0
    for p in itertools.islice(iterates, max_iterations):
        done += 1
        if float(np.linalg.norm(p - previous)) <= tol_w:
            return DCStepResult(power_w=p, iterations=done, converged=True)
        previous = p
    failed = done < max_iterations  # the iterates ended early
    return DCStepResult(power_w=previous, iterations=done + failed, converged=False)
