"""The asm trajectory step: its pruning of users who cannot be their group's worst (the same
worst distances everywhere in reach; kernel = numpy twin), its programme with single-candidate
rows as quadratics (the same steps), and the matrices it hands Clarabel."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse

from planner import _jit
from planner.alternation import _socp
from planner.alternation._worst_users import worst_candidates
from planner.alternation.alternate import _slackened, _socp_call
from planner.evaluation import evaluate, straight_line
from planner.problem import problem_from_request
from tests.planner.conftest import both, paper_request


def _groups(rng: np.random.Generator, rows: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Random groups with duplicates, collinear runs and clusters mixed in."""
    users = rng.uniform(-50.0, 50.0, size=(rows, width, 2))
    for m in range(rows):
        kind = m % 4
        if kind == 1 and width > 2:  # repeated positions (padding, co-located users)
            users[m, rng.integers(1, width)] = users[m, rng.integers(0, width)]
        elif kind == 2:  # on one line
            t = rng.uniform(-1.0, 1.0, size=width)
            users[m] = np.outer(t, rng.normal(size=2)) * 40.0 + rng.normal(size=2)
        elif kind == 3:  # a tight cluster and a far user
            users[m] = rng.normal(size=(width, 2)) * 0.5
            users[m, 0] = rng.uniform(-50.0, 50.0, size=2)
    return users, np.ones((rows, width), dtype=bool)


