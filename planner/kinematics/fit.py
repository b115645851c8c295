r"""The kinematically feasible trajectory nearest to given breaking points (one SOCP).

Variables are the breaking points and their velocities :math:`(q[0..N], v[0..N])`,
scaled to :math:`q / (V\tau)` and :math:`v / V` (data of order one).  The
programme

.. math:: \min \sum_n w_n \lVert q[n] - t[n] \rVert^2
          + \lambda \sum_{\text{slots}} (\lVert a_0\rVert^2 + \lVert a_1\rVert^2)

subject to the start and end state, the hull cones of
:mod:`planner.kinematics.spline` (speed, acceleration and, with J, jerk at every
instant) and, with J, continuity of the acceleration at every breaking point,
is convex; it is assembled directly for Clarabel (as the ``asm`` step is).  An
infeasible programme means that no trajectory of the parametrisation joins the
start state to the end state in the horizon under the limits.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import clarabel
import numpy as np
from scipy import sparse

from planner.errors import SolverFailed
from planner.kinematics.limits import Boundary, Limits
from planner.kinematics.spline import Spline
from planner.model import FloatArray

#: The limits inside the programme, relative: solver tolerances never push past the true ones.
LIMIT_SHRINK = 1.0 - 1e-6
#: Weight of the acceleration term (relative to the squared distances in units of V tau).
SMOOTHING = 1e-3
#: Relative tolerance of the check of a fitted trajectory against the true limits.
CHECK_RTOL = 1e-9
_SOC3 = clarabel.SecondOrderConeT(3)

# (coefficient of q[i+1] - q[i], of v[i], of v[i+1]) of each scaled slot quantity.
_A0 = (6.0, -4.0, -2.0)
_A1 = (-6.0, 2.0, 4.0)
_VM = (3.0, -1.0, -1.0)
_JERK = (-12.0, 6.0, 6.0)


def _slot_rows(coef: tuple[float, float, float], slots: int, n_points: int) -> sparse.csr_matrix:
    """Rows ``2k + c`` give component c of the quantity of slot k (scaled variables)."""
    dq, cv0, cv1 = coef
    k = np.repeat(np.arange(slots), 2)
    c = np.tile(np.arange(2), slots)
    rows = np.arange(2 * slots)
    vq = 2 * n_points
    cols = np.concatenate([2 * (k + 1) + c, 2 * k + c, vq + 2 * k + c, vq + 2 * (k + 1) + c])
    vals = np.concatenate(
        [
            np.full(2 * slots, dq),
            np.full(2 * slots, -dq),
            np.full(2 * slots, cv0),
            np.full(2 * slots, cv1),
        ]
    )
    return sparse.csr_matrix((vals, (np.tile(rows, 4), cols)), shape=(2 * slots, 4 * n_points))


def _select(points: list[int], n_points: int, velocity: bool) -> sparse.csr_matrix:
    """Rows picking the two components of the given points' positions (or velocities)."""
    base = 2 * n_points if velocity else 0
    cols = np.array([base + 2 * p + c for p in points for c in range(2)], dtype=np.intp)
    return sparse.csr_matrix(
        (np.ones(len(cols)), (np.arange(len(cols)), cols)), shape=(len(cols), 4 * n_points)
    )


