r"""The ``asm`` trajectory step: one second-order cone programme, built for Clarabel.

With the powers fixed and the SIC order frozen at the current iterate, group
g's rate depends on its worst-user squared range :math:`L = H^2 + \max_u
\lVert q - r_u \rVert^2` only:

.. math:: f(L) = \log_2\!\Big(1 + \frac{p_g}{A_g + \beta L}\Big), \qquad
          A_g = \sum_{j \in O_g} p_j, \quad \beta = \sigma^2 / \mu_0,

convex and decreasing, so its tangent at the current :math:`L^0` is a global
lower bound.  The step solves

.. math:: \min_{q, L} \sum_{n,g} w_{g}[n] L_g[n] + \rho \lVert q - q^0 \rVert^2
          \quad\text{s.t.}\quad H^2 + \lVert q[n] - r_{g,u}[n] \rVert^2 \le L_g[n],\;
          L_g[n] \le L^{\max}_g[n],\;
          \lVert q[n] - q[n-1] \rVert \le S_{\max},

with :math:`w = -f'(L^0) \ge 0` and the minimum rate written exactly as the
linear bound :math:`L \le (p_g / (2^{c_g} - 1) - A_g) / \beta` (``f`` is
monotone).  The small proximal weight keeps the solution unique where a slot
carries no weight; it cannot undo the monotonicity of the surrogate.
Distances are in units of the altitude so that the data are of order one.
The conic form is assembled directly (scipy sparse) for Clarabel: the
problem is rebuilt at every ASM iteration and cvxpy's canonicalisation would
dominate the run time.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Any, NamedTuple

import clarabel
import numpy as np

from planner.alternation._energy_cone import EnergyBudget, energy_rows
from planner.alternation._worst_users import worst_candidates
from planner.channel import ChannelModel
from planner.errors import SolverFailed
from planner.model import (
    BoolArray,
    FloatArray,
    IntArray,
    normalised_gains,
    segment_lengths,
    sic_stronger,
    worst_sq_range,
)

if TYPE_CHECKING:  # scipy loads only for airspace rows (issue 22: 0.1-0.4 s per process)
    from scipy import sparse

    from planner.alternation._kinematic_cone import KinematicCone  # kinematics only, as scipy

#: Speed limit used inside the cone programme, relative: solver tolerances
#: never push a move past the true limit.
_STEP_SHRINK = 1.0 - 1e-7
_PROX = 1e-6
TOL_GAP = 1e-8
TOL_FEAS = 1e-8
#: Interior-point iterations of one trajectory step.  The step is nearly
#: degenerate (with the exact power every weak group's worst distance may not
#: grow), which can cost Clarabel 80-150 iterations for a last digit no one uses.
SOCP_MAX_ITER = 40
#: Clarabel copies each cone's description: one object serves every cone of a size.
_SOC3 = clarabel.SecondOrderConeT(3)
_SOC4 = clarabel.SecondOrderConeT(4)
#: Whether a row with one candidate user is written as a quadratic in the moves instead of an
#: L variable and its cone (the same optimum; off only to compare with the full programme).
SINGLE_ROWS_AS_QUADRATICS = True


def socp_trajectory_step(
    breaking_points_m: FloatArray,
    power_w: FloatArray,
    users_m: FloatArray,
    present: BoolArray,
    *,
    altitude_m: float | FloatArray,
    gamma0: float,
    max_step_m: float,
    min_rate_bps_hz: FloatArray,
    trust_radius_m: float | None = None,
    halfplanes: tuple[IntArray, FloatArray, FloatArray, IntArray] | None = None,
    energy: EnergyBudget | None = None,
    channel: ChannelModel | None = None,
    kinematic: KinematicCone | None = None,
    point_halfplanes: tuple[IntArray, FloatArray, FloatArray] | None = None,
) -> FloatArray:
    r"""One trajectory step (see module docstring); returns the new ``q[0..N]``.

    ``point_halfplanes = (point, normal, offset)`` (issue 25, a fleet's separation
    linearised around the other UAVs' paths) adds ``normal[k] . q[point[k]] >= offset[k]``
    for the movable points among them (q[0] and q[N] do not move).

    ``kinematic`` (issue 21) adds the velocities and the kinematic hull cones
    (:mod:`planner.alternation._kinematic_cone`): the new path is one a trajectory
    within V, A (and J) at every instant can fly.

    ``halfplanes = (segment, normal, offset, frozen)`` (airspace, from
    :meth:`planner.airspace.zones.AirspaceGeometry.separating_halfplanes`) adds the
    linear constraints ``normal[k] . q[s] >= offset[k]`` for both ends ``s`` of
    segment ``segment[k]`` and keeps the breaking points ``frozen`` where they are.

    ``energy`` (issue 12) adds the propulsion-energy budget as a convex
    restriction (:mod:`planner.alternation._energy_cone`).  ``channel`` (issue 12) replaces
    the free-space gain: the weights are then the slopes of the true rate in
    ``L`` at the current point (a first-order model, not a minorant: the ASM's
    acceptance test on the true model keeps the iterates feasible and
    monotone) and the minimum rates stay exact bounds on ``L`` (the gain is
    monotone in ``L``).

    The SIC order is frozen at ``breaking_points_m``; ``q[0]`` and ``q[N]``
    stay fixed.  With ``trust_radius_m`` every point moves at most that far.
    Only users that can be their group's worst somewhere the step may go get
    a cone (:func:`planner.alternation._worst_users.worst_candidates`), and a row (slot,
    group) left with one such user has no ``L`` variable: its term is the
    quadratic :math:`w (H^2 + \lVert q - r \rVert^2)` in the objective and its
    minimum rate a cone on ``q`` alone, dropped where no point of the trust
    region can reach it (on long horizons most rows; the programme is several
    times smaller and has the same optimum).  Raises
    :class:`~planner.errors.SolverFailed` when Clarabel does not solve it.
    """
    q0 = breaking_points_m
    n_slots, _, n_users, _ = users_m.shape
    if n_slots < 2:
        return q0.copy()
    # Issue 12: ``altitude_m`` may be one altitude per slot (N values, a fixed profile).
    per_slot = np.ndim(altitude_m) == 1
    alt_col: float | FloatArray = np.asarray(altitude_m)[:, None] if per_slot else altitude_m
    unit = float(np.mean(altitude_m)) if per_slot else float(altitude_m)
    gains = normalised_gains(q0[1:], users_m, present, alt_col, gamma0)
    stronger = sic_stronger(gains)
    interf = np.einsum("ngj,nj->ng", stronger.astype(np.float64), power_w)  # A_g[n], W
    beta = 1.0 / gamma0
    l0 = gamma0 / np.where(present, gains, 1.0)  # current L (m^2) of present groups
    base = interf + beta * l0
    weight = beta * power_w / (math.log(2.0) * base * (base + power_w))  # -f'(L0)
    los = channel is not None and not channel.free_space
    if los:  # --- issue 12: u = 1 / a(L) and its slope replace beta * L and beta
        assert channel is not None
        gains = normalised_gains(q0[1:], users_m, present, alt_col, gamma0, channel)
        stronger = sic_stronger(gains)
        interf = np.einsum("ngj,nj->ng", stronger.astype(np.float64), power_w)
        l0 = worst_sq_range(q0[1:], users_m, alt_col)
        u0, slope = channel.inverse_gain_slope(gamma0, alt_col, l0)
        base = interf + u0
        weight = slope * power_w / (math.log(2.0) * base * (base + power_w))

    rows_n, rows_g = np.nonzero(present[:-1])  # slots 1..N-1 (row n), present groups
    n_q = 2 * (n_slots - 1)
    # The trajectory variables are the moves x = (q - q0) / scale: with short slots
    # (or a small trust radius) the moves are tiny against the positions, and the
    # interior-point iterations suffer unless they are of order one.
    scale = trust_radius_m if trust_radius_m is not None else unit
    k_move = scale / unit

    # The users that can be their group's worst within reach (planner.alternation._worst_users).
    exists = np.ones((len(rows_n), n_users), dtype=bool)
    row_users = users_m[rows_n, rows_g]
    exists[:, 1:] = (row_users[:, 1:] != row_users[:, :1]).any(axis=-1)
    # Without a trust region, q[n] stays within n S_max of q[0] and (N - n) S_max of q[N].
    slot = (rows_n + 1).astype(np.float64)
    lens = None
    if trust_radius_m is None:
        lens = (
            np.repeat(q0[:1], len(rows_n), axis=0),
            slot * max_step_m,
            np.repeat(q0[-1:], len(rows_n), axis=0),
            (n_slots - slot) * max_step_m,
        )
    wanted = worst_candidates(row_users, q0[1:-1][rows_n], exists, trust_radius_m, lens)
    single = (wanted.sum(axis=1) == 1) & SINGLE_ROWS_AS_QUADRATICS
    n_l = int((~single).sum())
    l_col = np.full(len(rows_n), -1)
    l_col[~single] = n_q + np.arange(n_l)

    # Squared altitudes (units of ``unit``) and objective weights of the rows.
    h2_row = (np.asarray(altitude_m)[rows_n] / unit) ** 2 if per_slot else np.ones(len(rows_n))
    c_row = weight[rows_n, rows_g] * unit**2
    rate = min_rate_bps_hz[rows_g]
    need = rate > 0.0
    lmax = np.full(len(rows_n), np.inf)
    lmax[need] = (
        power_w[rows_n, rows_g][need] / np.expm1(rate[need] * math.log(2.0))
        - interf[rows_n, rows_g][need]
    ) / beta
    if los and need.any():
        assert channel is not None
        alt_need = np.broadcast_to(alt_col, gains.shape)[rows_n, rows_g][need]
        lmax[need] = channel.sq_range_for_inverse_gain(gamma0, alt_need, lmax[need] * beta)
    lmax /= unit**2

    # Objective.  A row with one candidate has L = H^2 + ||k x - r||^2 at the optimum
    # (w >= 0 pushes L down onto its only cone), so c L is written as that quadratic
    # in x: c (h2 + |r|^2) - 2 c k r . x + c k^2 |x|^2 (the constant dropped).
    r_single = (row_users[np.arange(len(rows_n)), wanted.argmax(axis=1)] - q0[1:-1][rows_n]) / unit
    s_n = rows_n[single]
    c_s = c_row[single]
    curv = np.bincount(s_n, weights=2.0 * c_s * k_move**2, minlength=n_slots - 1)
    p_diag = np.concatenate([np.repeat(2.0 * _PROX + curv, 2), np.zeros(n_l)])
    pull = -2.0 * k_move * c_s[:, None] * r_single[single]
    lin = np.concatenate(
        [
            np.bincount(
                np.concatenate([2 * s_n, 2 * s_n + 1]),
                weights=np.concatenate([pull[:, 0], pull[:, 1]]),
                minlength=n_q,
            ),
            c_row[~single],
        ],
        # bincount's stub says intp; with weights it is float64, which the solver needs.
        dtype=np.float64,
    )

    blocks_a: list[Triplets | sparse.coo_matrix] = []
    blocks_b: list[FloatArray] = []
    cones: list[object] = []

    # Minimum rates as upper bounds on L (f is monotone): rows with several candidates
    # bound their L variable, rows with one bound ||k x - r||^2 <= Lmax - H^2 (a cone),
    # unless no point of the trust region can reach it.
    bound_l = need & ~single
    if bound_l.any():
        k = int(bound_l.sum())
        blocks_a.append(Triplets(np.arange(k), l_col[bound_l], np.ones(k), k))
        blocks_b.append(lmax[bound_l])
        cones.append(clarabel.NonnegativeConeT(k))
    room = lmax - h2_row
    radius = np.where(room >= 0.0, np.sqrt(np.maximum(room, 0.0)), room)  # < 0: infeasible
    bound_q = need & single
    if trust_radius_m is not None:
        reach = np.hypot(r_single[:, 0], r_single[:, 1]) + k_move
        bound_q &= ~(reach <= radius * (1.0 - 1e-7))
    if bound_q.any():
        k = int(bound_q.sum())
        qn = rows_n[bound_q]
        rows = np.concatenate([3 * np.arange(k) + 1, 3 * np.arange(k) + 2])
        cols = np.concatenate([2 * qn, 2 * qn + 1])
        blocks_a.append(Triplets(rows, cols, np.full(2 * k, -k_move), 3 * k))
        b_r = np.empty(3 * k)
        b_r[0::3], b_r[1::3], b_r[2::3] = (
            radius[bound_q],
            -r_single[bound_q, 0],
            -r_single[bound_q, 1],
        )
        blocks_b.append(b_r)
        cones.extend([_SOC3] * k)

    # Worst-user epigraphs of the other rows: ||[2(q - r), L - H^2 - 1]|| <= L - H^2 + 1.
    pair_m, pair_u = np.nonzero(wanted & ~single[:, None])
    pair_n = rows_n[pair_m]
    h2 = h2_row[pair_m]
    r = (users_m[pair_n, rows_g[pair_m], pair_u] - q0[1:-1][pair_n]) / unit
    m = len(pair_m)
    if m:
        base_row = 4 * np.arange(m)
        lcol = l_col[pair_m]
        qx, qy = 2 * pair_n, 2 * pair_n + 1
        rows = np.concatenate([base_row, base_row + 1, base_row + 2, base_row + 3])
        cols = np.concatenate([lcol, qx, qy, lcol])
        moves = np.full(m, -2.0 * k_move)
        vals = np.concatenate([-np.ones(m), moves, moves, -np.ones(m)])
        blocks_a.append(Triplets(rows, cols, vals, 4 * m))
        b = np.empty(4 * m)
        b[0::4], b[1::4], b[2::4], b[3::4] = 1.0 - h2, -2.0 * r[:, 0], -2.0 * r[:, 1], -h2 - 1.0
        blocks_b.append(b)
        cones.extend([_SOC4] * m)

    speed_a, speed_b, speed_cones = _speed_block(q0, max_step_m, scale)
    blocks_a.append(speed_a)
    blocks_b.append(speed_b)
    cones.extend(speed_cones)

    if trust_radius_m is not None:
        # ||q[n] - q0[n]|| <= rho, i.e. ||x[n]|| <= 1: rows [1, x] in SOC(3), n = 1..N-1.
        trust_a, trust_b = _trust_pattern(n_slots)
        blocks_a.append(trust_a)
        blocks_b.append(trust_b)
        cones.extend([_SOC3] * (n_slots - 1))

    if halfplanes is not None:
        _halfplane_rows(halfplanes, q0, scale, n_q + n_l, blocks_a, blocks_b, cones)
    if point_halfplanes is not None:
        _point_rows(point_halfplanes, q0, scale, blocks_a, blocks_b, cones)
    if energy is not None:  # --- issue 12: the energy budget's rows and variables
        n_new, e_blocks, e_rhs, e_cones = energy_rows(q0, energy, scale, n_q + n_l)
        blocks_a += e_blocks  # the earlier rows have no entries in the new columns
        blocks_b += e_rhs
        cones.extend(e_cones)
        p_diag = np.concatenate([p_diag, np.zeros(n_new)])
        lin = np.concatenate([lin, np.zeros(n_new)])
    k_first = len(lin)
    if kinematic is not None:  # --- issue 21: the velocities and the kinematic cones
        from planner.alternation._kinematic_cone import kinematic_rows

        n_new, k_blocks, k_rhs, k_cones = kinematic_rows(q0, kinematic, scale, len(lin))
        blocks_a += k_blocks
        blocks_b += k_rhs
        cones.extend(k_cones)
        p_diag = np.concatenate([p_diag, np.zeros(n_new)])
        lin = np.concatenate([lin, np.zeros(n_new)])

    x = _solve(
        p_diag,
        lin,
        _stack_csc(blocks_a, len(lin)),
        np.concatenate(blocks_b),
        cones,
        "trajectory SOCP",
        max_iter=SOCP_MAX_ITER,
    )
    q = q0.copy()
    q[1:-1] += x[:n_q].reshape(-1, 2) * scale
    if (segment_lengths(q) > max_step_m).any():  # np.linalg.norm(np.diff(q)), to the bit
        # A solution of reduced accuracy may overstep the limit by a hair: pull it back.
        q = project_to_speed_limit(q, max_step_m)
    elif kinematic is not None and (sink := _step_velocities().get()) is not None:
        # Issue 21: the velocities that fly this path (y = v / V; not after a projection).
        n_v = 2 * len(q0)
        sink.append((q, kinematic.max_speed_mps * x[k_first : k_first + n_v].reshape(-1, 2)))
    return q


class Triplets(NamedTuple):
    """Rows of a constraint matrix as coordinates (a ``coo_matrix`` without scipy's checks)."""

    row: IntArray
    col: IntArray
    data: FloatArray
    n_rows: int


def _n_rows(block: Triplets | sparse.coo_matrix) -> int:
    return block.n_rows if isinstance(block, Triplets) else int(block.shape[0])


class Csc(NamedTuple):
    """A matrix in canonical CSC form as Clarabel's Python interface reads it.

    It reads these attributes of a scipy ``csc_matrix``; this carries them
    without scipy's construction checks, and as lists, which it converts
    faster than arrays (the step is rebuilt at every ASM iteration).
    """

    data: list[float]
    indices: list[int]
    indptr: list[int]
    nnz: int
    shape: tuple[int, int]
    has_canonical_format: bool = True

    def to_scipy(self) -> sparse.csc_matrix:
        from scipy import sparse

        return sparse.csc_matrix(
            (np.array(self.data), np.array(self.indices), np.array(self.indptr)),
            shape=self.shape,
        )


def _stack_csc(blocks: list[Triplets | sparse.coo_matrix], n_cols: int) -> Csc:
    """The blocks stacked row-wise, ``n_cols`` wide, in canonical CSC form.

    The same matrix as ``sparse.vstack(blocks).tocsc()`` (entries sorted by row
    within each column, no duplicates: no block repeats a coordinate), built
    with one sort: the trajectory step is rebuilt at every ASM iteration.
    """
    offsets = np.cumsum([0] + [_n_rows(blk) for blk in blocks])
    rows = np.concatenate([blk.row + off for blk, off in zip(blocks, offsets, strict=False)])
    cols = np.concatenate([blk.col for blk in blocks])
    data = np.concatenate([blk.data for blk in blocks]).astype(np.float64)
    order = np.lexsort((rows, cols))
    indptr = np.zeros(n_cols + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=n_cols), out=indptr[1:])
    return Csc(
        data[order].tolist(),
        rows[order].tolist(),
        indptr.tolist(),
        len(order),
        (int(offsets[-1]), n_cols),
    )


def _halfplane_rows(
    halfplanes: tuple[IntArray, FloatArray, FloatArray, IntArray],
    q0: FloatArray,
    scale: float,
    n_vars: int,
    blocks_a: list[Triplets | sparse.coo_matrix],
    blocks_b: list[FloatArray],
    cones: list[object],
) -> None:
    """Airspace rows: ``a . (q0[k] + scale x_k) >= b`` as ``b' - A x >= 0`` for both ends k of
    each segment; frozen ``x_k = 0``."""
    segment, normal, offset, frozen = halfplanes
    index = np.concatenate([segment, segment + 1])  # both ends of each segment
    normal, offset = np.vstack([normal, normal]), np.concatenate([offset, offset])
    n_slots = len(q0) - 1
    movable = (index >= 1) & (index <= n_slots - 1)
    index, normal, offset = index[movable], normal[movable], offset[movable]
    from scipy import sparse

    if len(index):
        k = len(index)
        rows = np.concatenate([np.arange(k), np.arange(k)])
        cols = np.concatenate([2 * (index - 1), 2 * (index - 1) + 1])
        vals = np.concatenate([-scale * normal[:, 0], -scale * normal[:, 1]])
        blocks_a.append(sparse.coo_matrix((vals, (rows, cols)), shape=(k, n_vars)))
        blocks_b.append(np.einsum("kd,kd->k", normal, q0[index]) - offset)
        cones.append(clarabel.NonnegativeConeT(k))
    frozen = frozen[(frozen >= 1) & (frozen <= n_slots - 1)]
    if len(frozen):
        k = 2 * len(frozen)
        cols = np.concatenate([2 * (frozen - 1), 2 * (frozen - 1) + 1])
        blocks_a.append(sparse.coo_matrix((np.ones(k), (np.arange(k), cols)), shape=(k, n_vars)))
        blocks_b.append(np.zeros(k))
        cones.append(clarabel.ZeroConeT(k))


def _point_rows(
    point_halfplanes: tuple[IntArray, FloatArray, FloatArray],
    q0: FloatArray,
    scale: float,
    blocks_a: list[Triplets | sparse.coo_matrix],
    blocks_b: list[FloatArray],
    cones: list[object],
) -> None:
    """Rows ``a . (q0[i] + scale x_i) >= b`` as ``b' - A x >= 0`` for the movable points i."""
    index, normal, offset = point_halfplanes
    movable = (index >= 1) & (index <= len(q0) - 2)
    index, normal, offset = index[movable], normal[movable], offset[movable]
    k = len(index)
    if not k:
        return
    rows = np.concatenate([np.arange(k), np.arange(k)])
    cols = np.concatenate([2 * (index - 1), 2 * (index - 1) + 1])
    vals = np.concatenate([-scale * normal[:, 0], -scale * normal[:, 1]])
    blocks_a.append(Triplets(rows, cols, vals, k))
    blocks_b.append(np.einsum("kd,kd->k", normal, q0[index]) - offset)
    cones.append(clarabel.NonnegativeConeT(k))


@functools.lru_cache(maxsize=64)
def _speed_pattern(n_slots: int) -> Triplets:
    """The coefficients of :func:`_speed_block` (they depend on ``N`` only; read-only)."""
    seg = np.arange(n_slots)  # segment k joins q[k] and q[k+1]
    head = seg < n_slots - 1  # q[k+1] moves
    tail = seg > 0  # q[k] moves
    rows_s: list[IntArray] = []
    cols_s: list[IntArray] = []
    vals_s: list[FloatArray] = []
    for axis in (0, 1):
        row = 3 * seg + 1 + axis
        rows_s += [row[head], row[tail]]
        cols_s += [2 * seg[head] + axis, 2 * (seg[tail] - 1) + axis]
        vals_s += [-np.ones(int(head.sum())), np.ones(int(tail.sum()))]
    pattern = Triplets(
        np.concatenate(rows_s), np.concatenate(cols_s), np.concatenate(vals_s), 3 * n_slots
    )
    for part in pattern[:3]:
        part.flags.writeable = False
    return pattern


@functools.lru_cache(maxsize=64)
def _trust_pattern(n_slots: int) -> tuple[Triplets, FloatArray]:
    """``||x[n]|| <= 1`` as rows ``[1, x]`` in SOC(3), n = 1..N-1 (read-only)."""
    k = n_slots - 1
    rows = np.concatenate([3 * np.arange(k) + 1, 3 * np.arange(k) + 2])
    cols = np.concatenate([2 * np.arange(k), 2 * np.arange(k) + 1])
    b_t = np.zeros(3 * k)
    b_t[0::3] = 1.0
    pattern = Triplets(rows, cols, -np.ones(2 * k), 3 * k)
    for part in (*pattern[:3], b_t):
        part.flags.writeable = False
    return pattern, b_t


def _speed_block(
    q_ref: FloatArray, max_step_m: float, scale: float
) -> tuple[Triplets, FloatArray, list[object]]:
    """Rows of ``||q[n] - q[n-1]|| <= S_max``, n = 1..N, in the moves ``x = (q - q_ref) / scale``.

    The moves of q[1..N-1] are the first ``2(N-1)`` variables;
    q[0] and q[N] do not move.  Each cone is divided by ``scale``.
    """
    n_slots = len(q_ref) - 1
    b_s = np.empty(3 * n_slots)
    b_s[0::3] = max_step_m * _STEP_SHRINK / scale
    delta = np.diff(q_ref, axis=0) / scale
    b_s[1::3], b_s[2::3] = delta[:, 0], delta[:, 1]
    return _speed_pattern(n_slots), b_s, [_SOC3] * n_slots


def _solve(
    p_diag: FloatArray,
    lin: FloatArray,
    a: Csc,
    b: FloatArray,
    cones: list[object],
    what: str,
    *,
    max_iter: int | None = None,
) -> FloatArray:
    """Solve with Clarabel; with ``max_iter``, an unfinished solve still returns its iterate.

    Only for callers that check the point themselves: the ASM trajectory step
    is judged on the true model (and shortened or rejected), so an iterate
    stopped by the iteration cap is as good as its evaluation says.
    """
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = TOL_GAP
    settings.tol_feas = TOL_FEAS
    usable = [clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved]
    if max_iter is not None:
        settings.max_iter = max_iter
        usable += [clarabel.SolverStatus.MaxIterations, clarabel.SolverStatus.InsufficientProgress]
    try:
        solution = _new_solver(_diagonal_csc(p_diag), lin, a, b, cones, settings).solve()
    except Exception as exc:  # Clarabel raises plain exceptions on bad data
        raise SolverFailed(f"{what} could not be solved: {exc}") from exc
    x = np.asarray(solution.x)
    if solution.status not in usable or not np.all(np.isfinite(x)):
        raise SolverFailed(f"{what}: Clarabel status {solution.status}")
    return x


def _diagonal_csc(diagonal: FloatArray) -> Csc:
    """``sparse.diags(diagonal).tocsc()``: the non-zero entries only."""
    n = len(diagonal)
    nonzero = diagonal != 0.0
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(nonzero, out=indptr[1:])
    return Csc(
        diagonal[nonzero].astype(np.float64).tolist(),
        np.flatnonzero(nonzero).tolist(),
        indptr.tolist(),
        int(indptr[-1]),
        (n, n),
    )


def _new_solver(
    p: Csc, lin: FloatArray, a: Csc, b: FloatArray, cones: list[object], settings: object
) -> Any:
    """Clarabel's solver for the data; scipy matrices for a Clarabel that wants its type."""
    try:
        return clarabel.DefaultSolver(p, lin.tolist(), a, b.tolist(), cones, settings)
    except (TypeError, AttributeError):
        return clarabel.DefaultSolver(p.to_scipy(), lin, a.to_scipy(), b, cones, settings)


def project_to_speed_limit(target_m: FloatArray, max_step_m: float) -> FloatArray:
    r"""The path nearest to ``target_m`` (least squares) that keeps the speed limit.

        :math:`\min \sum_n \lVert q[n] - t[n]
    Vert^2` s.t.
        :math:`\lVert q[n] - q[n-1]
    Vert \le S_{\max}`, ``q[0]``, ``q[N]`` fixed
        to the target's (which must be at most ``N S_max`` apart).
    """
    n_slots = len(target_m) - 1
    if n_slots < 2:
        return target_m.copy()
    n_q = 2 * (n_slots - 1)
    a, b, cones = _speed_block(target_m, max_step_m, max_step_m)
    x = _solve(np.full(n_q, 2.0), np.zeros(n_q), _stack_csc([a], n_q), b, cones, "speed projection")
    q = target_m.copy()
    q[1:-1] += x.reshape(-1, 2) * max_step_m
    return q


def _step_velocities() -> Any:
    """The kinematic step's velocity sink
    (:data:`planner.alternation._kinematic_cone.STEP_VELOCITIES`), imported with
    kinematics only (scipy.sparse)."""
    from planner.alternation._kinematic_cone import STEP_VELOCITIES

    return STEP_VELOCITIES
