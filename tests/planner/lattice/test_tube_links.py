"""The tube's links on patch grids (lattice.search._links_patches) equal the plain kernel."""

from __future__ import annotations

import numpy as np
import pytest

from planner.lattice.search import TUBE_BLOCK_ELEMENTS, _links, _links_many, _patch_offsets


@pytest.mark.parametrize("slots", [2, 3, 7, 2 + TUBE_BLOCK_ELEMENTS // 81**2 * 3])
def test_patch_links_equal_the_plain_links(slots: int) -> None:
    rng = np.random.default_rng(slots)
    offsets, centre = _patch_offsets()
    step = 1.7
    seen = []
    for patch in (0.05, 0.9, 4.0):
        q = np.cumsum(rng.normal(scale=0.8, size=(slots, 2)), axis=0)
        q[1] = q[0] + [step, 0.0]  # moves exactly at the limit, and a signed zero
        q[0, 0] = -0.0
        cand = q[:, None, :] + patch * offsets[None]
        cand[:, centre] = q
        got = _links_many(cand[None], step)[0]
        np.testing.assert_array_equal(got, _links(cand, step))
        seen.append(got)
    every = np.concatenate(seen)
    assert every.any() and not every.all()
