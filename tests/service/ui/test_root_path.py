"""The dashboard behind a reverse proxy that serves skycast under ``/skycast/``.

``skycast serve --root-path /skycast`` behind a proxy that strips the prefix
(:mod:`tests.service.ui.proxy`, like nginx's ``proxy_pass http://backend/;``).  The
proxy refuses and records any request outside the prefix, so one absolute URL in
the page fails the test; the live session's event stream goes through it too.
"""

from __future__ import annotations

from typing import Any

import httpx

from tests.service.conftest import paper_request, session_request, slot_body
from tests.service.ui.conftest import ROOT_PATH, Console, Served, token_context
from tests.service.ui.proxy import ReverseProxy


def test_the_page_works_under_a_path_prefix(
    chromium: Any, served: Served, console: Console
) -> None:
    auth = served.auth()
    plan = httpx.post(f"{served.url}/v1/plans", json=paper_request(), headers=auth, timeout=60)
    plan_id = plan.json()["id"]
    context = token_context(chromium)
    page = context.new_page()
    page.set_default_timeout(20_000)
    page.on("console", console.on_console)
    page.on("pageerror", console.on_error)
    with ReverseProxy(served.url, ROOT_PATH) as proxy:
        try:
            page.goto(f"{proxy.url}/")  # redirected to /skycast/ui/
            assert page.url in (f"{proxy.url}/ui/", f"{proxy.url}/ui/#/plans")
            page.wait_for_selector("body[data-ready=plans]")
            link = page.locator(f"#plans-table tbody a[href='#/plans/{plan_id}']")
            link.click()
            page.wait_for_selector("body[data-ready=plan]")
            route = page.evaluate(
                """() => document.getElementById('plan-map').data
                     .find((t) => t.meta && t.meta.kind === 'route').x.length"""
            )
            assert route == len(plan.json()["breaking_points_m"])
            page.goto(f"{proxy.url}/ui/#/new")
            page.wait_for_function("document.getElementById('editor').value.includes('uav')")

            sid = httpx.post(
                f"{served.url}/v1/sessions", json=session_request(3), headers=auth
            ).json()["id"]
            page.goto(f"{proxy.url}/ui/#/sessions/{sid}")
            page.wait_for_function(
                "() => { const d = document.getElementById('session-map').data;"
                " return d && d.length > 0; }"
            )
            httpx.post(
                f"{served.url}/v1/sessions/{sid}/slots", json=slot_body(1), headers=auth, timeout=30
            )
            page.wait_for_function(
                """() => document.getElementById('session-map').data
                     .find((t) => t.meta && t.meta.kind === 'route').x.length === 2"""
            )
        finally:
            context.close()
    assert proxy.outside == []
    assert console.errors == []
