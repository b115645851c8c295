r"""Grey-scale dilation of a lattice by a disk, exact, for the receding searches.

:func:`disk_dilation` equals :func:`planner.lattice.search.disk_max` (and
``scipy.ndimage.maximum_filter`` with the disk footprint) to the last bit: a
max is exact, so any decomposition of the footprint into pieces whose union
it is gives the same result.  Here the pieces are the rectangles of the
footprint's staircase, each the max of a few blocks of a two-dimensional sparse
table of numpy maxima over shifted slices (a few microseconds each at
the receding lattices' sizes, where a scipy filter call costs ~10).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from planner import _jit
from planner.lattice._kernels import row_dilation
from planner.model import FloatArray, IntArray


@functools.lru_cache(maxsize=32)
def _staircase(reach_cells: float) -> tuple[tuple[int, int], ...]:
    """The disk footprint ``ii**2 + jj**2 <= reach**2`` as a union of centred rectangles
    ``|jj| <= w, |ii| <= d``: one per corner of its staircase."""
    r = math.floor(reach_cells)
    widths = [math.isqrt(math.floor(reach_cells**2 - di * di)) for di in range(r + 1)]
    # Guard the integer square root against rounding of the real radius.
    widths = [w - (w * w + di * di > reach_cells**2) for di, w in enumerate(widths)]
    corners = [(w, d) for d, w in enumerate(widths) if d == r or widths[d + 1] < w]
    return tuple(corners)


@functools.lru_cache(maxsize=32)
def _row_widths(reach_cells: float) -> IntArray:
    """The half-width of every row ``di = -r..r`` of the footprint (read-only), from
    :func:`_staircase`: row ``di`` is in every rectangle with ``d >= |di|``, the widest
    of them the first."""
    corners = _staircase(reach_cells)
    r = max(d for _, d in corners)
    widths = np.array(
        [next(w for w, d in corners if d >= abs(di)) for di in range(-r, r + 1)], dtype=np.intp
    )
    widths.flags.writeable = False
    return widths


def disk_dilation(values: FloatArray, reach_cells: float) -> FloatArray:
    """Max of ``values`` over the disk of ``reach_cells`` around every cell (``-inf`` off the
    grid), as :func:`planner.lattice.search.disk_max`: the disk is the union of the rectangles of
    :func:`_staircase` (a max is exact, so the result is the same to the last bit).

    A two-dimensional sparse table: the maxima over blocks of ``2**a x 2**b`` cells by
    doubling, then each rectangle as the max of (at most) four overlapping blocks.  Whole-
    array numpy maxima over shifted slices cost a fraction of a scipy filter call at the
    receding lattices' sizes."""
    if _jit.enabled():
        result = np.empty(values.shape)
        widths = _row_widths(reach_cells)
        row_dilation(np.ascontiguousarray(values, dtype=np.float64), widths, result)
        return result
    corners = _staircase(reach_cells)
    n0, n1 = values.shape
    pad0, pad1 = max(d for _, d in corners), max(w for w, _ in corners)
    padded = np.full((n0 + 2 * pad0, n1 + 2 * pad1), -np.inf)
    padded[pad0 : pad0 + n0, pad1 : pad1 + n1] = values
    # blocks[(a, b)][i, j]: the max of padded[i : i + 2**a, j : j + 2**b].
    blocks = {(0, 0): padded}
    for w, d in corners:
        b, a = (2 * w + 1).bit_length() - 1, (2 * d + 1).bit_length() - 1
        for bb in range(1, b + 1):
            if (0, bb) not in blocks:
                t, k = blocks[(0, bb - 1)], 2 ** (bb - 1)
                blocks[(0, bb)] = np.maximum(t[:, :-k], t[:, k:])
        for aa in range(1, a + 1):
            if (aa, b) not in blocks:
                t, k = blocks[(aa - 1, b)], 2 ** (aa - 1)
                blocks[(aa, b)] = np.maximum(t[:-k], t[k:])
    out: FloatArray | None = None
    for w, d in corners:
        b, a = (2 * w + 1).bit_length() - 1, (2 * d + 1).bit_length() - 1
        t = blocks[(a, b)]
        rows = sorted({pad0 - d, pad0 + d + 1 - 2**a})
        cols = sorted({pad1 - w, pad1 + w + 1 - 2**b})
        for i in rows:
            for j in cols:
                piece = t[i : i + n0, j : j + n1]
                out = piece.copy() if out is None else np.maximum(out, piece, out=out)
    assert out is not None
    return out
