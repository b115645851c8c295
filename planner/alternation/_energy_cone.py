r"""Issue 12: the energy budget as conic rows of the ``asm`` trajectory step.

The budget :math:`\sum_n \tau P(V_n) \le E` is written as in the SCA of
Zeng, Xu, Zhang (TWC 2019, Section III): with speeds normalised by the hover
induced velocity :math:`v_0` (:math:`\nu_n = V_n / v_0`), per slot

.. math:: \nu_n v_0 \tau \ge \lVert q[n] - q[n-1] \rVert, \quad
          t_n \ge \nu_n^2, \quad w_n \ge \nu_n^3, \quad z_n \ge 1 / y_n^2, \\
          z_n \le 2 y^0_n y_n - (y^0_n)^2 + \frac{2 \Delta q^{0\top}_n \Delta q_n
                 - \lVert \Delta q^0_n \rVert^2}{\tau^2 v_0^2}, \\
          \tau \sum_n \Big[P_0\big(1 + 3 v_0^2 t_n / U_{tip}^2\big) + P_i y_n
                 + \tfrac12 d_0 \rho s A\, v_0^3 w_n\Big] \le E.

The blade-profile and parasite terms are convex and increasing in the speed,
so the upper bound :math:`\nu_n` of the speed may stand in for it.  The
induced term :math:`P_i y` with the slack :math:`y \ge 0`,
:math:`y^2 + V^2 / v_0^2 \ge 1 / y^2` is the paper's: its left side is
convex in :math:`(y, \Delta q)`, so its tangent at the current iterate
under-estimates it and the linearised constraint is a convex *restriction*
(every solution keeps the true budget), tight at the current iterate, which
is therefore feasible.  The cones are Clarabel power cones
:math:`x^\alpha y^{1-\alpha} \ge |z|`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import clarabel
import numpy as np

from planner.energy import Propulsion
from planner.model import FloatArray

if TYPE_CHECKING:  # scipy loads with the first budget row (issue 22: 0.1-0.4 s per process)
    from scipy import sparse

#: The budget inside the cone programme, relative: solver tolerances never exceed the true one.
_BUDGET_SHRINK = 1.0 - 1e-7


@dataclass(frozen=True)
class EnergyBudget:
    """What the trajectory step needs to keep the budget."""

    propulsion: Propulsion
    slot_duration_s: float
    budget_j: float


def energy_rows(
    q0: FloatArray, energy: EnergyBudget, scale: float, n_before: int
) -> tuple[int, list[sparse.coo_matrix], list[FloatArray], list[object]]:
    """The budget's variables and rows (see module docstring).

    ``q0`` is the current ``q[0..N]``; the moves of ``q[1..N-1]``, in units of
    ``scale``, are the first ``2(N-1)`` variables; ``n_before`` variables come
    before the ``5N`` new ones (``nu, t, w, y, z``).  Returns the number of new
    variables and the row blocks (of width ``n_before + 5N``), right-hand sides
    and cones.
    """
    p = energy.propulsion
    tau = energy.slot_duration_s
    v0 = p.hover_induced_velocity_mps
    n = len(q0) - 1
    n_new = 5 * n
    width = n_before + n_new
    col_nu, col_t, col_w, col_y, col_z = (n_before + k * n + np.arange(n) for k in range(5))
    seg = np.arange(n)
    head = seg < n - 1  # q[k+1] moves
    tail = seg > 0  # q[k] moves
    delta0 = np.diff(q0, axis=0)  # (N, 2)
    speed0 = np.linalg.norm(delta0, axis=1) / tau
    x = speed0**2 / (2.0 * v0**2)
    y0 = np.sqrt(1.0 / (np.sqrt(1.0 + x * x) + x))

    blocks: list[sparse.coo_matrix] = []
    rhs: list[FloatArray] = []
    cones: list[object] = []

    # Speed epigraphs: ||dq|| <= nu v0 tau, rows [nu v0 tau, dq] / scale in SOC(3).
    rows, cols, vals = [3 * seg], [col_nu], [np.full(n, -v0 * tau / scale)]
    for axis in (0, 1):
        row = 3 * seg + 1 + axis
        rows += [row[head], row[tail]]
        cols += [2 * seg[head] + axis, 2 * (seg[tail] - 1) + axis]
        vals += [-np.ones(int(head.sum())), np.ones(int(tail.sum()))]
    blocks.append(_coo(rows, cols, vals, 3 * n, width))
    b = np.zeros(3 * n)
    b[1::3], b[2::3] = delta0[:, 0] / scale, delta0[:, 1] / scale
    rhs.append(b)
    cones.extend(clarabel.SecondOrderConeT(3) for _ in range(n))

    # t >= nu^2 and w >= nu^3: (t, 1, nu) in P(1/2), (w, 1, nu) in P(1/3).
    for col, alpha in ((col_t, 0.5), (col_w, 1.0 / 3.0)):
        blocks.append(
            _coo([3 * seg, 3 * seg + 2], [col, col_nu], [-np.ones(n), -np.ones(n)], 3 * n, width)
        )
        b = np.zeros(3 * n)
        b[1::3] = 1.0
        rhs.append(b)
        cones.extend(clarabel.PowerConeT(alpha) for _ in range(n))

    # z >= 1 / y^2: (y, z, 1) in P(2/3).
    blocks.append(
        _coo([3 * seg, 3 * seg + 1], [col_y, col_z], [-np.ones(n), -np.ones(n)], 3 * n, width)
    )
    b = np.zeros(3 * n)
    b[2::3] = 1.0
    rhs.append(b)
    cones.extend(clarabel.PowerConeT(2.0 / 3.0) for _ in range(n))

    # The linearised induced-power constraint, one row per slot (nonnegative cone).
    k2 = 2.0 * scale / (tau**2 * v0**2)
    rows, cols, vals = [seg, seg], [col_z, col_y], [np.ones(n), -2.0 * y0]
    for axis in (0, 1):
        rows += [seg[head], seg[tail]]
        cols += [2 * seg[head] + axis, 2 * (seg[tail] - 1) + axis]
        vals += [-k2 * delta0[head, axis], k2 * delta0[tail, axis]]
    blocks.append(_coo(rows, cols, vals, n, width))
    rhs.append(-(y0**2) + np.einsum("nk,nk->n", delta0, delta0) / (tau**2 * v0**2))
    cones.append(clarabel.NonnegativeConeT(n))

    # The budget, divided by itself; never below the current energy (the start stays feasible).
    current = float(np.sum(p.power_w(speed0))) * tau
    budget = max(energy.budget_j * _BUDGET_SHRINK, current)
    coef = np.concatenate(
        [
            np.full(n, tau * 3.0 * p.blade_profile_power_w * v0**2 / p.tip_speed_mps**2),
            np.full(n, tau * p.parasite_coefficient * v0**3),
            np.full(n, tau * p.induced_power_w),
        ]
    )
    blocks.append(
        _coo(
            [np.zeros(3 * n, dtype=np.intp)],
            [np.concatenate([col_t, col_w, col_y])],
            [coef / budget],
            1,
            width,
        )
    )
    rhs.append(np.array([(budget - n * tau * p.blade_profile_power_w) / budget]))
    cones.append(clarabel.NonnegativeConeT(1))
    return n_new, blocks, rhs, cones


def _coo(
    rows: list[np.ndarray], cols: list[np.ndarray], vals: list[np.ndarray], n_rows: int, width: int
) -> sparse.coo_matrix:
    from scipy import sparse

    return sparse.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_rows, width)
    )
