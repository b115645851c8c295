r"""The paper's SCA-GP trajectory procedure (Algorithm 1, steps 2.1.1–2.1.9).

With the powers fixed at :math:`p^{t-1}` and the SIC sets
:math:`\mathcal O_g[n]` frozen at the input trajectory (strict ``>``, as
:func:`planner.model.interference`), iteration :math:`t_1` solves the GP of
eq. ``gptransform`` (cvxpy ``gp=True``, Clarabel) in :math:`x_q[n], y_q[n],
L_g[n], \Psi_g[n]`, :math:`n = 1..N-1` (q[N] is fixed: slot N's term is a
constant, but the speed limit covers segment N):

.. math::
    \min \prod_{n,g} \Gamma_g[n], \qquad \Gamma_g[n] = (L\Psi)^{1-\nu}
    \frac{(L^{t_1-1}\Psi^{t_1-1})^{\nu}}{L^{t_1-1}\Psi^{t_1-1} + \gamma_0 p_g}
    \quad\text{(eqs. gamma, nu, xi)},

    \frac{x_q[n]^2 + x_q[n-1]^2 + y_q[n]^2 + y_q[n-1]^2}
    {m(2x_q[n]x_q[n-1],\ 2y_q[n]y_q[n-1],\ S_{\max}^2)} \le 1
    \ \text{(cvxterms; alpha, beta, gammahat)},

    \frac{x_q[n]^2 + x_{g,u}^2 + y_q[n]^2 + y_{g,u}^2 + H^2}
    {m(2x_q[n]x_{g,u},\ 2y_q[n]y_{g,u},\ L_g[n])} \le 1
    \ \text{(appcons; eta, kappa, vartheta)},

    \Gamma_g[n] \le e^{-C^{\rm rsv}_g}\ \text{(similarcons)}, \qquad
    \gamma_0 S_g[n] L_g[n]^{-1}\Psi_g[n]^{-1} + \Psi_g[n]^{-1} \le 1\ \text{(03new)},

with :math:`S_g[n] = \sum_{j\in\mathcal O_g[n]} p_j[n]` and :math:`m(t) =
\prod_i (t_i/w_i)^{w_i}`, :math:`w_i = t_i^{t_1-1}/\sum_j t_j^{t_1-1}`, the
AM–GM monomial lower bound of :math:`\sum_i t_i`, exact at the previous
iterate.  The bounds are conservative: GP-feasible points are feasible, and
from a start with slack the frozen-order sum rate cannot drop.

Decisions
---------
* Normalised as :mod:`planner.model` (:math:`\hat h = \mu_0/L`, noise 1,
  :math:`\Psi` in units of :math:`\sigma^2`); :math:`C^{\rm rsv}` in nats
  (``min_rate_bps_hz * ln 2``); lengths in units of H, so :math:`L \ge 1`.
  :math:`L^{t_1-1}, \Psi^{t_1-1}` take their defining (tight) values at
  :math:`Q^{t_1-1}` (eq. ``optvar``, :math:`I + \sigma^2`).
* Shift: both axes are translated so that the present users, q[0], q[N] and
  the box of reachable points (:math:`N S_{\max}/2` around the midpoint of
  q[0], q[N]) lie at :math:`\ge 0.1` box extents.  The bounds are not
  shift-invariant: near 0 a term :math:`2x_q x_r` has little weight and moves
  a lot in log-space; far out the sides of (cvxterms), :math:`\approx 4c^2`
  at shift c, nearly cancel and amplify solver errors by :math:`4c^2/S_{\max}^2`.
  Measured: 0.05–0.3 extents reach the same sum rate (to 1e-7); 1 extent made
  Clarabel fail more often.
* Variables are the ratios :math:`\zeta = z/z^{t_1-1}` (the solver works near
  :math:`\log\zeta = 0`): :math:`m(t) = \sum_j t_j^{t_1-1}\prod_i
  (t_i/t_i^{t_1-1})^{w_i}`.  Built once per step with sparse ``cp.Parameter``
  exponents (``gmatmul``), DPP: ~1.4 s to compile, ~0.03 s per re-solve
  (~0.5 s per solve when rebuilt with constants); the compiled problem is
  kept (per thread, per instance) for the next outer ASM iteration.
* Margins :math:`S_{\max}^2 (1 - 10^{-5})`, :math:`C^{\rm rsv} + 10^{-7}` nats
  absorb solver tolerances; a zero minimum rate is left out (its surrogate
  :math:`\Gamma \le 1` would bind).  A solution must pass the true speed and
  frozen-order QoS constraints (tolerances of :func:`planner.evaluation.is_feasible`)
  and not lower the frozen-order sum rate (1e-9 relative), ``optimal_inaccurate``
  or not; else other Clarabel settings are tried (``CLARABEL_ATTEMPTS``).
"""

