"""User mobility for simulations (Section IV): random way point and Poisson-varying groups.

Random way point (the paper's model): in every slot each user picks one of
the eight directions ``0, pi/4, ..., 7pi/4`` uniformly and a speed uniform in
``[v1, v2]`` m/s, and moves ``speed * slot_duration`` metres.  A move that
would leave the area (a disk) is redrawn among the directions that keep the
user inside, or the user stays put if none does.

Poisson-varying groups: from slot 2 on, the size of each group is drawn
from a Poisson law of rate ``lambda``; existing users keep moving, newcomers
appear uniformly in the area and the surplus leave (the most recent first).

Slot 1 uses the initial positions; every later slot moves the users once.
Everything is drawn from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.model import FloatArray

DIRECTIONS = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], axis=-1)


@dataclass(frozen=True)
class Area:
    """A disk the users stay in."""

    centre_m: FloatArray
    radius_m: float

    def uniform(self, rng: np.random.Generator, count: int) -> FloatArray:
        r = self.radius_m * np.sqrt(rng.uniform(size=count))
        theta = rng.uniform(0.0, 2 * np.pi, size=count)
        return self.centre_m + np.stack([r * np.cos(theta), r * np.sin(theta)], axis=-1)


def rwp_step(
    rng: np.random.Generator,
    positions_m: FloatArray,
    speed_mps: tuple[float, float],
    slot_s: float,
    area: Area,
) -> FloatArray:
    """Move every user ``(U, 2)`` once (random way point, see module docstring)."""
    if len(positions_m) == 0:
        return positions_m.copy()
    moved = positions_m.copy()
    dist = rng.uniform(speed_mps[0], speed_mps[1], size=len(positions_m)) * slot_s
    choice = rng.integers(0, 8, size=len(positions_m))
    for u in range(len(positions_m)):
        trial = positions_m[u] + dist[u] * DIRECTIONS
        from_centre = np.linalg.norm(trial - area.centre_m, axis=-1)
        now = np.linalg.norm(positions_m[u] - area.centre_m)
        ok = (from_centre <= area.radius_m) | (from_centre <= now)
        if ok[choice[u]]:
            moved[u] = trial[choice[u]]
        elif ok.any():
            moved[u] = trial[rng.choice(np.flatnonzero(ok))]
    return moved


def simulate_tracks(
    rng: np.random.Generator,
    initial_m: list[FloatArray],
    slots: int,
    slot_s: float,
    speed_mps: tuple[float, float],
    area: Area,
    poisson_rate: float | None = None,
) -> list[list[FloatArray]]:
    """Realised positions ``tracks[n][g] -> (U_ng, 2)`` for slots 1..N (row n-1)."""
    current = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in initial_m]
    tracks = [[p.copy() for p in current]]
    for _ in range(1, slots):
        current = [rwp_step(rng, p, speed_mps, slot_s, area) for p in current]
        if poisson_rate is not None:
            resized = []
            for p in current:
                size = int(rng.poisson(poisson_rate))
                if size <= len(p):
                    resized.append(p[:size])
                else:
                    resized.append(np.vstack([p, area.uniform(rng, size - len(p))]))
            current = resized
        tracks.append([p.copy() for p in current])
    return tracks


#: One user's position in one slot, or ``None`` when the user is absent (JSON ``null``).
MaybePoint = list[float] | None


def user_tracks_json(tracks: list[list[FloatArray]]) -> list[list[list[MaybePoint]]]:
    """Realised tracks as ``tracks_m[n][g][k]``: user k of group g in slot n, or ``None``.

    Users are indexed by identity (order of first appearance), so column k of
    every slot is the same person; ``None`` means that person is absent in
    slot n, as a ``null`` entry of a request's ``track_m``.  Identities follow
    :func:`simulate_tracks`: from one slot to the next the first
    ``min(U_{n-1}, U_n)`` users are the ones who stayed, the others are
    newcomers.  Present users keep their order, so the users present in a
    slot, in identity order, are exactly ``tracks[n][g]``.
    """
    if not tracks:
        return []
    n_groups = len(tracks[0])
    ids: list[list[list[int]]] = []  # ids[n][g]: identity of each present user
    next_id = [0] * n_groups
    for n, slot in enumerate(tracks):
        row: list[list[int]] = []
        for g, users in enumerate(slot):
            stay = ids[n - 1][g][: len(users)] if n else []
            fresh = list(range(next_id[g], next_id[g] + len(users) - len(stay)))
            next_id[g] += len(fresh)
            row.append(stay + fresh)
        ids.append(row)
    out: list[list[list[MaybePoint]]] = []
    for n, slot in enumerate(tracks):
        row_json: list[list[MaybePoint]] = []
        for g, users in enumerate(slot):
            column: list[MaybePoint] = [None] * next_id[g]
            for k, point in zip(ids[n][g], np.asarray(users).reshape(-1, 2), strict=True):
                column[k] = [float(point[0]), float(point[1])]
            row_json.append(column)
        out.append(row_json)
    return out


def present_users(tracks_m: list[list[list[MaybePoint]]]) -> list[list[FloatArray]]:
    """The inverse of :func:`user_tracks_json`: ``tracks[n][g] -> (U_ng, 2)`` present users."""
    return [
        [
            np.array([p for p in users if p is not None], dtype=np.float64).reshape(-1, 2)
            for users in slot
        ]
        for slot in tracks_m
    ]