def _farthest(users: np.ndarray, keep: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(P, M) largest squared distance from each point to the kept users of each row."""
    d2 = ((points[:, None, None, :] - users[None]) ** 2).sum(-1)
    return np.where(keep[None], d2, -np.inf).max(-1)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("trust", [None, 0.5, 3.0, 30.0])
def test_kept_users_have_the_same_farthest_distance_everywhere_in_reach(
    seed: int, trust: float | None
) -> None:
    rng = np.random.default_rng(seed)
    rows, width = 24, int(rng.integers(1, 11))
    users, wanted = _groups(rng, rows, width)
    wanted[:, 1:] &= rng.uniform(size=(rows, width - 1)) < 0.85  # some users absent
    centre = rng.uniform(-40.0, 40.0, size=(rows, 2))
    keep = worst_candidates(users, centre, wanted, trust)
    assert not np.any(keep & ~wanted)
    assert np.all(keep.any(axis=1))
    # Points in the trust disk (its boundary included), or anywhere without one.
    radius = 200.0 if trust is None else trust
    angle = rng.uniform(0.0, 2 * np.pi, size=400)
    length = radius * np.sqrt(rng.uniform(size=400))
    length[:100] = radius
    offsets = np.stack([np.cos(angle), np.sin(angle)], axis=1) * length[:, None]
    for m in range(rows):
        points = centre[m] + offsets
        full = _farthest(users[m : m + 1], wanted[m : m + 1], points)
        kept = _farthest(users[m : m + 1], keep[m : m + 1], points)
        np.testing.assert_allclose(kept, full, rtol=1e-12, atol=0.0)


def test_a_user_inside_the_hull_and_a_dominated_user_are_dropped() -> None:
    users = np.array([[[-10.0, 0.0], [10.0, 0.0], [0.0, 10.0], [0.0, 2.0], [10.0, 0.0]]])
    wanted = np.ones((1, 5), dtype=bool)
    keep = worst_candidates(users, np.array([[0.0, -30.0]]), wanted, None)
    # (0, 2) is inside the triangle, the second (10, 0) repeats the first.
    assert keep.tolist() == [[True, True, True, False, False]]
    # From (0, -30) within 1 m, (0, 10) is the farthest by far: every other is dominated.
    keep = worst_candidates(users, np.array([[0.0, -30.0]]), wanted, 1.0)
    assert keep.tolist() == [[False, False, True, False, False]]
    # Within 40 m the point may reach either side: the three vertices stay.
    keep = worst_candidates(users, np.array([[0.0, -30.0]]), wanted, 40.0)
    assert keep.tolist() == [[True, True, True, False, False]]


def test_single_users_and_rows() -> None:
    users = np.array([[[1.0, 2.0]], [[3.0, 4.0]]])
    keep = worst_candidates(users, np.zeros((2, 2)), np.ones((2, 1), dtype=bool), 1.0)
    assert keep.tolist() == [[True], [True]]
    empty = worst_candidates(np.zeros((0, 3, 2)), np.zeros((0, 2)), np.ones((0, 3), bool), None)
    assert empty.shape == (0, 3)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("trust", [None, 2.0, 8.0])
def test_the_pruned_programme_takes_the_full_programmes_step(
    seed: int, trust: float | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    problem = problem_from_request(paper_request(seed, slots=8, users=6))
    rng = np.random.default_rng(seed)
    q = straight_line(problem)
    q[1:-1] += rng.uniform(-0.8, 0.8, size=(len(q) - 2, 2))  # off the line, within the limit
    start = evaluate(problem, q)
    assert start.feasible
    power = _slackened(problem, q, start.power_w, 1e-2)
    pruned = _socp_call(problem, q, power, trust)
    monkeypatch.setattr(_socp, "SINGLE_ROWS_AS_QUADRATICS", False)
    monkeypatch.setattr(
        _socp, "worst_candidates", lambda users, points, wanted, trust, lens=None: wanted
    )
    full = _socp_call(problem, q, power, trust)
    assert float(np.abs(pruned - q).max()) > 1e-3  # the step moves
    # Equal to the solver's accuracy (measured: <= 1.1e-4 m apart, rates within 8e-8); a
    # missing cone that binds moves a point by metres.
    np.testing.assert_allclose(pruned, full, rtol=0.0, atol=5e-4)
    np.testing.assert_allclose(
        evaluate(problem, pruned).total_rate_bps_hz,
        evaluate(problem, full).total_rate_bps_hz,
        rtol=1e-7,
    )


def _random_rows(rng: np.random.Generator, rows: int, width: int) -> tuple[np.ndarray, ...]:
    users, wanted = _groups(rng, rows, width)
    wanted[:, 1:] &= rng.uniform(size=(rows, width - 1)) < 0.8
    if rows and width > 1:
        special = rng.uniform(size=(rows, width)) < 0.05
        users[special, rng.integers(0, 2)] = rng.choice([np.inf, -np.inf, np.nan])
    return users, rng.uniform(-40.0, 40.0, size=(rows, 2)), wanted


@pytest.mark.skipif(not _jit.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("seed", range(12))
def test_kernel_equals_numpy_twin(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    rows = [0, 1, 40][seed % 3]
    width = [1, 2, 4, 10][seed % 4]
    users, centre, wanted = _random_rows(rng, rows, width)
    lens = _lens(rng, rows)
    for trust, region in [(t, None) for t in (None, 0.0, 0.7, 5.0, 60.0, np.inf)] + [(None, lens)]:
        with np.errstate(invalid="ignore"):  # inf - inf in the twin
            twin, compiled = both(worst_candidates, users, centre, wanted, trust, region)
        assert compiled.dtype == np.bool_ and compiled.shape == wanted.shape
        assert np.array_equal(compiled, twin), trust
    if rows == 40 and width == 10:
        assert not np.array_equal(twin, wanted)  # the case prunes something


def _lens(rng: np.random.Generator, rows: int) -> tuple[np.ndarray, ...]:
    """Two disks per row that overlap (partly, or one inside the other)."""
    a = rng.uniform(-60.0, 60.0, size=(rows, 2))
    b = a + rng.normal(size=(rows, 2)) * 30.0
    gap = np.linalg.norm(b - a, axis=1)
    ra = rng.uniform(0.0, 1.0, size=rows) * 80.0
    rb = np.maximum(gap - ra, 0.0) + rng.uniform(0.0, 1.0, size=rows) * 60.0 + 1e-3
    ra[::5] = 0.0  # a point: the lens is a single position, or empty-looking at a corner
    return a, ra, b, rb


@pytest.mark.parametrize("seed", range(6))
def test_kept_users_have_the_same_farthest_distance_everywhere_in_the_lens(seed: int) -> None:
    rng = np.random.default_rng(50 + seed)
    rows, width = 30, int(rng.integers(2, 11))
    users, wanted = _groups(rng, rows, width)
    lens = _lens(rng, rows)
    centre = rng.uniform(-40.0, 40.0, size=(rows, 2))
    keep = worst_candidates(users, centre, wanted, None, lens)
    hull_only = worst_candidates(users, centre, wanted, None)
    assert not np.any(keep & ~wanted) and np.all(keep.any(axis=1))
    a, ra, b, rb = lens
    for m in range(rows):
        # Points of the lens: samples of disk a kept where they are in disk b, plus the corners.
        angle = rng.uniform(0.0, 2 * np.pi, size=4000)
        length = ra[m] * np.sqrt(rng.uniform(size=4000))
        length[:1000] = ra[m]
        points = a[m] + np.stack([np.cos(angle), np.sin(angle)], axis=1) * length[:, None]
        points = points[np.linalg.norm(points - b[m], axis=1) <= rb[m]]
        if not len(points):
            continue
        full = _farthest(users[m : m + 1], wanted[m : m + 1], points)
        kept = _farthest(users[m : m + 1], keep[m : m + 1], points)
        np.testing.assert_allclose(kept, full, rtol=1e-12, atol=0.0)
    assert np.sum(keep) < np.sum(hull_only)  # the lens prunes more than the hull


def test_a_narrow_lens_keeps_only_the_far_side() -> None:
    users = np.array([[[-10.0, 0.0], [10.0, 0.0], [0.0, 10.0]]])
    wanted = np.ones((1, 3), dtype=bool)
    # The point stays within 1 m of (0, -30): (0, 10) is the farthest from all of it.
    lens = (np.array([[0.0, -30.0]]), np.array([1.0]), np.array([[0.0, -30.5]]), np.array([3.0]))
    keep = worst_candidates(users, np.array([[0.0, -30.0]]), wanted, None, lens)
    assert keep.tolist() == [[False, False, True]]
    # Reaching x = +-20 both lower corners can be the farthest from some point.
    lens = (np.array([[0.0, -30.0]]), np.array([40.0]), np.array([[0.0, -60.0]]), np.array([50.0]))
    keep = worst_candidates(users, np.array([[0.0, -30.0]]), wanted, None, lens)
    assert keep.tolist() == [[True, True, True]]


def test_a_clarabel_that_wants_scipy_matrices_gets_them(monkeypatch: pytest.MonkeyPatch) -> None:
    """The step hands Clarabel list-backed CSC data; one that rejects it gets scipy's type,
    and the step is the same."""
    problem = problem_from_request(paper_request(3))
    q = straight_line(problem)
    power = _slackened(problem, q, evaluate(problem, q).power_w, 1e-2)
    direct = _socp_call(problem, q, power, 2.0)
    real = _socp.clarabel.DefaultSolver
    seen: list[str] = []

    def scipy_only(p, lin, a, b, cones, settings):  # type: ignore[no-untyped-def]
        if not isinstance(a, sparse.csc_matrix) or not isinstance(p, sparse.csc_matrix):
            seen.append("rejected")
            raise TypeError("argument 'A': expected scipy.sparse.csc_matrix")
        seen.append("scipy")
        return real(p, lin, a, b, cones, settings)

    monkeypatch.setattr(_socp.clarabel, "DefaultSolver", scipy_only)
    fallback = _socp_call(problem, q, power, 2.0)
    assert seen == ["rejected", "scipy"]
    np.testing.assert_array_equal(fallback, direct)
    csc = _socp._stack_csc([_socp._speed_block(q, problem.max_step_m, 1.0)[0]], 10)
    ref = csc.to_scipy()
    assert ref.has_canonical_format and ref.nnz == csc.nnz and ref.shape == csc.shape