from __future__ import annotations

import itertools
import threading
import warnings
from collections import OrderedDict
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from cvxpy.atoms.affine.binary_operators import multiply
from cvxpy.atoms.affine.hstack import hstack
from cvxpy.atoms.affine.sum import sum as cvx_sum
from cvxpy.atoms.elementwise.power import power as cvx_power
from cvxpy.atoms.gmatmul import gmatmul
from numpy.typing import NDArray

from planner.errors import InvalidProblem, SolverFailed
from planner.evaluation import RATE_ATOL_BPS_HZ
from planner.model import BoolArray, FloatArray, normalised_gains, segment_lengths
from planner.paper._dc import first_acceptable
from planner.problem import DISTANCE_RTOL

IntArray = NDArray[np.intp]

_SHIFT_MARGIN = 0.1
_SPEED_MARGIN = 1e-5  # relative, on S_max^2
_RATE_MARGIN_NATS = 1e-7
_VALUE_RTOL = 1e-9  # no iterate may lower the frozen-order sum rate by more (relative)
#: (03new) coefficient of a group that hears no interference: log-space -690, no effect.
_NO_INTERFERENCE = 1e-300
#: Compiled GPs kept per thread: the outer ASM iterations of one instance share one.
_CACHE_SIZE = 2
_cache = threading.local()


@dataclass(frozen=True)
class GPStepResult:
    """Outcome of :func:`gp_trajectory_step`."""

    breaking_points_m: FloatArray  # (N+1, 2); rows 0 and N unchanged
    iterations: int  # GP iterations performed (t1)
    converged: bool  # eps1 reached before max_iterations


class _Checker:
    """The true speed limit and the frozen-order, fixed-power rates (SI units)."""

    def __init__(
        self,
        q: FloatArray,
        power_w: FloatArray,
        users_m: FloatArray,
        present: BoolArray,
        *,
        altitude_m: float,
        gamma0: float,
        max_step_m: float,
        min_rate_bps_hz: FloatArray,
    ) -> None:
        self.power_w, self.users_m, self.present = power_w, users_m, present
        self.altitude_m, self.gamma0, self.max_step_m = altitude_m, gamma0, max_step_m
        self.min_rate_bps_hz = min_rate_bps_hz
        gains = normalised_gains(q[1:], users_m, present, altitude_m, gamma0)
        stronger = (gains[:, None, :] > gains[:, :, None]).astype(np.float64)  # frozen at q
        self.interf_w: FloatArray = np.einsum("ngj,nj->ng", stronger, power_w)  # S_g[n]

    def rates(self, q: FloatArray) -> FloatArray:
        a = normalised_gains(q[1:], self.users_m, self.present, self.altitude_m, self.gamma0)
        return np.log2(1.0 + self.power_w * a / (a * self.interf_w + 1.0))

    def value(self, q: FloatArray) -> float:
        """Frozen-order sum rate of slots 1..N-1 (slot N does not depend on the variables)."""
        return float(np.sum(self.rates(q)[:-1]))

    def excess(self, q: FloatArray) -> tuple[float, float]:
        """The largest relative excess of a segment over S_max and QoS shortfall (bit/s/Hz)."""
        speed = float(np.max(segment_lengths(q))) / self.max_step_m - 1.0
        binding = (self.present & (self.min_rate_bps_hz > 0.0))[:-1]
        short = (self.min_rate_bps_hz - self.rates(q))[:-1][binding]
        return speed, float(np.max(short, initial=-np.inf))

    def defect(self, q: FloatArray) -> str:
        """Why ``q`` violates a true constraint ('' if it does not)."""
        speed, short = self.excess(q)
        if speed > DISTANCE_RTOL:
            return f"a segment exceeds S_max by {speed:.3g} (relative)"
        if short > RATE_ATOL_BPS_HZ:
            return f"a group misses its minimum rate by {short:.3g} bit/s/Hz"
        return ""


