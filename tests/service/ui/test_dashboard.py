"""The dashboard in a real browser (system Chromium via Playwright) against ``skycast serve``.

Every check reads what the page drew: Plotly keeps each drawn figure's traces on
its element (``div.data``), and the breaking-point labels are SVG text.
"""

from __future__ import annotations

import contextlib
import json
import time
from typing import Any

import httpx
import pytest
from pymavlink import mavutil
from shapely import LineString, Point

from tests.service.conftest import TOKEN, paper_request, session_request, slot_body
from tests.service.ui.conftest import Console, Served, screenshot, token_context

TRACES = """(id) => document.getElementById(id).data.map((t) => ({
    kind: t.meta && t.meta.kind, group: (t.meta && t.meta.group) || null,
    users: (t.meta && t.meta.users) || [], x: Array.from(t.x || []), y: Array.from(t.y || []),
    text: t.text || null}))"""


def traces(page: Any, element_id: str) -> list[dict[str, Any]]:
    result: list[dict[str, Any]] = page.evaluate(TRACES, element_id)
    return result


def kinds(items: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [t for t in items if t["kind"] == kind]


def route_count(page: Any, element_id: str) -> int:
    count: int = page.evaluate(
        """(id) => { const d = document.getElementById(id).data;
           const r = d && d.find((t) => t.meta && t.meta.kind === 'route');
           return r ? r.x.length : -1; }""",
        element_id,
    )
    return count


def fact(page: Any, element_id: str, name: str) -> str:
    """The value shown beside ``name`` in a header of facts."""
    value: str = page.evaluate(
        """([id, name]) => { for (const d of document.querySelectorAll(`#${id} div`))
             if (d.querySelector('dt').textContent === name)
               return d.querySelector('dd').textContent;
             return null; }""",
        [element_id, name],
    )
    return value


def open_view(page: Any, served: Served, fragment: str, ready: str) -> None:
    """Go to a view by its hash route (the page is not reloaded) and wait until it is drawn."""
    assert page.url.startswith(f"{served.url}/ui/")
    page.evaluate(
        """(hash) => { document.body.dataset.ready = "";
             if (location.hash === hash) window.dispatchEvent(new HashChangeEvent("hashchange"));
             else location.hash = hash; }""",
        f"#/{fragment}",
    )
    page.wait_for_selector(f"body[data-ready={ready}]")


def test_the_example_submitted_through_the_form_is_drawn(
    page: Any, served: Served, console: Console
) -> None:
    open_view(page, served, "new", "new")
    page.wait_for_function("document.getElementById('editor').value.includes('min_rate_bps_hz')")
    example = json.loads(page.input_value("#editor"))
    assert example == paper_request() | {"solver": {"method": "global"}}
    page.get_by_role("button", name="Solve plan").click()
    page.wait_for_url("**/ui/#/plans/*", timeout=60_000)
    page.wait_for_selector("body[data-ready=plan]")
    plan_id = page.url.rsplit("/", 1)[1]
    plan = httpx.get(f"{served.url}/v1/plans/{plan_id}", headers=served.auth()).json()
    slots = example["horizon"]["slots"]

    drawn = traces(page, "plan-map")
    (route,) = kinds(drawn, "route")
    assert route["text"] == [f"q{n}" for n in range(slots + 1)]
    assert [[x, y] for x, y in zip(route["x"], route["y"], strict=True)] == plan[
        "breaking_points_m"
    ]
    labels = page.locator("#plan-map .textpoint text").all_text_contents()
    assert labels == [f"q{n}" for n in range(slots + 1)]
    users = {g["name"]: sorted(u["name"] for u in g["users"]) for g in example["groups"]}
    drawn_users: dict[str, list[str]] = {}
    for t in kinds(drawn, "users"):
        drawn_users.setdefault(t["group"], []).extend(t["users"])
    assert {g: sorted(names) for g, names in drawn_users.items()} == users
    assert len(kinds(drawn, "start")) == len(kinds(drawn, "end")) == 1

    groups = [g["name"] for g in example["groups"]]
    rate = traces(page, "plan-rate")
    assert [t["group"] for t in kinds(rate, "rate")] == groups
    assert [t["group"] for t in kinds(rate, "min_rate")] == groups
    for t, g in zip(kinds(rate, "rate"), range(len(groups)), strict=True):
        assert t["y"] == [row[g] for row in plan["rates_bps_hz"]]
    power = traces(page, "plan-power")
    assert [t["group"] for t in kinds(power, "power")] == groups
    assert kinds(power, "pmax")[0]["y"][0] == example["uav"]["max_power_w"]
    total = traces(page, "plan-total")
    assert kinds(total, "total")[0]["y"][-1] == pytest.approx(plan["total_rate_bps_hz"])
    assert kinds(total, "upper_bound")[0]["y"][0] == plan["upper_bound_bps_hz"]
    header = page.inner_text("#plan-facts")
    assert "global" in header and plan["status"] in header and "solve time" in header
    for axis in ("east (m)", "north (m)"):
        assert (
            page.locator("#plan-map .g-xtitle, #plan-map .g-ytitle").filter(has_text=axis).count()
        )

    # lat/lon in the hover text once an origin is given (from the mission route).
    page.get_by_role("button", name="Show lat/lon").click()
    page.wait_for_function(
        """() => { const r = document.getElementById('plan-map').data
             .find((t) => t.meta && t.meta.kind === 'route');
             return r && String(r.hovertext[1]).includes('lat 47.'); }"""
    )
    with page.expect_download() as download:
        page.get_by_role("button", name="Download WPL").click()
    path = download.value.path()
    assert path is not None and path.read_text().startswith("QGC WPL 110")
    screenshot(page, "plan-view.png")


def test_a_422_shows_its_field_message_beside_the_field(
    page: Any, served: Served, console: Console
) -> None:
    console.allowed_statuses.add(422)
    open_view(page, served, "new", "new")
    page.wait_for_function("document.getElementById('editor').value.includes('min_rate_bps_hz')")
    request = paper_request()
    request["uav"]["max_speed_mps"] = -1
    text = json.dumps(request, indent=1)
    page.fill("#editor", text)
    page.get_by_role("button", name="Solve plan").click()
    marker = page.locator(".field-error")
    marker.wait_for()
    assert marker.get_attribute("data-field") == "uav.max_speed_mps"
    assert "greater than 0" in marker.inner_text()
    line = next(i for i, s in enumerate(text.splitlines(), 1) if '"max_speed_mps"' in s)
    assert marker.get_attribute("data-line") == str(line)
    assert "uav.max_speed_mps" in page.inner_text("#form-errors")
    # The marker sits on the field's line of the editor, to its right.
    box, editor = marker.bounding_box(), page.locator("#editor").bounding_box()
    line_px = 18
    top = (
        editor["y"]
        + 8
        + (line - 1) * line_px
        - page.eval_on_selector("#editor", "e => e.scrollTop")
    )
    assert abs(box["y"] - top) < line_px


def test_the_token_prompt_asks_once_and_shows_the_401(
    chromium: Any, served: Served, console: Console
) -> None:
    console.allowed_statuses.add(401)
    context = chromium.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    page.on("console", console.on_console)
    page.on("pageerror", console.on_error)
    urls: list[str] = []
    page.on("request", lambda r: urls.append(r.url))
    try:
        page.goto(f"{served.url}/ui/")
        dialog = page.locator("#token-dialog")
        dialog.wait_for(state="visible")
        page.fill("#token-input", "wrong-token")
        page.get_by_role("button", name="Use token").click()
        page.wait_for_function("document.getElementById('token-error').textContent.length > 0")
        assert "a valid bearer token is required" in page.inner_text("#token-error")
        assert "401" in page.inner_text("#token-error")
        page.fill("#token-input", TOKEN)
        page.get_by_role("button", name="Use token").click()
        dialog.wait_for(state="hidden")
        page.wait_for_selector("body[data-ready=plans]")
        assert page.evaluate("sessionStorage.getItem('skycast.token')") == TOKEN
        # Moving around does not ask again.
        page.goto(f"{served.url}/ui/#/vehicles")
        page.wait_for_selector("body[data-ready=vehicles]")
        assert not dialog.is_visible()
    finally:
        context.close()
    assert not [u for u in urls if TOKEN in u or "wrong-token" in u]
    assert console.errors == []


def test_a_live_session_appears_slot_by_slot_in_two_browsers(
    chromium: Any, page: Any, served: Served, console: Console
) -> None:
    created = httpx.post(
        f"{served.url}/v1/sessions", json=session_request(4), headers=served.auth()
    ).json()
    sid = created["id"]
    second = token_context(chromium, viewport={"width": 700, "height": 900})
    watcher = second.new_page()
    watcher.on("pageerror", console.on_error)
    try:
        watcher.goto(f"{served.url}/ui/#/sessions/{sid}")
        open_view(page, served, f"sessions/{sid}", "session")
        for p in (page, watcher):
            p.wait_for_function(
                "(id) => { const d = document.getElementById(id).data; return d && d.length > 0; }",
                arg="session-map",
            )
            p.evaluate("window.__sameDocument = true")
        assert route_count(page, "session-map") == 1
        for n in range(1, created["slots"] + 1):
            answer = httpx.post(
                f"{served.url}/v1/sessions/{sid}/slots",
                json=slot_body(n, shift_m=3.0),
                headers=served.auth(),
                timeout=30,
            )
            assert answer.status_code == 200, answer.text
            for p in (page, watcher):
                p.wait_for_function(
                    """([id, n]) => { const r = document.getElementById(id).data
                         .find((t) => t.meta && t.meta.kind === 'route');
                         return r && r.x.length === n; }""",
                    arg=["session-map", n + 1],
                    timeout=10_000,
                )
            rates = kinds(traces(page, "session-rate"), "rate")
            assert [len(t["y"]) for t in rates] == [n] * 3
            assert rates[0]["y"][-1] == answer.json()["rates_bps_hz"][0]
            users = [t for t in kinds(traces(page, "session-map"), "users")]
            assert sum(len(t["users"]) for t in users) == 15
            if n > 1:  # every user is a track with one marker per decided slot
                assert {len(t["x"]) for t in users} == {n}
            if n == 2:
                screenshot(page, "live-session.png")
        page.wait_for_function(
            "document.getElementById('session-facts').innerText.includes('complete')"
        )
        for p in (page, watcher):
            assert p.evaluate("window.__sameDocument") is True  # no reload
        drawn = kinds(traces(page, "session-map"), "route")[0]
        history = httpx.get(f"{served.url}/v1/sessions/{sid}", headers=served.auth()).json()
        assert [list(p) for p in zip(drawn["x"], drawn["y"], strict=True)] == history[
            "breaking_points_m"
        ]
        screenshot(watcher, "live-session-narrow.png")
    finally:
        second.close()


def _set_mode(connection: str, custom_mode: int) -> None:
    """Change the mock's mode as a second ground station would (MAVLink SET_MODE)."""
    link = mavutil.mavlink_connection(connection, source_system=250)
    try:
        assert link.wait_heartbeat(timeout=10) is not None
        link.mav.set_mode_send(link.target_system, 1, custom_mode)  # CUSTOM_MODE_ENABLED
    finally:
        link.close()


def test_the_vehicle_panel_follows_the_autopilot(
    page: Any, served: Served, console: Console
) -> None:
    assert served.mock is not None
    open_view(page, served, "vehicles", "vehicles")
    card = page.locator("article.vehicle[data-name=uav1]")
    card.locator("[data-field=link] .link-ok").wait_for(timeout=15_000)
    mode = card.locator("[data-field=mode]")
    before = mode.inner_text()
    target, name = (5, "LOITER") if before != "LOITER" else (4, "GUIDED")
    _set_mode(served.mock.connection, target)
    deadline = time.monotonic() + 10
    while mode.inner_text() != name and time.monotonic() < deadline:
        page.wait_for_timeout(100)
    assert mode.inner_text() == name
    assert "disarmed" in card.locator("[data-field=armed]").inner_text()

    # Upload the example and fly it: the plan and the vehicle's position appear on the map.
    plan = httpx.post(
        f"{served.url}/v1/plans", json=paper_request(), headers=served.auth(), timeout=60
    ).json()
    origin = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
    upload = httpx.post(
        f"{served.url}/v1/vehicles/uav1/mission",
        json={"plan_id": plan["id"], "origin": origin},
        headers=served.auth(),
        timeout=60,
    )
    assert upload.status_code == 200, upload.text
    card.locator("[data-field=last_upload]").filter(has_text="verified").wait_for()
    started = httpx.post(f"{served.url}/v1/vehicles/uav1/start", headers=served.auth(), timeout=60)
    assert started.status_code == 200, started.text
    page.wait_for_function(
        """() => { const d = document.getElementById('vehicle-map').data;
             return d && d.some((t) => t.meta && t.meta.kind === 'vehicle'); }""",
        timeout=15_000,
    )
    page.wait_for_function(
        "() => document.querySelector('article[data-name=uav1] [data-field=armed]')"
        ".textContent === 'armed'"
    )
    assert route_count(page, "vehicle-map") == len(plan["breaking_points_m"])
    screenshot(page, "vehicles.png")


def test_keyboard_reaches_the_views_and_a_narrow_window_does_not_overflow(
    page: Any, served: Served, console: Console
) -> None:
    open_view(page, served, "plans", "plans")
    for _ in range(12):
        page.keyboard.press("Tab")
        if page.evaluate("document.activeElement.textContent") == "New plan":
            break
    else:
        pytest.fail("Tab never reached the 'New plan' link")
    page.keyboard.press("Enter")
    page.wait_for_selector("body[data-ready=new]")
    page.focus("#editor")
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.id") == "submit-plan"

    plan = httpx.post(
        f"{served.url}/v1/plans", json=paper_request(), headers=served.auth(), timeout=60
    ).json()
    page.set_viewport_size({"width": 420, "height": 800})
    open_view(page, served, f"plans/{plan['id']}", "plan")
    # Plotly resizes its charts on a debounced window resize: wait (bounded) for the
    # layout to settle, then check it.
    fits = "document.documentElement.scrollWidth <= window.innerWidth"
    with contextlib.suppress(Exception):  # a timeout: the assertion below reports it
        page.wait_for_function(fits, timeout=10_000)
    assert page.evaluate(fits), page.evaluate(
        "[document.documentElement.scrollWidth, window.innerWidth]"
    )
    for chart in ("plan-map", "plan-rate", "plan-power", "plan-total"):
        box = page.locator(f"#{chart}").bounding_box()
        assert box is not None and box["width"] <= 420 and box["height"] > 150
    screenshot(page, "plan-view-narrow.png")


def test_a_plan_with_airspace_draws_the_boundary_and_the_zones(
    page: Any, served: Served, console: Console
) -> None:
    request = paper_request()
    request["airspace"] = {
        "boundary_m": [[-60, -50], [60, -50], [60, 40], [-60, 40]],
        "no_fly": [
            {"name": "school", "polygon_m": [[-10, -4], [0, -4], [0, 6], [-10, 6]]},
            {"name": "mast", "center_m": [20, 12], "radius_m": 4},
        ],
        "margin_m": 1,
    }
    response = httpx.post(f"{served.url}/v1/plans", json=request, headers=served.auth(), timeout=60)
    assert response.status_code == 201, response.text
    plan = response.json()
    open_view(page, served, f"plans/{plan['id']}", "plan")
    drawn = traces(page, "plan-map")
    (boundary,) = kinds(drawn, "boundary")
    assert [[x, y] for x, y in zip(boundary["x"], boundary["y"], strict=True)][:4] == request[
        "airspace"
    ]["boundary_m"]
    assert len(kinds(drawn, "no_fly")) == 2
    shapes = page.evaluate("document.getElementById('plan-map').layout.shapes")
    assert any(s["type"] == "circle" and s["x0"] == 16 and s["x1"] == 24 for s in shapes)
    clearance = plan["airspace_clearance_m"]
    assert f"{clearance:.2f} m" in page.inner_text("#plan-facts")
    screenshot(page, "plan-airspace.png")


def test_a_live_flight_shows_its_state_and_the_vehicle_on_the_session_map(
    page: Any, served: Served, console: Console
) -> None:
    from tests.service.flight_helpers import flight_body, flight_session, wait_flight, wait_until

    def _reached(client: httpx.Client, sid: str, slot: int) -> bool:
        targets = client.get(f"/v1/sessions/{sid}/flight").json()["targets"]
        return any(t["slot"] == slot and t["reached_at"] for t in targets)

    with httpx.Client(base_url=served.url, headers=served.auth(), timeout=60) as client:
        sid = client.post("/v1/sessions", json=flight_session(4)).json()["id"]
        started = client.post(
            f"/v1/sessions/{sid}/flight", json=flight_body("uav2", stall_slots=200)
        )
        assert started.status_code == 202, started.text
        # Opened once the vehicle holds at q0 (its climb and transit from home to q0 are
        # not part of the session's path, which the trail is checked against below).
        wait_flight(client, sid, {"ready"})
        # The vehicle panel names the controlling session and draws the vehicle from its
        # telemetry over that session's path.
        open_view(page, served, "vehicles", "vehicles")
        card = page.locator("article.vehicle[data-name=uav2]")
        card.get_by_role("button", name="uav2").click()
        card.locator(f"[data-field=controlled_by] a[href='#/sessions/{sid}']").wait_for()
        page.wait_for_function(
            """() => { const d = document.getElementById('vehicle-map').data;
                 return d && d.some((t) => t.meta && t.meta.kind === 'vehicle')
                   && document.getElementById('vehicle-map').layout.title.text
                        .includes('live flight'); }"""
        )
        open_view(page, served, f"sessions/{sid}", "session")
        facts = page.locator("#session-facts")
        facts.filter(has_text="uav2").wait_for(timeout=15_000)
        facts.filter(has_text="ready").wait_for(timeout=15_000)
        for n in (1, 2, 3, 4):
            answer = client.post(f"/v1/sessions/{sid}/slots", json=slot_body(n))
            assert answer.status_code == 200, answer.text
            # Paced like an operator who waits for each breaking point (a new target
            # replaces the previous one), as the live-flight tests do; stall_slots=200
            # so that a slow (loaded) machine's pacing never counts as a stalled stream.
            wait_until(lambda n=n: _reached(client, sid, n), what=f"slot {n} reached")
        # The vehicle's telemetry (WebSocket, token as a subprotocol) draws it on the map.
        page.wait_for_function(
            """() => { const d = document.getElementById('session-map').data;
                 const v = d.find((t) => t.meta && t.meta.kind === 'vehicle_trail');
                 return v && v.x.length >= 5; }""",
            timeout=20_000,
        )
        wait_flight(client, sid, {"done"}, timeout_s=40)
        facts.filter(has_text="done").wait_for(timeout=15_000)
        assert fact(page, "session-facts", "targets reached") == "4 / 4"
        points = client.get(f"/v1/sessions/{sid}").json()["breaking_points_m"]
        # Issue 21: the planned and flown rate per slot, as GET .../flight reports them.
        page.wait_for_function(
            "() => document.querySelectorAll('#session-flown tbody tr').length === 4",
            timeout=15_000,
        )
        flown = client.get(f"/v1/sessions/{sid}/flight").json()["targets"]
        first = page.locator("#session-flown tbody tr[data-slot='1'] td").all_inner_texts()
        assert first[1] == f"{flown[0]['planned_rate_bps_hz']:.3f}"
        assert "planned / flown rate" in page.locator("#session-facts").inner_text()
    # The trail follows the decided breaking points: every sample within 3 m of the path
    # q0 → q4, and it gets to the last leg (telemetry is at most 10 Hz of wall time while
    # the mock flies 20 times faster, so the samples are metres apart).
    trail = kinds(traces(page, "session-map"), "vehicle_trail")[0]
    samples = list(zip(trail["x"], trail["y"], strict=True))
    path = LineString(points)
    far = [(p, round(path.distance(Point(p)), 2)) for p in samples if path.distance(Point(p)) > 3.0]
    assert far == [], (far, points)
    assert samples[-1][0] > points[-2][0]
    screenshot(page, "live-flight.png")
