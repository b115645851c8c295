"""Issue 25 in a real browser: the plan-flight view draws every vehicle of a fleet flight.

Three in-process mocks (homes at their UAVs' q[0]) are the vehicles of a ``skycast serve``;
a stored fleet plan (the CONTRACTS shape) is flown, and the page at ``#/plans/{id}/flight``
shows one marker and one track per vehicle, each labelled with its UAV's name, from
``WS /v1/plans/{id}/flight/telemetry``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack
from typing import Any

import httpx
import pytest

from mavlink_bridge import MockAutopilot
from service.db import Repository, make_engine
from tests.service.conftest import TOKEN
from tests.service.fleet_helpers import NAMES, fleet_plan_parts, homes, lanes
from tests.service.flight_helpers import flight_body, wait_state
from tests.service.ui.conftest import (
    Console,
    Served,
    screenshot,
    start_serve,
    stop_serve,
    token_context,
)

POINTS = lanes(6, step_m=10.0)


@pytest.fixture(scope="module")
def fleet_served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Served, str]]:
    """``skycast serve`` with three mocks (vehicles v1..v3) and a stored fleet plan."""
    tmp = tmp_path_factory.mktemp("ui-fleet")
    with ExitStack() as stack:
        mocks = [
            stack.enter_context(
                MockAutopilot(
                    listen="tcp:127.0.0.1:0", speedup=10.0, boot_time_s=0.3, home=home, system_id=i
                )
            )
            for i, home in enumerate(homes(POINTS).values(), start=1)
        ]
        served = start_serve(
            tmp, token=TOKEN, vehicles={f"v{i}": m.connection for i, m in enumerate(mocks, 1)}
        )
        try:
            engine = make_engine(f"sqlite:///{tmp / 'skycast.db'}")
            repo = Repository(engine)
            request, result = fleet_plan_parts(POINTS)
            plan_id = repo.create_plan("global", request, result).id
            repo.dispose()
            yield served, plan_id
        finally:
            stop_serve(served)


def test_the_plan_flight_view_shows_every_vehicle_labelled_with_its_uav(
    chromium: Any, fleet_served: tuple[Served, str]
) -> None:
    served, pid = fleet_served
    console = Console()
    context = token_context(chromium)
    page = context.new_page()
    page.set_default_timeout(20_000)
    page.on("console", console.on_console)
    page.on("pageerror", console.on_error)
    try:
        # The page (and plotly.js) loaded first: the flight is a few seconds long.
        page.goto(f"{served.url}/ui/", timeout=120_000)  # plotly.js parsed: seconds if loaded
        page.wait_for_selector("body[data-ready]", timeout=120_000)
        with httpx.Client(base_url=served.url, headers=served.auth(), timeout=60) as client:
            body = flight_body("x", speedup=5.0, stall_slots=200)
            del body["vehicle"]
            body["vehicles"] = {uav: f"v{i}" for i, uav in enumerate(NAMES, start=1)}
            started = client.post(f"/v1/plans/{pid}/flight", json=body)
            assert started.status_code == 202, started.text
            page.evaluate("(hash) => { location.hash = hash; }", f"#/plans/{pid}/flight")
            page.wait_for_selector("body[data-ready=fleet]")
            page.wait_for_function(
                """(names) => { const d = document.getElementById('fleet-map').data || [];
                     const of = (kind) => d.filter((t) => t.meta && t.meta.kind === kind);
                     const uavs = (kind) => of(kind).map((t) => t.meta.uav).sort().join();
                     return uavs('fleet_vehicle') === names.join()
                       && uavs('fleet_track') === names.join()
                       && of('fleet_track').every((t) => t.x.length >= 3); }""",
                arg=list(NAMES),
                timeout=30_000,
            )
            view = wait_state(client, f"/v1/plans/{pid}/flight", {"done"}, timeout_s=60)
            assert view["fleet"] is True
            page.locator("#fleet-facts").filter(has_text="done").wait_for(timeout=15_000)
        markers = page.evaluate(
            """() => document.getElementById('fleet-map').data
                 .filter((t) => t.meta && t.meta.kind === 'fleet_vehicle')
                 .map((t) => ({uav: t.meta.uav, text: Array.from(t.text),
                                vehicle: t.meta.vehicle}))"""
        )
        assert sorted((m["uav"], m["text"][0], m["vehicle"]) for m in markers) == [
            (uav, uav, f"v{i}") for i, uav in enumerate(NAMES, start=1)
        ]
        rows = page.locator("#fleet-table tbody tr").all_inner_texts()
        assert len(rows) == 3 and all("done" in r for r in rows), rows
        # The labels are drawn as SVG text on the map.
        labels = page.evaluate(
            "() => Array.from(document.querySelectorAll('#fleet-map text'), (t) => t.textContent)"
        )
        assert all(uav in labels for uav in NAMES), labels
        screenshot(page, "fleet-flight.png")
        assert console.errors == [], console.errors
    finally:
        context.close()