class _GP:
    """The GP of one step in the ratio variables, built once and re-solved."""

    def __init__(self, check: _Checker, q_m: FloatArray, offset_m: float) -> None:
        unit, k = check.altitude_m, check.present.shape[0] - 1
        q_u, users_u = (q_m + offset_m) / unit, (check.users_m + offset_m) / unit
        min_rate_nats = check.min_rate_bps_hz * np.log(2.0)
        self.k, self.gamma0_u = k, check.gamma0 / unit**2
        self.s2 = (check.max_step_m / unit) ** 2 * (1.0 - _SPEED_MARGIN)
        self.pairs = np.argwhere(check.present[:k])  # (M, 2): slot row n-1, group g
        m, pr, pg = len(self.pairs), self.pairs[:, 0], self.pairs[:, 1]
        self.users = users_u[pr, pg]
        self.rebind(check)
        # (appcons) rows: the distinct users (padding repeats one) of each pair.
        same = np.all(self.users[:, :, None, :] == self.users[:, None, :, :], axis=-1)
        self.r_m, r_u = np.nonzero(~np.any(np.triu(same, k=1), axis=-2))
        self.r_k, self.r_xy = pr[self.r_m], self.users[self.r_m, r_u]
        n_r, nz = len(self.r_m), 2 * k + 2 * m
        ycol, lcol, pcol = k + np.arange(k), 2 * k + np.arange(m), 2 * k + m + np.arange(m)
        self.zeta = zeta = cp.Variable(nz, pos=True)
        self.x0, self.y0 = cp.Parameter(k, pos=True), cp.Parameter(k, pos=True)
        x, y = multiply(self.x0, zeta[:k]), multiply(self.y0, zeta[k : 2 * k])
        lz, pz = zeta[lcol], zeta[pcol]
        self.patterns: dict[int, tuple[IntArray, IntArray]] = {}

        def exponents(rows: IntArray, cols: IntArray) -> cp.Parameter:
            param = cp.Parameter((int(rows.max()) + 1, nz), sparsity=(rows, cols))
            self.patterns[id(param)] = (rows, cols)
            return param

        # (cvxterms), segment s from q[s] to q[s+1]; q[0] and q[N] are constants.
        seg = np.arange(k + 1)
        self.tail, self.head = seg >= 1, seg <= k - 1
        st, sh = seg[self.tail], seg[self.head]
        cols = np.concatenate([st - 1, sh, ycol[st - 1], ycol[sh]])
        self.e_sp = exponents(np.concatenate([st, sh, st, sh]), cols)
        self.inv_d_sp = cp.Parameter(k + 1, pos=True)
        xf, yf = hstack([q_u[:1, 0], x, q_u[-1:, 0]]), hstack([q_u[:1, 1], y, q_u[-1:, 1]])
        num = cvx_power(xf[1:], 2) + cvx_power(xf[:-1], 2)
        num = num + cvx_power(yf[1:], 2) + cvx_power(yf[:-1], 2)
        cons = [multiply(num, multiply(self.inv_d_sp, gmatmul(self.e_sp, zeta))) <= 1.0]
        # (appcons)
        cols = np.concatenate([self.r_k, ycol[self.r_k], lcol[self.r_m]])
        self.e_app = exponents(np.tile(np.arange(n_r), 3), cols)
        self.inv_d_app = cp.Parameter(n_r, pos=True)
        const = np.sum(self.r_xy**2, axis=-1) + 1.0
        num = cvx_power(x[self.r_k], 2) + cvx_power(y[self.r_k], 2) + const
        cons.append(multiply(num, multiply(self.inv_d_app, gmatmul(self.e_app, zeta))) <= 1.0)
        # (gamma) = Gamma^{t1-1} (zeta_L zeta_Psi)^(1 - nu); (similarcons) where C > 0.
        self.e_gam = exponents(np.tile(np.arange(m), 2), np.concatenate([lcol, pcol]))
        self.gam0 = cp.Parameter(m, pos=True)
        qos = np.flatnonzero(min_rate_nats[pg] > 0.0)
        if qos.size:
            bound = np.exp(-min_rate_nats[pg[qos]] - _RATE_MARGIN_NATS)
            cons.append(multiply(self.gam0, gmatmul(self.e_gam, zeta))[qos] <= bound)
        # (03new), relative to L^{t1-1} Psi^{t1-1}.  Every pair gets the interference
        # term (a group with none gets a negligible coefficient) so that the compiled
        # problem serves every outer iteration, whatever the SIC order.
        self.inv_psi0 = cp.Parameter(m, pos=True)
        noise = multiply(self.inv_psi0, cvx_power(pz, -1))  # sigma^2 / Psi
        self.s_lp = cp.Parameter(m, pos=True)
        inv_lp = multiply(cvx_power(lz, -1), cvx_power(pz, -1))
        cons.append(multiply(self.s_lp, inv_lp) + noise <= 1.0)
        self.e_obj = exponents(np.zeros(2 * m, dtype=np.intp), np.concatenate([lcol, pcol]))
        self.problem = cp.Problem(cp.Minimize(cvx_sum(gmatmul(self.e_obj, zeta))), cons)

    def rebind(self, check: _Checker) -> None:
        """Take the powers and the frozen interference of a new step (same instance)."""
        pr, pg = self.pairs[:, 0], self.pairs[:, 1]
        self.power, self.interf = check.power_w[pr, pg], check.interf_w[pr, pg]

    def _assign(self, param: cp.Parameter, values: FloatArray) -> None:
        param.value_sparse = sp.coo_array((values, self.patterns[id(param)]), shape=param.shape)

    def set_point(self, q: FloatArray) -> None:
        """Expand every bound at ``q`` (shifted, scaled): steps 2.1.3–2.1.5."""
        k, x, y = self.k, q[:, 0], q[:, 1]
        self.x0.value, self.y0.value = x[1 : k + 1], y[1 : k + 1]
        a, b = 2.0 * x[:-1] * x[1:], 2.0 * y[:-1] * y[1:]
        d0 = a + b + self.s2
        alpha, beta, t, h = a / d0, b / d0, self.tail, self.head  # eqs. alpha, beta
        self.inv_d_sp.value = 1.0 / d0
        self._assign(self.e_sp, -np.concatenate([alpha[t], alpha[h], beta[t], beta[h]]))
        diff = self.users - q[1 : k + 1][self.pairs[:, 0], None, :]
        l0 = 1.0 + np.max(np.sum(diff**2, axis=-1), axis=-1)  # eq. optvar
        psi0 = 1.0 + self.gamma0_u * self.interf / l0  # I + sigma^2
        a = 2.0 * x[1 : k + 1][self.r_k] * self.r_xy[:, 0]
        b = 2.0 * y[1 : k + 1][self.r_k] * self.r_xy[:, 1]
        d0 = a + b + l0[self.r_m]
        self.inv_d_app.value = 1.0 / d0
        self._assign(self.e_app, -np.concatenate([a, b, l0[self.r_m]]) / np.tile(d0, 3))
        lp = l0 * psi0
        nu = lp / (lp + self.gamma0_u * self.power)  # eq. nu; xi = 1 - nu
        self.gam0.value = nu
        self._assign(self.e_gam, np.tile(1.0 - nu, 2))
        self._assign(self.e_obj, np.tile(1.0 - nu, 2))
        self.inv_psi0.value = 1.0 / psi0
        self.s_lp.value = np.maximum(self.gamma0_u * self.interf / lp, _NO_INTERFERENCE)

    def solve(self, q: FloatArray, settings: Mapping[str, float]) -> tuple[FloatArray, str]:
        """Step 2.1.6 expanded at ``q``: the new (shifted, scaled) trajectory and the status."""
        self.set_point(q)
        try:
            with warnings.catch_warnings():
                # gmatmul reads its sparse exponents densely when cvxpy evaluates values,
                # and an inaccurate status is handled by the caller.
                warnings.simplefilter("ignore", RuntimeWarning)
                warnings.filterwarnings("ignore", "Solution may be inaccurate", UserWarning)
                # No warm start: re-using Clarabel's solver object gave more failed solves.
                self.problem.solve(  # type: ignore[no-untyped-call]
                    gp=True, solver=cp.CLARABEL, warm_start=False, **settings
                )
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:
            raise SolverFailed(f"SCA-GP: the GP solve raised: {exc}") from exc
        status = str(self.problem.status)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.zeta.value is None:
            raise SolverFailed(f"SCA-GP: the GP returned status {status!r}")
        ratio = np.asarray(self.zeta.value, dtype=np.float64)
        out = q.copy()
        out[1 : self.k + 1, 0] *= ratio[: self.k]
        out[1 : self.k + 1, 1] *= ratio[self.k : 2 * self.k]
        return out, status


