"""Wall sessions on the paper's platform, its users reporting under ids ``g1-u1`` ..."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pymap3d

from tests.service.conftest import paper_request, session_request

ORIGIN = {"lat_deg": 48.8566, "lon_deg": 2.3522, "alt_m": 35.0}


def roster() -> list[dict[str, str]]:
    return [
        {"user": f"{g['name']}-{u['name']}", "group": g["name"]}
        for g in paper_request()["groups"]
        for u in g["users"]
    ]


def user_positions() -> dict[str, list[float]]:
    """Each roster user's paper position (east-north metres)."""
    return {
        f"{g['name']}-{u['name']}": list(u["position_m"])
        for g in paper_request()["groups"]
        for u in g["users"]
    }


def geodetic(position_m: list[float]) -> tuple[float, float]:
    """A local position as (lat, lon) around :data:`ORIGIN`."""
    lat, lon, _ = pymap3d.enu2geodetic(
        position_m[0], position_m[1], 0.0, ORIGIN["lat_deg"], ORIGIN["lon_deg"], ORIGIN["alt_m"]
    )
    return float(lat), float(lon)


def wall_session(slots: int = 4, speedup: float = 4.0, **over: Any) -> dict[str, Any]:
    body = session_request(slots=slots)
    body.update(
        clock="wall", clock_speedup=speedup, lead_s=0.5, roster=roster(), origin=dict(ORIGIN)
    )
    body.update(over)
    return body


def wait_until(check: Callable[[], bool], timeout_s: float, step_s: float = 0.05) -> bool:
    """Poll ``check`` until it is true or ``timeout_s`` passed (a bounded loop)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if check():
            return True
        time.sleep(step_s)
    return check()
