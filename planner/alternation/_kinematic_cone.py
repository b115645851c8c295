r"""Issue 21: the kinematic limits as conic rows of the ``asm`` trajectory step.

The step's variables are the moves :math:`x` of :math:`q[1..N-1]` (units of
``scale``); these rows add the breaking points' velocities :math:`y = v / V_{\max}`
(``2(N+1)`` variables) and the hull cones of :mod:`planner.kinematics.spline`, linear in
:math:`(x, y)`: with :math:`\Delta_i = q^0[i+1] - q^0[i] + scale\,(x_{i+1} - x_i)`,

.. math:: \lVert y_i \rVert \le 1, \quad
          \lVert 3\Delta_i / (V\tau) - y_i - y_{i+1} \rVert \le 1, \quad
          \lVert 6\Delta_i/(V\tau) - 4 y_i - 2 y_{i+1} \rVert \le A\tau/V, \quad
          \lVert -6\Delta_i/(V\tau) + 2 y_i + 4 y_{i+1} \rVert \le A\tau/V,

with J also :math:`\lVert -12\Delta_i/(V\tau) + 6 y_i + 6 y_{i+1}\rVert \le J\tau^2/V` and
the acceleration's continuity at every breaking point (zero at both ends); the start
(and a fixed end) velocity are equalities.  Every solution's path is therefore that of
a trajectory within V, A and J at every instant; the velocities themselves are
recomputed afterwards (:func:`planner.kinematics.fit.fit`).
"""

from __future__ import annotations

import functools
from contextvars import ContextVar
from dataclasses import dataclass

import clarabel
import numpy as np
from scipy import sparse

from planner.model import FloatArray

_SHRINK = 1.0 - 1e-6
#: Issue 21: where the kinematic trajectory steps leave their solution's path and velocities
#: (``(q, v)`` pairs, SI units) when the caller sets a list (``planner.kinematic_plan``: the
#: velocities of the path reached need no refit then).  A context variable: plans in
#: several threads or tasks each see their own.
STEP_VELOCITIES: ContextVar[list[tuple[FloatArray, FloatArray]] | None] = ContextVar(
    "kinematic_step_velocities", default=None
)
_SOC3 = clarabel.SecondOrderConeT(3)
# (coefficient of Delta / (V tau), of y_i, of y_{i+1}).
_A0 = (6.0, -4.0, -2.0)
_A1 = (-6.0, 2.0, 4.0)
_VM = (3.0, -1.0, -1.0)
_JERK = (-12.0, 6.0, 6.0)


@dataclass(frozen=True)
class KinematicCone:
    """What the trajectory step needs to keep the kinematics."""

    max_speed_mps: float
    max_accel_mps2: float
    max_jerk_mps3: float | None
    tau: float
    start_velocity_mps: FloatArray
    end_velocity_mps: FloatArray | None


def _quantity(
    coef: tuple[float, float, float], q0: FloatArray, k: float, unit: float, n_before: int
) -> tuple[sparse.coo_matrix, FloatArray]:
    """Rows ``2i + c`` of slot i's quantity as ``M z + m`` (z = (x, L..., y))."""
    n_slots = len(q0) - 1
    dq, c0, c1 = coef
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []

    def put(r: int, col: int, val: float) -> None:
        rows.append(r)
        cols.append(col)
        vals.append(val)

    for i in range(n_slots):
        for c in range(2):
            r = 2 * i + c
            if i + 1 <= n_slots - 1:  # x of q[i+1]
                put(r, 2 * i + c, dq * k)
            if i >= 1:  # x of q[i]
                put(r, 2 * (i - 1) + c, -dq * k)
            put(r, n_before + 2 * i + c, c0)
            put(r, n_before + 2 * (i + 1) + c, c1)
    width = n_before + 2 * (n_slots + 1)
    m = sparse.coo_matrix((vals, (rows, cols)), shape=(2 * n_slots, width))
    const = dq * (np.diff(q0, axis=0) / unit).ravel()
    return m, const