def _soc_block(
    m: sparse.csr_matrix, bound: float | FloatArray
) -> tuple[sparse.csr_matrix, FloatArray, int]:
    """``||M_k z|| <= bound`` for every pair of rows of M, as Clarabel's ``b - A z in SOC``."""
    count = m.shape[0] // 2
    coo = m.tocoo()
    rows = 3 * (coo.row // 2) + 1 + coo.row % 2
    a = sparse.csr_matrix((-coo.data, (rows, coo.col)), shape=(3 * count, m.shape[1]))
    b = np.zeros(3 * count)
    b[0::3] = bound
    return a, b, count


class _Csc(NamedTuple):
    """A matrix in canonical CSC form as Clarabel's Python interface reads it (the
    attributes of a scipy ``csc_matrix``, as lists, without scipy's construction checks:
    the fit runs at every online decision)."""

    data: list[float]
    indices: list[int]
    indptr: list[int]
    nnz: int
    shape: tuple[int, int]
    has_canonical_format: bool = True

    @classmethod
    def of(cls, m: sparse.csc_matrix) -> _Csc:
        m = m.tocsc()
        m.sort_indices()
        return cls(m.data.tolist(), m.indices.tolist(), m.indptr.tolist(), m.nnz, m.shape)

    def to_scipy(self) -> sparse.csc_matrix:
        return sparse.csc_matrix(
            (np.array(self.data), np.array(self.indices), np.array(self.indptr)),
            shape=self.shape,
        )


def _scipy(m: sparse.csc_matrix | _Csc) -> sparse.csc_matrix:
    return m.to_scipy() if isinstance(m, _Csc) else m


@dataclass(frozen=True)
class _Structure:
    """What a programme's size and options fix: the constraint matrix, the cones, the
    objective's smoothing part (upper triangle, CSC, with its diagonal's positions)."""

    a_mat: sparse.csc_matrix
    e: sparse.csr_matrix
    cones: list[object]
    p_base: sparse.csc_matrix
    diag_index: np.ndarray
    free_v: np.ndarray
    n_soc: int
    #: Dense copies for the direct solve (:func:`_unconstrained_cones`): the full
    #: objective matrix without the weights, the KKT matrix with it, the cone rows.
    p_dense: FloatArray
    kkt: FloatArray
    soc_dense: FloatArray
    #: The constraint matrix and the objective's pattern as Clarabel reads them.
    a_lists: _Csc
    p_lists: _Csc
    #: The constraint matrix's entries (row, column, value), for appending rows.
    a_coo: tuple[np.ndarray, np.ndarray, FloatArray]
    inverses: dict[bytes, FloatArray | None] = field(default_factory=dict, compare=False)


@functools.lru_cache(maxsize=256)
def _structure(
    n_slots: int, has_jerk: bool, end_fixed: bool, start_a: bool, end_rest: bool
) -> _Structure:
    n_points = n_slots + 1
    a0 = _slot_rows(_A0, n_slots, n_points)
    a1 = _slot_rows(_A1, n_slots, n_points)
    # Equalities: the end states, and with J the acceleration's continuity.
    eq_rows = [_select([0, n_slots], n_points, velocity=False)]
    eq_rows.append(_select([0], n_points, velocity=True))
    free_v = list(range(1, n_slots))
    if end_fixed:
        eq_rows.append(_select([n_slots], n_points, velocity=True))
    else:
        free_v.append(n_slots)
    if has_jerk and n_slots > 1:
        eq_rows.append(a1[: 2 * (n_slots - 1)] - a0[2:])
    if start_a:
        eq_rows.append(a0[:2])
    if end_rest:
        eq_rows.append(a1[-2:])
    e = sparse.vstack(eq_rows).tocsr()
    blocks = [
        _select(free_v, n_points, velocity=True),
        _slot_rows(_VM, n_slots, n_points),
        a0[2:] if start_a else a0,
        a1,
    ]
    if has_jerk:
        blocks.append(_slot_rows(_JERK, n_slots, n_points))
    socs = [_soc_block(m, 0.0) for m in blocks if m.shape[0] > 0]
    n_soc = sum(c for _, _, c in socs)
    a_mat = sparse.vstack([e] + [s[0] for s in socs]).tocsc()
    n_var = 4 * n_points
    smooth = 2.0 * SMOOTHING / n_slots * (a0.T @ a0 + a1.T @ a1)
    p_base = sparse.triu(smooth + sparse.diags(np.full(n_var, 1e-9))).tocsc()
    p_base.sort_indices()
    diag_index = np.array(
        [
            p_base.indptr[j]
            + int(np.searchsorted(p_base.indices[p_base.indptr[j] : p_base.indptr[j + 1]], j))
            for j in range(n_var)
        ]
    )
    cones: list[object] = [clarabel.ZeroConeT(e.shape[0])] + [_SOC3] * n_soc
    p_dense = (smooth + sparse.diags(np.full(n_var, 1e-9))).toarray()
    e_dense = e.toarray()
    n_eq = e.shape[0]
    kkt = np.zeros((n_var + n_eq, n_var + n_eq))
    kkt[:n_var, :n_var] = p_dense
    kkt[:n_var, n_var:] = e_dense.T
    kkt[n_var:, :n_var] = e_dense
    soc_dense = a_mat.toarray()[n_eq:]
    return _Structure(
        a_mat,
        e,
        cones,
        p_base,
        diag_index,
        np.asarray(free_v, dtype=np.intp),
        n_soc,
        p_dense,
        kkt,
        soc_dense,
        _Csc.of(a_mat),
        _Csc.of(p_base),
        _coo(a_mat),
    )


def _coo(m: sparse.csc_matrix) -> tuple[np.ndarray, np.ndarray, FloatArray]:
    """A canonical CSC matrix's entries: rows, columns, values (column-major order)."""
    cols = np.repeat(np.arange(m.shape[1]), np.diff(m.indptr))
    return m.indices.astype(np.intp), cols, np.asarray(m.data, dtype=np.float64)


def fit(
    target_m: FloatArray,
    weights: FloatArray,
    limits: Limits,
    boundary: Boundary,
    slot_shrink: FloatArray | None = None,
    halfplanes: tuple[np.ndarray, FloatArray, FloatArray] | None = None,
) -> Spline | None:
    r"""The feasible trajectory nearest to ``target_m`` (N+1, 2) in the weighted least squares,
    None when none exists (the programme is infeasible).

    ``slot_shrink`` (N,), optional: each slot's limits (and its end velocity's) are
    multiplied by it (online decisions keep the later slots of their tail strictly
    inside the limits: :data:`planner.online.decision.TAIL_MARGIN`).

    ``halfplanes = (segment, normal, offset)`` (airspace): every Bezier control point of
    slot ``segment[k] + 1``'s position, :math:`q_0, q_0 + \tau v_0 / 3, q_1 - \tau v_1 / 3,
    q_1`, keeps :math:`normal_k \cdot P \ge offset_k` (the fixed end points excepted):
    the whole piece, its convex hull, stays on the free side of the line."""
    n_slots = len(target_m) - 1
    n_points = n_slots + 1
    tau, speed = limits.tau, limits.max_speed_mps
    unit = speed * tau
    origin = np.asarray(boundary.start_m, dtype=np.float64)
    accel = limits.max_accel_mps2 * tau / speed
    jerk = None if limits.max_jerk_mps3 is None else limits.max_jerk_mps3 * tau**2 / speed
    end_fixed = boundary.end_velocity_mps is not None
    start_a = jerk is not None and boundary.start_accel_mps2 is not None
    end_rest = jerk is not None and boundary.end_at_rest_accel and end_fixed
    st = _structure(n_slots, jerk is not None, end_fixed, start_a, end_rest)

    # Right-hand sides, in the order of _structure's rows.
    eq_rhs = [np.zeros(2), (boundary.end_m - origin) / unit]
    eq_rhs.append(np.asarray(boundary.start_velocity_mps) / speed)
    if end_fixed:
        eq_rhs.append(np.asarray(boundary.end_velocity_mps) / speed)
    if jerk is not None and n_slots > 1:
        eq_rhs.append(np.zeros(2 * (n_slots - 1)))
    if start_a:
        eq_rhs.append(np.asarray(boundary.start_accel_mps2) * tau / speed)
    if end_rest:
        eq_rhs.append(np.zeros(2))
    eb = np.concatenate(eq_rhs)
    shrink = LIMIT_SHRINK * (np.ones(n_slots) if slot_shrink is None else slot_shrink)
    bounds = [shrink[st.free_v - 1], shrink, accel * shrink[int(start_a) :], accel * shrink]
    if jerk is not None:
        bounds.append(jerk * shrink)
    soc_b = np.zeros(3 * st.n_soc)
    soc_b[0::3] = np.concatenate(bounds)
    b = np.concatenate([eb, soc_b])

    # Objective: weighted squared distances of the positions plus the smoothing term.
    n_var = 4 * n_points
    w = np.zeros(n_var)
    w[: 2 * n_points] = np.repeat(np.asarray(weights, dtype=np.float64), 2)
    p_data = st.p_base.data.copy()
    p_data[st.diag_index] += 2.0 * w
    t = np.zeros(n_var)
    t[: 2 * n_points] = ((np.asarray(target_m, dtype=np.float64) - origin) / unit).ravel()
    lin = -2.0 * w * t
    if halfplanes is None or not len(halfplanes[0]):
        x_eq = _unconstrained_cones(st, 2.0 * w, lin, eb, b)
        if x_eq is not None:
            spline = _spline(x_eq, n_points, origin, unit, speed, tau, boundary)
            if within_limits(spline, limits):
                return spline
    e, cones = st.e, st.cones
    a_mat: sparse.csc_matrix | _Csc = st.a_lists
    if halfplanes is not None and len(halfplanes[0]):
        rows, rhs = _halfplane_rows(halfplanes, n_slots, origin, unit, speed * tau / 3.0)
        a_mat = _appended(st, rows, len(rhs))
        b = np.concatenate([b, rhs])
        cones = [*cones, clarabel.NonnegativeConeT(len(rhs))]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = 1e-9
    settings.tol_feas = 1e-9
    settings.presolve_enable = False
    p = _Csc(p_data.tolist(), st.p_lists.indices, st.p_lists.indptr, len(p_data), st.p_lists.shape)
    try:
        solver = clarabel.DefaultSolver(p, lin.tolist(), a_mat, b.tolist(), cones, settings)
    except (TypeError, AttributeError):  # a Clarabel that wants scipy's own matrices
        solver = clarabel.DefaultSolver(p.to_scipy(), lin, _scipy(a_mat), b, cones, settings)
    sol = solver.solve()
    status = str(sol.status)
    if status in ("Solved", "AlmostSolved"):
        x = np.asarray(sol.x)
    elif n_var <= EQUALITY_FALLBACK_MAX_VARS:
        # A horizon the equalities (nearly) determine, e.g. the last slot of a session:
        # Clarabel's interior point has no interior to work in.  Solve the equality-
        # constrained least squares directly; the cones are checked on the result below.
        x = _equality_solution(p.to_scipy(), lin, e, eb)
        status = "AlmostSolved"
    elif "Infeasible" in status:
        return None
    else:
        raise SolverFailed(f"kinematic fit: Clarabel ended with {status}")
    spline = _spline(x, n_points, origin, unit, speed, tau, boundary)
    if not within_limits(spline, limits):
        return None if status == "AlmostSolved" else _failed(spline, limits)
    return spline


def _spline(
    x: FloatArray,
    n_points: int,
    origin: FloatArray,
    unit: float,
    speed: float,
    tau: float,
    boundary: Boundary,
) -> Spline:
    """The trajectory of the scaled solution ``x``, its fixed end states exactly."""
    q = origin + unit * x[: 2 * n_points].reshape(-1, 2)
    v = speed * x[2 * n_points :].reshape(-1, 2)
    q[0], q[-1] = boundary.start_m, boundary.end_m
    v[0] = boundary.start_velocity_mps
    if boundary.end_velocity_mps is not None:
        v[-1] = boundary.end_velocity_mps
    return Spline(q, v, tau)


#: Largest programme (variables) for which the equality-constrained optimum is tried first.
DIRECT_MAX_VARS = 256
#: Slack of the direct solution's cone check (scaled units: far below the limits' shrink).
DIRECT_CONE_SLACK = 1e-12
#: Largest residual of the equalities (scaled units) a direct solution may have.
DIRECT_EQ_TOL = 1e-9


def _unconstrained_cones(
    st: _Structure, w2: FloatArray, lin: FloatArray, eb: FloatArray, b: FloatArray
) -> FloatArray | None:
    r"""The optimum when no cone is active, else None.

    The programme minus its cones is an equality-constrained least squares: one dense
    KKT solve (the horizon is small).  When its solution keeps every cone (checked on
    the programme's own rows, the limits' shrink included) it is also the optimum of
    the conic programme, which only adds constraints it already meets; Clarabel is not
    needed then (online decisions far from the limits, the smooth middle of a plan)."""
    n_var = st.p_dense.shape[0]
    if n_var > DIRECT_MAX_VARS:
        return None
    inverse = _kkt_inverse(st, w2)
    if inverse is None:
        return None
    x = inverse @ np.concatenate([-lin, eb])
    if not np.all(np.isfinite(x)):
        return None
    n_eq = st.e.shape[0]
    if n_eq and np.abs(st.kkt[n_var:, :n_var] @ x - eb).max() > DIRECT_EQ_TOL:
        return None  # a (nearly) singular KKT matrix: dependent equalities
    slack = (b[n_eq:] - st.soc_dense @ x).reshape(-1, 3)
    if np.any(slack[:, 0] + DIRECT_CONE_SLACK < np.hypot(slack[:, 1], slack[:, 2])):
        return None
    return np.asarray(x)


#: How many KKT inverses a structure keeps (by weights, :func:`_kkt_inverse`).
_INVERSES_MAX = 64


def _kkt_inverse(st: _Structure, w2: FloatArray) -> FloatArray | None:
    """The first ``n_var`` rows of the KKT matrix's inverse for the weights ``w2``, None when
    it is singular.  Kept by the structure: an online session's decisions repeat the same
    weights at every slot with the same remaining horizon, so each is factorised once."""
    key = w2.tobytes()
    cache = st.inverses
    if key in cache:
        return cache.get(key)  # (a clear() in another thread between the two: None, no harm)
    n_var = st.p_dense.shape[0]
    kkt = st.kkt.copy()
    kkt[np.arange(n_var), np.arange(n_var)] += w2
    try:
        inverse: FloatArray | None = np.asarray(np.linalg.inv(kkt)[:n_var], dtype=np.float64)
    except np.linalg.LinAlgError:
        inverse = None
    if len(cache) >= _INVERSES_MAX:
        cache.clear()
    cache[key] = inverse
    return inverse


def _halfplane_rows(
    halfplanes: tuple[np.ndarray, FloatArray, FloatArray],
    n_slots: int,
    origin: FloatArray,
    unit: float,
    reach: float,
) -> tuple[tuple[np.ndarray, np.ndarray, FloatArray], FloatArray]:
    """``normal . P >= offset`` for the control points P of each listed slot, as rows of
    ``b - A z >= 0`` (z the scaled variables; ``reach`` = V tau / 3 in metres per unit v):
    the rows' entries (row, column, value) and right-hand sides.

    A segment's control points are ``q[s]``, ``q[s] + reach v[s]``, ``q[s+1] - reach
    v[s+1]`` and ``q[s+1]``; a fixed end point (q[0] or q[N] alone) gives no row."""
    segment, normal, offset = halfplanes
    n_points = n_slots + 1
    vq = 2 * n_points
    seg = np.asarray(segment, dtype=np.intp)
    point = np.stack([seg, seg, seg + 1, seg + 1], axis=1)  # (K, 4) control points
    has_v = np.array([False, True, True, False])
    sign = np.array([0.0, 1.0, -1.0, 0.0])
    keep = has_v[None, :] | ((point != 0) & (point != n_slots))
    k_idx, j_idx = np.nonzero(keep)  # row-major: the rows in order
    pts = point[k_idx, j_idx]
    nrm = np.asarray(normal, dtype=np.float64)[k_idx]  # (R, 2)
    r = np.arange(len(k_idx))
    rows_q = np.repeat(r, 2)
    cols_q = (2 * pts[:, None] + np.arange(2)[None, :]).ravel()
    vals_q = (-unit * nrm).ravel()
    with_v = has_v[j_idx]
    rows_v = np.repeat(r[with_v], 2)
    cols_v = (vq + 2 * pts[with_v][:, None] + np.arange(2)[None, :]).ravel()
    vals_v = ((-sign[j_idx][with_v] * reach)[:, None] * nrm[with_v]).ravel()
    # per row, as the dot products were taken one by one (bit for bit)
    base = np.array([float(off - n_k @ origin) for n_k, off in zip(normal, offset, strict=True)])
    rows = np.concatenate([rows_q, rows_v])
    cols = np.concatenate([cols_q, cols_v])
    vals = np.concatenate([vals_q, vals_v])
    return (rows, cols, vals), np.asarray(-base[k_idx], dtype=np.float64)


def _appended(
    st: _Structure, rows: tuple[np.ndarray, np.ndarray, FloatArray], count: int
) -> _Csc:
    """The structure's constraint matrix with ``count`` rows appended below it, in
    canonical CSC (columns in order, rows sorted in each; no entry is repeated)."""
    a_rows, a_cols, a_vals = st.a_coo
    n_rows, n_cols = st.a_mat.shape
    all_rows = np.concatenate([a_rows, rows[0] + n_rows])
    all_cols = np.concatenate([a_cols, rows[1]])
    all_vals = np.concatenate([a_vals, rows[2]])
    order = np.lexsort((all_rows, all_cols))
    indptr = np.concatenate([[0], np.cumsum(np.bincount(all_cols, minlength=n_cols))])
    return _Csc(
        all_vals[order].tolist(),
        all_rows[order].tolist(),
        indptr.tolist(),
        len(order),
        (n_rows + count, n_cols),
    )


#: Largest programme whose equality-constrained least squares is solved directly when
#: Clarabel cannot (nearly determined horizons).
EQUALITY_FALLBACK_MAX_VARS = 64


def _equality_solution(
    p: sparse.spmatrix, lin: FloatArray, e: sparse.spmatrix, eb: FloatArray
) -> FloatArray:
    """argmin 1/2 x'Px + lin'x subject to E x = eb (the KKT system, least squares)."""
    n_var, n_eq = p.shape[0], e.shape[0]
    kkt = np.zeros((n_var + n_eq, n_var + n_eq))
    kkt[:n_var, :n_var] = p.toarray()
    kkt[:n_var, n_var:] = e.toarray().T
    kkt[n_var:, :n_var] = e.toarray()
    rhs = np.concatenate([-lin, eb])
    return np.asarray(np.linalg.lstsq(kkt, rhs, rcond=None)[0][:n_var])


def within_limits(spline: Spline, limits: Limits, rtol: float = CHECK_RTOL) -> bool:
    """The hull maxima (every instant) are within V, A and J."""
    speed, accel, jerk = spline.hull_maxima()
    ok = speed <= limits.max_speed_mps * (1 + rtol) and accel <= limits.max_accel_mps2 * (1 + rtol)
    if limits.max_jerk_mps3 is not None:
        ok = ok and jerk <= limits.max_jerk_mps3 * (1 + rtol)
    return bool(ok)


def _failed(spline: Spline, limits: Limits) -> Spline:
    speed, accel, jerk = spline.hull_maxima()
    raise SolverFailed(
        f"kinematic fit: the solution breaks a limit (speed {speed:.9g} of "
        f"{limits.max_speed_mps:g}, acceleration {accel:.9g} of {limits.max_accel_mps2:g}, "
        f"jerk {jerk:.9g})"
    )