def _compiled(check: _Checker, q_m: FloatArray, offset_m: float) -> _GP:
    """The GP of this instance, compiled once (about 1.4 s) and rebound to the new powers.

    Everything but the powers and the frozen interference is the same at every
    outer ASM iteration of one instance: users, end points, minimum rates, shift.
    """
    key = (
        check.users_m.tobytes(),
        check.present.tobytes(),
        q_m[[0, -1]].tobytes(),
        np.asarray(check.min_rate_bps_hz).tobytes(),
        check.altitude_m,
        check.gamma0,
        check.max_step_m,
        offset_m,
    )
    store: OrderedDict[tuple[object, ...], _GP] = getattr(_cache, "store", None) or OrderedDict()
    _cache.store = store
    if key in store:
        store.move_to_end(key)
        store[key].rebind(check)
        return store[key]
    gp = _GP(check, q_m, offset_m)
    store[key] = gp
    while len(store) > _CACHE_SIZE:
        store.popitem(last=False)
    return gp


def gp_iterates(
    breaking_points_m: FloatArray,
    power_w: FloatArray,
    users_m: FloatArray,
    present: BoolArray,
    *,
    altitude_m: float,
    gamma0: float,
    max_step_m: float,
    min_rate_bps_hz: FloatArray,
) -> Iterator[FloatArray]:
    r"""Yield the checked iterates :math:`Q^1, Q^2, \dots` (m) of steps 2.1.2–2.1.7.

    Needs N >= 2 and a powered group in slots 1..N-1.  When no entry of
    ``CLARABEL_ATTEMPTS`` gives an acceptable point the iteration ends; at the first
    iteration from a start with slack it raises :class:`~planner.errors.SolverFailed`
    instead.  A *tight* start (under half a margin of slack: e.g. the closed-form
    power, or :math:`\lVert q[N]-q[0]\rVert = N S_{\max}`) lies outside the
    margined GP, whose solves then fail or cost some sum rate (measured: up to
    2e-5 relative) and are rejected: the iteration usually ends at once.

    Raises
    ------
    InvalidProblem
        At the first ``next``: the start violates the speed limit or a minimum rate.
    """
    q_in = np.array(breaking_points_m, dtype=np.float64)
    power = np.asarray(power_w, dtype=np.float64)
    model = {"altitude_m": altitude_m, "gamma0": gamma0, "max_step_m": max_step_m}
    min_rate = np.asarray(min_rate_bps_hz, dtype=np.float64)
    check = _Checker(q_in, power, users_m, present, min_rate_bps_hz=min_rate, **model)
    if reason := check.defect(q_in):
        raise InvalidProblem("breaking_points_m", f"the start is infeasible: {reason}")
    speed, short = check.excess(q_in)  # tight: less than half a margin of slack
    tight = 2.0 * speed > -0.5 * _SPEED_MARGIN or -short * np.log(2.0) < 0.5 * _RATE_MARGIN_NATS
    # The shift of the module docstring (m, both axes).
    ends = q_in[[0, -1]]
    mid, reach = ends.mean(axis=0), 0.5 * present.shape[0] * max_step_m
    pts = np.concatenate([users_m[present].reshape(-1, 2), ends, [mid - reach, mid + reach]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    offset = _SHIFT_MARGIN * float(np.max(hi - lo)) - float(np.min(lo))
    gp, unit = _compiled(check, q_in, offset), altitude_m
    q_u, value = (q_in + offset) / unit, check.value(q_in)

    def solve(settings: Mapping[str, float]) -> tuple[tuple[FloatArray, FloatArray], str]:
        cand_u, status = gp.solve(q_u, settings)
        cand = cand_u * unit - offset  # back in metres, end points exact
        cand[[0, -1]] = q_in[[0, -1]]
        return (cand_u, cand), status

    def defect(pair: tuple[FloatArray, FloatArray]) -> str:
        if reason := check.defect(pair[1]):
            return reason
        return (
            "the sum rate decreased"
            if check.value(pair[1]) < value - _VALUE_RTOL * abs(value)
            else ""
        )

    for t1 in itertools.count(1):
        attempt = first_acceptable(solve, defect)
        if attempt.found is None:
            if t1 == 1 and not tight:
                raise SolverFailed(f"SCA-GP iteration 1: {attempt.reason}") from attempt.cause
            return
        q_u, cand = attempt.found
        value = check.value(cand)
        yield cand


def gp_trajectory_step(
    breaking_points_m: FloatArray,
    power_w: FloatArray,
    users_m: FloatArray,
    present: BoolArray,
    *,
    altitude_m: float,
    gamma0: float,
    max_step_m: float,
    min_rate_bps_hz: FloatArray,
    tol_m: float = 1e-2,
    max_iterations: int = 30,
) -> GPStepResult:
    r"""Iterate the GP until :math:`\lVert Q^{t_1} - Q^{t_1-1} \rVert \le \varepsilon_1`.

    Parameters
    ----------
    breaking_points_m, power_w : (N+1, 2) start :math:`Q^t` and (N, G) fixed
        powers :math:`p^{t-1}`, feasible together.
    users_m, present : (N, G, U, 2) users (padded as in :mod:`planner.model`), (N, G) mask.
    altitude_m, gamma0, max_step_m, min_rate_bps_hz : H, :math:`\mu_0/\sigma^2`,
        :math:`S_{\max}` and the (G,) minimum rates.
    tol_m, max_iterations : :math:`\varepsilon_1` (Euclidean norm of the stacked
        breaking points, m) and the most GP iterations.

    Returns
    -------
    GPStepResult
        The last accepted iterate (the start if none), the iterations run (a
        failed one included; it ends the step, see :func:`gp_iterates`) and
        whether :math:`\varepsilon_1` was reached.  With N = 1 or no powered
        group in slots 1..N-1: the input after 0 iterations.

    Raises
    ------
    InvalidProblem
        Shapes disagree, or the start is infeasible.
    SolverFailed
        The first iteration fails from a start with slack.
    """
    q_in = np.array(breaking_points_m, dtype=np.float64)
    power = np.asarray(power_w, dtype=np.float64)
    n_slots = present.shape[0]
    if q_in.shape != (n_slots + 1, 2) or power.shape != present.shape:
        raise InvalidProblem("breaking_points_m", "trajectory, power and present shapes disagree")
    if n_slots < 2 or not np.any(power[:-1][present[:-1]] > 0.0):
        return GPStepResult(breaking_points_m=q_in, iterations=0, converged=True)
    model = {"altitude_m": altitude_m, "gamma0": gamma0, "max_step_m": max_step_m}
    iterates = gp_iterates(q_in, power, users_m, present, min_rate_bps_hz=min_rate_bps_hz, **model)
    previous, done = q_in, 0
    for q in itertools.islice(iterates, max_iterations):
        done += 1
        if float(np.linalg.norm(q - previous)) <= tol_m:
            return GPStepResult(breaking_points_m=q, iterations=done, converged=True)
        previous = q
    failed = done < max_iterations  # the iterates ended early
    return GPStepResult(breaking_points_m=previous, iterations=done + failed, converged=False)