def _soc(
    m: sparse.coo_matrix, const: FloatArray, bound: float
) -> tuple[sparse.coo_matrix, FloatArray, int]:
    """``||M z + m|| <= bound`` per row pair, as ``b - A z`` in SOC(3)."""
    count = m.shape[0] // 2
    rows = 3 * (m.row // 2) + 1 + m.row % 2
    a = sparse.coo_matrix((-m.data, (rows, m.col)), shape=(3 * count, m.shape[1]))
    b = np.zeros(3 * count)
    b[0::3] = bound
    b[1::3], b[2::3] = const[0::2], const[1::2]
    return a, b, count


@dataclass(frozen=True)
class _Block:
    """A block of rows as coordinates (what ``_socp._stack_csc`` reads of a coo matrix)."""

    row: np.ndarray
    col: np.ndarray
    data: np.ndarray
    shape: tuple[int, int]


@dataclass(frozen=True)
class _Template:
    row: np.ndarray
    col: np.ndarray
    data_k: np.ndarray  # the entries are data_k * k + data_1
    data_1: np.ndarray
    shape: tuple[int, int]
    cones: list[object]


@functools.lru_cache(maxsize=128)
def _template(n_slots: int, has_jerk: bool, end_fixed: bool, n_before: int) -> _Template:
    """The rows' pattern for a horizon and options: built twice (k = 1, 2) by
    :func:`_build`, the entries are affine in k (the moves' scale over V tau)."""
    spec = KinematicCone(
        1.0, 1.0, 1.0 if has_jerk else None, 1.0, np.zeros(2), np.zeros(2) if end_fixed else None
    )
    q0 = np.zeros((n_slots + 1, 2))
    mats = []
    for k in (1.0, 2.0):
        blocks, _, cones = _build(q0, spec, k, n_before)
        mats.append(sparse.vstack(blocks).tocsr())
    one, two = mats[0].tocoo(), mats[1].tocoo()
    assert np.array_equal(one.row, two.row) and np.array_equal(one.col, two.col)
    return _Template(
        one.row, one.col, two.data - one.data, 2 * one.data - two.data, one.shape, cones
    )


def kinematic_rows(
    q0: FloatArray, spec: KinematicCone, scale: float, n_before: int
) -> tuple[int, list[_Block], list[FloatArray], list[object]]:
    """The velocities' variables and the kinematic rows (see module docstring).

    Returns the number of new variables (``2(N+1)``), the row blocks (width
    ``n_before + 2(N+1)``), their right-hand sides and cones (equalities first).
    The pattern is built once per horizon and options (:func:`_template`)."""
    n_slots = len(q0) - 1
    tpl = _template(
        n_slots, spec.max_jerk_mps3 is not None, spec.end_velocity_mps is not None, n_before
    )
    k = scale / (spec.max_speed_mps * spec.tau)
    block = _Block(tpl.row, tpl.col, tpl.data_k * k + tpl.data_1, tpl.shape)
    _, _, rhs, _ = _rhs_only(q0, spec)
    return 2 * (n_slots + 1), [block], [np.concatenate(rhs)], tpl.cones


def _rhs_only(q0: FloatArray, spec: KinematicCone) -> tuple[None, None, list[FloatArray], None]:
    """The right-hand sides of :func:`_build`'s rows, in its order (numpy only)."""
    n_slots = len(q0) - 1
    unit = spec.max_speed_mps * spec.tau
    speed = spec.max_speed_mps
    d = (np.diff(q0, axis=0) / unit).ravel()
    a0c, a1c, vmc = _A0[0] * d, _A1[0] * d, _VM[0] * d
    rhs = [np.asarray(spec.start_velocity_mps, dtype=np.float64) / speed]
    if spec.end_velocity_mps is not None:
        rhs.append(np.asarray(spec.end_velocity_mps, dtype=np.float64) / speed)
    if spec.max_jerk_mps3 is not None:
        if n_slots > 1:
            rhs.append(-(a1c[:-2] - a0c[2:]))
        rhs.append(-a0c[:2])
        if spec.end_velocity_mps is not None:
            rhs.append(-a1c[-2:])
    n_free = n_slots - 1 + (0 if spec.end_velocity_mps is not None else 1)
    accel = spec.max_accel_mps2 * spec.tau / speed * _SHRINK

    def soc(const: FloatArray, bound: float) -> FloatArray:
        b = np.zeros(3 * (len(const) // 2))
        b[0::3], b[1::3], b[2::3] = bound, const[0::2], const[1::2]
        return b

    if n_free:
        rhs.append(soc(np.zeros(2 * n_free), _SHRINK))
    rhs += [soc(vmc, _SHRINK), soc(a0c, accel), soc(a1c, accel)]
    if spec.max_jerk_mps3 is not None:
        jbound = spec.max_jerk_mps3 * spec.tau**2 / speed * _SHRINK
        rhs.append(soc(_JERK[0] * d, jbound))
    return None, None, rhs, None


def _build(
    q0: FloatArray, spec: KinematicCone, k: float, n_before: int
) -> tuple[list[sparse.coo_matrix], list[FloatArray], list[object]]:
    """The rows, right-hand sides and cones with scipy (the template's reference)."""
    n_slots = len(q0) - 1
    n_new = 2 * (n_slots + 1)
    width = n_before + n_new
    unit = spec.max_speed_mps * spec.tau
    speed = spec.max_speed_mps
    blocks: list[sparse.coo_matrix] = []
    rhs: list[FloatArray] = []
    cones: list[object] = []

    # Equalities: A z = b (Clarabel's zero cone: b - A z = 0).
    eq_rows: list[sparse.coo_matrix] = []
    eq_rhs: list[FloatArray] = []
    fixed = [(0, spec.start_velocity_mps)]
    if spec.end_velocity_mps is not None:
        fixed.append((n_slots, spec.end_velocity_mps))
    for point, vel in fixed:
        cols = n_before + 2 * point + np.arange(2)
        eq_rows.append(sparse.coo_matrix((np.ones(2), (np.arange(2), cols)), shape=(2, width)))
        eq_rhs.append(np.asarray(vel, dtype=np.float64) / speed)
    a0, a0c = _quantity(_A0, q0, k, unit, n_before)
    a1, a1c = _quantity(_A1, q0, k, unit, n_before)
    if spec.max_jerk_mps3 is not None:
        a0r, a1r = a0.tocsr(), a1.tocsr()
        if n_slots > 1:
            eq_rows.append((a1r[:-2] - a0r[2:]).tocoo())
            eq_rhs.append(-(a1c[:-2] - a0c[2:]))
        eq_rows.append(a0r[:2].tocoo())
        eq_rhs.append(-a0c[:2])
        if spec.end_velocity_mps is not None:
            eq_rows.append(a1r[-2:].tocoo())
            eq_rhs.append(-a1c[-2:])
    eq = sparse.vstack(eq_rows).tocoo()
    blocks.append(eq)
    rhs.append(np.concatenate(eq_rhs))
    cones.append(clarabel.ZeroConeT(eq.shape[0]))

    free = list(range(1, n_slots)) + ([] if spec.end_velocity_mps is not None else [n_slots])
    accel = spec.max_accel_mps2 * spec.tau / speed * _SHRINK
    socs = []
    if free:
        cols = np.array([n_before + 2 * p + c for p in free for c in range(2)])
        sel = sparse.coo_matrix(
            (np.ones(len(cols)), (np.arange(len(cols)), cols)), shape=(len(cols), width)
        )
        socs.append(_soc(sel, np.zeros(len(cols)), _SHRINK))
    vm, vmc = _quantity(_VM, q0, k, unit, n_before)
    socs.append(_soc(vm, vmc, _SHRINK))
    socs.append(_soc(a0, a0c, accel))
    socs.append(_soc(a1, a1c, accel))
    if spec.max_jerk_mps3 is not None:
        jm, jc = _quantity(_JERK, q0, k, unit, n_before)
        socs.append(_soc(jm, jc, spec.max_jerk_mps3 * spec.tau**2 / speed * _SHRINK))
    for a, b, count in socs:
        blocks.append(a)
        rhs.append(b)
        cones.extend([_SOC3] * count)
    return blocks, rhs, cones
