"""Shared factories for planner tests: the paper's scenario (Section VI) as requests."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from planner import _jit


def paper_request(
    seed: int,
    *,
    groups: int = 3,
    users: int = 5,
    slots: int = 6,
    duration_s: float = 10.0,
    method: str = "global",
    start: tuple[float, float] = (-40.0, 0.0),
    end: tuple[float, float] = (40.0, 0.0),
    min_rate: float = 0.25,
    max_power_w: float = 2.0,
    radius_m: float = 50.0,
) -> dict[str, Any]:
    """Section VI: users uniform in a disk of 50 m, P_max 2 W, sigma^2 -90 dBW, H 25 m,
    V_max 10 m/s, mu0 -30 dB."""
    rng = np.random.default_rng(seed)
    out = []
    for g in range(groups):
        r = radius_m * np.sqrt(rng.uniform(size=users))
        theta = rng.uniform(0.0, 2 * np.pi, users)
        out.append(
            {
                "name": f"g{g + 1}",
                "min_rate_bps_hz": min_rate,
                "users": [
                    {
                        "name": f"u{u + 1}",
                        "position_m": [
                            float(r[u] * np.cos(theta[u])),
                            float(r[u] * np.sin(theta[u])),
                        ],
                    }
                    for u in range(users)
                ],
            }
        )
    return {
        "uav": {
            "start_m": list(start),
            "end_m": list(end),
            "altitude_m": 25.0,
            "max_speed_mps": 10.0,
            "max_power_w": max_power_w,
        },
        "horizon": {"duration_s": duration_s, "slots": slots},
        "channel": {"ref_gain_db": -30.0, "noise_power_dbw": -90.0},
        "groups": out,
        "solver": {"method": method},
    }


@pytest.fixture
def make_request():
    return paper_request


def both(func: Any, *args: Any, **kwargs: Any) -> tuple[Any, Any]:
    """``func(*args, **kwargs)`` on the numpy twins, then on the compiled kernels (the
    switch restored after): the pair a kernel test compares."""
    with _jit.switched(False):
        twin = func(*args, **kwargs)
    with _jit.switched(True):
        compiled = func(*args, **kwargs)
    return twin, compiled

