r"""The system model of Section II (``systemmodelproblemformulation``), as pure functions.

Conventions
-----------
* Positions are metres in a local east-north frame; ``q`` has shape ``(N+1, 2)``
  (breaking points ``q[0..N]``), user positions have shape ``(N, G, U, 2)``:
  slot ``n = 1..N`` is row ``n-1`` and uses breaking point ``q[n]``.
  Groups with fewer than ``U`` users are padded by repeating one of their own
  users (which leaves the worst-user distance unchanged); a group with no user
  in a slot is marked ``False`` in ``present`` (shape ``(N, G)``).
* Gains are normalised by the noise power: the *normalised gain* of group g is

  .. math:: a_g[n] = \frac{\hat h_g[n]}{\sigma^2}
            = \frac{\gamma_0}{L_g[n]}, \qquad
            L_g[n] = H^2 + \max_{u} \lVert q[n] - r_{g,u}[n] \rVert^2,
            \qquad \gamma_0 = \mu_0 / \sigma^2,

  (eqs. ``pathlossmodel``, ``channelpowergain``) so that the rate needs no
  tiny numbers: ``C_g = log2(1 + p_g a_g / (a_g I_g + 1))``.
* Rates are bit/s/Hz (``log2``).  The paper writes ``ln``; the two objectives
  differ by the constant factor ``ln 2``, so the optimisation is the same and
  only the unit of the minimum rates changes.
"""

from __future__ import annotations

import functools
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


class GainModel(Protocol):
    """What :func:`normalised_gains` asks of a channel (:class:`planner.channel.ChannelModel`).

    A protocol rather than an import, so that this module stays at the bottom
    of the planner's imports: :mod:`planner.channel` builds on it, not the
    other way round.
    """

    @property
    def free_space(self) -> bool: ...

    def gains(
        self, gamma0: float, altitude_m: FloatArray | float, sq_range_m2: FloatArray
    ) -> FloatArray: ...


def db_to_linear(value_db: float) -> float:
    """Convert a power ratio (or a power in dBW) from decibels to linear units."""
    return float(10.0 ** (value_db / 10.0))


def horizontal_sq_distance(points: FloatArray, users: FloatArray) -> FloatArray:
    r"""Squared horizontal distances :math:`\lVert q[n] - r_{g,u}[n]\rVert^2`.

    Parameters
    ----------
    points : (..., 2) UAV positions, broadcast against the leading axes of
        ``users`` after inserting the group and user axes.
    users : (..., G, U, 2) user positions.

    Returns
    -------
    (..., G, U) squared distances in m².
    """
    diff = users - points[..., None, None, :]
    return np.asarray(np.einsum("...k,...k->...", diff, diff))


def worst_sq_range(
    points: FloatArray, users: FloatArray, altitude_m: float | FloatArray
) -> FloatArray:
    r""":math:`L_g = H^2 + \max_u \lVert q - r_{g,u} \rVert^2`, shape ``(..., G)``."""
    # Written per axis: on small arrays this is several times faster than a reduction
    # over the last axis, and this sits in the inner loop of every search.
    dx = users[..., 0] - points[..., 0, None, None]
    dy = users[..., 1] - points[..., 1, None, None]
    dx *= dx
    dy *= dy
    dx += dy
    return np.asarray(altitude_m**2 + max_last_axis(dx))


#: Widest last axis that :func:`max_last_axis` folds slice by slice.
FOLD_WIDTH = 64


def max_last_axis(values: FloatArray) -> FloatArray:
    """``values.max(axis=-1)``, the same to the last bit (a max is exact), faster on a short axis.

    numpy reduces a short contiguous last axis (the users of a group, a handful)
    an order of magnitude slower than it combines whole strided slices, so the
    slices are folded with ``np.maximum`` (NaN propagates either way).
    """
    width = values.shape[-1]
    if width == 0 or width > FOLD_WIDTH:
        return np.asarray(values.max(axis=-1))
    out = values[..., 0].copy()
    for u in range(1, width):
        np.maximum(out, values[..., u], out=out)
    return out


