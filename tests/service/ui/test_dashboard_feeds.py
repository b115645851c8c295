"""The dashboard's view of a wall session (issue 23): users' latest fixes, their ages, the
stale ones greyed, and the feed's state; in the system Chromium against ``skycast serve``."""

from __future__ import annotations

import re
import time
from typing import Any

import httpx

from tests.service.feeds.helpers import wall_session
from tests.service.ui.conftest import Console, Served, screenshot
from tests.service.ui.test_dashboard import open_view

ROWS = """() => Array.from(document.querySelectorAll('#session-feed-table tbody tr')).map((r) =>
    ({cells: Array.from(r.cells).map((c) => c.textContent),
      stale: r.classList.contains('stale')}))"""


def test_a_wall_session_shows_each_users_fix_and_age_and_greys_the_stale(
    page: Any, served: Served, console: Console
) -> None:
    body = wall_session(slots=6, speedup=0.05, max_age_s=30.0)  # slots of 33 s: none decided
    sid = httpx.post(f"{served.url}/v1/sessions", json=body, headers=served.auth()).json()["id"]
    now = time.time()
    positions = [
        {"user": "g1-u1", "position_m": [5.0, 1.0], "time": now, "accuracy_m": 3.0},
        {"user": "g2-u1", "position_m": [-5.0, 2.0], "time": now - 20},
        {"user": "g3-u1", "lat": 48.8567, "lon": 2.3523, "accuracy_m": 400.0},
    ]
    answer = httpx.post(
        f"{served.url}/v1/sessions/{sid}/positions",
        json={"positions": positions},
        headers=served.auth(),
    ).json()
    assert answer["taken"] == 3
    open_view(page, served, f"sessions/{sid}", "session")
    page.wait_for_selector("#session-feed:not([hidden]) #session-feed-table tbody tr")
    rows = {r["cells"][0]: r for r in page.evaluate(ROWS)}
    assert len(rows) == 15  # the whole roster, reporting or not
    assert rows["g1-u1"]["cells"][1:3] == ["g1", "skycast"] and not rows["g1-u1"]["stale"]
    assert rows["g1-u1"]["cells"][4] == "3 m" and rows["g1-u1"]["cells"][5] == "yes"
    assert rows["g3-u1"]["stale"] and rows["g3-u1"]["cells"][5] == "inaccurate"
    assert rows["g1-u2"]["stale"] and rows["g1-u2"]["cells"][3:] == ["never", "", "no_fix"]
    age = float(rows["g2-u1"]["cells"][3].split()[0])
    assert 19 <= age < 60 and not rows["g2-u1"]["stale"]
    state = page.text_content("#session-feed-state")
    # The next deadline: slot 1, or later on a machine slow enough that one already passed.
    assert "2 of 15 fresh" in state and "MQTT disabled" in state
    assert re.search(r"\bslot \d+ at ", state), state
    screenshot(page, "wall-session-users.png")
    httpx.delete(f"{served.url}/v1/sessions/{sid}", headers=served.auth())
