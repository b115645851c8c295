"""The kinematic fit's direct solve (no cone active: one KKT solve, no Clarabel) and its
cached KKT inverses give the conic programme's optimum; with an active cone it steps aside."""

from __future__ import annotations

from typing import Any

import clarabel
import numpy as np
import pytest

from planner.kinematics import fit as fit_module
from planner.kinematics.fit import Boundary, Limits, fit, within_limits
from planner.kinematics.spline import Spline, samples_per_slot
from tests.utils.kinematics_check import check_trajectory

TAU = 2.0
LIMITS = Limits(max_speed_mps=10.0, max_accel_mps2=2.5, max_jerk_mps3=5.0, tau=TAU)


def _boundary(end: float) -> Boundary:
    return Boundary(
        start_m=np.zeros(2),
        start_velocity_mps=np.zeros(2),
        start_accel_mps2=np.zeros(2),
        end_m=np.array([end, 0.0]),
        end_velocity_mps=np.zeros(2),
        end_at_rest_accel=True,
    )


def _line(end: float, slots: int) -> np.ndarray:
    return np.linspace([0.0, 0.0], [end, 0.0], slots + 1)


def _solved_by(
    monkeypatch: pytest.MonkeyPatch, direct: bool, *args: Any
) -> tuple[Spline | None, bool]:
    """The fit with the direct solve allowed or not, and whether Clarabel ran."""
    ran = []
    solver = clarabel.DefaultSolver

    def counting(*a: Any) -> Any:
        ran.append(True)
        return solver(*a)

    monkeypatch.setattr(clarabel, "DefaultSolver", counting)
    monkeypatch.setattr(fit_module, "DIRECT_MAX_VARS", 256 if direct else 0)
    spline = fit(*args)
    monkeypatch.undo()
    return spline, bool(ran)


def _check(spline: Spline, boundary: Boundary) -> None:
    m = samples_per_slot(TAU)
    check_trajectory(
        _samples_dict(spline, m),
        spline.q.tolist(),
        spline.v.tolist(),
        TAU,
        LIMITS.max_speed_mps,
        LIMITS.max_accel_mps2,
        LIMITS.max_jerk_mps3,
        boundary.start_velocity_mps.tolist(),
        [0.0, 0.0],
    )


def _samples_dict(spline: Spline, m: int) -> dict[str, object]:
    s = spline.sample(m)
    return {
        "dt_s": s.dt_s,
        "position_m": s.position_m.tolist(),
        "velocity_mps": s.velocity_mps.tolist(),
        "acceleration_mps2": s.acceleration_mps2.tolist(),
    }


def test_a_gentle_fit_is_solved_directly_and_is_clarabels_optimum(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # 20 m in 8 slots of 2 s from rest to rest, fitted with zero weights: the least-
    # acceleration trajectory, far inside 2.5 m/s^2 and 10 m/s: no cone is active.
    slots, boundary = 8, _boundary(20.0)
    args = (_line(20.0, slots), np.full(slots + 1, 1e-3), LIMITS, boundary)
    direct, ran_direct = _solved_by(monkeypatch, True, *args)
    conic, ran_conic = _solved_by(monkeypatch, False, *args)
    assert direct is not None and conic is not None
    assert not ran_direct and ran_conic
    np.testing.assert_allclose(direct.q, conic.q, atol=1e-5)
    np.testing.assert_allclose(direct.v, conic.v, atol=1e-5)
    _check(direct, boundary)
    # The second fit of the same shape and weights reads the cached inverse: same answer.
    again, _ = _solved_by(monkeypatch, True, *args)
    assert again is not None
    np.testing.assert_array_equal(again.q, direct.q)


def test_a_fit_against_the_limits_goes_to_clarabel(monkeypatch: pytest.MonkeyPatch) -> None:
    # 70 m in 8 slots of 2 s from rest to rest, pulled onto the straight constant-speed
    # line: accelerating from rest needs the acceleration (and jerk) cones.
    slots, boundary = 8, _boundary(70.0)
    args = (_line(70.0, slots), np.ones(slots + 1), LIMITS, boundary)
    spline, ran = _solved_by(monkeypatch, True, *args)
    assert spline is not None and ran
    assert within_limits(spline, LIMITS)
    _check(spline, boundary)
    _speed, accel, jerk = spline.hull_maxima()
    assert max(accel / LIMITS.max_accel_mps2, jerk / 5.0) > 0.99  # a limit is active


def test_an_unreachable_end_is_still_none(monkeypatch: pytest.MonkeyPatch) -> None:
    # 200 m in 16 s from rest to rest at 2.5 m/s^2 cannot be flown (bang-bang needs 17.9 s).
    slots, boundary = 8, _boundary(200.0)
    spline, ran = _solved_by(
        monkeypatch, True, _line(200.0, slots), np.zeros(slots + 1), LIMITS, boundary
    )
    assert spline is None and ran


@pytest.mark.parametrize("n_slots", [1, 3, 6])
def test_airspace_rows_are_the_control_points_half_planes_appended_in_canonical_csc(
    n_slots: int,
) -> None:
    """The half-plane rows (vectorised) and the matrix they are appended to, against a
    row-by-row build of the contract (each control point of each listed slot, the fixed
    end points q[0] and q[N] alone excepted) stacked by scipy."""
    from scipy import sparse

    rng = np.random.default_rng(n_slots)
    k = 7
    segment = rng.integers(0, n_slots, size=k)
    normal = rng.normal(size=(k, 2))
    normal[0, 1] = 0.0  # an exact zero coefficient stays an entry, as scipy keeps it
    offset = rng.normal(size=k)
    origin, unit, reach = np.array([3.0, -2.0]), 20.0, 20.0 / 3.0
    n_points = n_slots + 1
    dense_rows, rhs_ref = [], []
    for s, nrm, off in zip(segment, normal, offset, strict=True):
        for point, vsign in ((s, None), (s, 1.0), (s + 1, -1.0), (s + 1, None)):
            if vsign is None and point in (0, n_slots):
                continue
            row = np.zeros(4 * n_points)
            row[2 * point : 2 * point + 2] = -unit * nrm
            if vsign is not None:
                v = 2 * n_points + 2 * point
                row[v : v + 2] = -vsign * reach * nrm
            dense_rows.append(row)
            rhs_ref.append(-(off - nrm @ origin))
    triplets, rhs = fit_module._halfplane_rows(
        (segment, normal, offset), n_slots, origin, unit, reach
    )
    np.testing.assert_array_equal(rhs, np.asarray(rhs_ref))
    st = fit_module._structure(n_slots, True, True, True, True)
    shape = (len(rhs), 4 * n_points)
    rows = sparse.csr_matrix((triplets[2], (triplets[0], triplets[1])), shape=shape)
    np.testing.assert_array_equal(rows.toarray(), np.asarray(dense_rows))
    got = fit_module._appended(st, triplets, len(rhs)).to_scipy()
    want = sparse.vstack([st.a_mat, rows]).tocsc()
    assert got.shape == want.shape
    np.testing.assert_array_equal(got.indptr, want.indptr)
    np.testing.assert_array_equal(got.indices, want.indices)
    np.testing.assert_array_equal(got.data, want.data)