def normalised_gains(
    points: FloatArray,
    users: FloatArray,
    present: BoolArray,
    altitude_m: float | FloatArray,
    gamma0: float,
    channel: GainModel | None = None,
) -> FloatArray:
    r"""Normalised worst-user gains :math:`a_g = \gamma_0 / L_g` (0 for an empty group).

    ``points`` has shape ``(N, 2)`` (breaking points q[1..N]) or any shape
    ``(..., 2)`` that broadcasts against ``users[..., :, :, :]``.  ``channel``
    (issue 12, :mod:`planner.channel`) replaces the free-space gain; its gain
    falls with the distance, so the farthest user is the one of least gain.
    """
    if channel is not None and not channel.free_space:
        gains = channel.gains(gamma0, altitude_m, worst_sq_range(points, users, altitude_m))
        return gains if present.all() else np.where(present, gains, 0.0)
    gains = gamma0 / worst_sq_range(points, users, altitude_m)
    if present.all():
        return gains
    return np.where(present, gains, 0.0)


def interference(gains: FloatArray, power_w: FloatArray) -> FloatArray:
    r"""Normalised interference :math:`a_g \sum_{j \in O_g} p_j`.

    Eqs. ``interference`` and ``ordering``.

    :math:`O_g = \{ j : \hat h_j > \hat h_g \}`, and on an exact tie
    :math:`\hat h_j = \hat h_g` the group of lower index counts as the stronger
    (:math:`j < g \Rightarrow j \in O_g`): the SIC order is a total order, the one
    :func:`planner.power.optimal_power` sorts by.  Read with the strict inequality
    alone, two groups of equal gain would not interfere with each other, which no
    receiver achieves (a user of g cannot cancel j's signal, sent at the rate j's
    users decode it without g's interference, while hearing g's) and which would put
    the achieved rates above the closed form that the certified bounds build on.
    Off exact ties the two readings are the same, to the bit.
    """
    stronger = sic_stronger(gains)
    return np.asarray(gains * np.einsum("...gj,...j->...g", stronger.astype(np.float64), power_w))


def sic_stronger(gains: FloatArray) -> BoolArray:
    """``[..., g, j]``: whether j is in :math:`O_g` (j decoded after g, so g hears it): the
    larger gain, or on an exact tie the lower index (:func:`interference`)."""
    ga, gb = gains[..., None, :], gains[..., :, None]  # j's gain, g's gain
    return np.asarray((ga > gb) | ((ga == gb) & _lower_index(gains.shape[-1])))


@functools.lru_cache(maxsize=64)
def _lower_index(groups: int) -> BoolArray:
    """``[g, j]``: j < g, the tie-break of the SIC order (read-only, cached per size)."""
    mask = np.tri(groups, groups, -1, dtype=bool)
    mask.setflags(write=False)
    return mask


def rates_bps_hz(gains: FloatArray, power_w: FloatArray) -> FloatArray:
    r"""Multicast rates in bit/s/Hz.

    .. math:: C_g = \log_2\!\left(1 + \frac{p_g a_g}{a_g \sum_{j\in O_g} p_j + 1}\right)


    Eq. ``achievable multicast capacity`` in bit/s/Hz; ``gains`` and ``power_w``
    have the same shape ``(..., G)``.
    """
    return np.log2(1.0 + power_w * gains / (interference(gains, power_w) + 1.0))


def planar_norm(vectors: FloatArray) -> FloatArray:
    """``np.linalg.norm(vectors, axis=-1)`` of planar vectors ``(..., 2)``, the same floats.

    numpy's norm is ``sqrt(add.reduce(v * v, axis=-1))``, and a sum of two terms is
    ``x^2 + y^2`` whatever the order; written per coordinate it skips numpy's slow
    reduction along a short last axis (on a search's lattice about four times faster).
    """
    x = vectors[..., 0] * vectors[..., 0]
    x += vectors[..., 1] * vectors[..., 1]
    return np.asarray(np.sqrt(x))


def segment_lengths(breaking_points_m: FloatArray) -> FloatArray:
    r""":math:`\lVert q[n] - q[n-1] \rVert`, n = 1..N (eq. ``speed``)."""
    return planar_norm(breaking_points_m[1:] - breaking_points_m[:-1])
