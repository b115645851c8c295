r"""Grey-scale dilation of a lattice by a disk, exact, for the receding searches.

:func:`disk_dilation` equals :func:`planner.lattice.disk_max` (and
``scipy.ndimage.maximum_filter`` with the disk footprint) to the last bit: a
max is exact, so any decomposition of the footprint into pieces whose union
it is gives the same result.  Here the pieces are the rectangles of the
footprint's staircase, each a separable pair of running maxima (linear time
in the grid whatever the radius), a handful of scipy calls per dilation.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import ndimage

from planner.model import FloatArray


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


def disk_dilation(values: FloatArray, reach_cells: float) -> FloatArray:
    """Max of ``values`` over the disk of ``reach_cells`` around every cell (``-inf`` off the
    grid), as :func:`planner.lattice.disk_max`: the disk is the union of the rectangles of
    :func:`_staircase`, each a separable pair of running maxima (a max is exact, so the
    result is the same to the last bit)."""
    # Into preallocated outputs: scipy then skips building (and zeroing) a fresh array on
    # each call, a large part of a call's cost at these sizes; the same values.
    out: FloatArray | None = None
    rows = np.empty(values.shape)
    rect = np.empty(values.shape)
    for w, d in _staircase(reach_cells):
        ndimage.maximum_filter1d(
            values, 2 * w + 1, axis=1, output=rows, mode="constant", cval=-np.inf
        )
        target = rect if out is not None else np.empty(values.shape)
        ndimage.maximum_filter1d(
            rows, 2 * d + 1, axis=0, output=target, mode="constant", cval=-np.inf
        )
        out = target if out is None else np.maximum(out, rect, out=out)
    assert out is not None
    return out
