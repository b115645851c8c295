"""The dashboard behind a reverse proxy that serves skycast under ``/skycast/``.

``skycast serve --root-path /skycast`` behind a proxy that strips the prefix
(:mod:`tests.service.ui.proxy`, like nginx's ``proxy_pass http://backend/;``).  The
proxy refuses and records any request outside the prefix, so one absolute URL in
the page fails the test; the live session's event stream goes through it too.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.service.conftest import paper_request, session_request, slot_body
from tests.service.ui.conftest import Console, Served, start_serve, stop_serve
from tests.service.ui.proxy import ReverseProxy

PREFIX = "/skycast"


@pytest.fixture(scope="module")
def proxied(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    server = start_serve(tmp_path_factory.mktemp("proxied"), token=None, root_path=PREFIX)
    yield server
    stop_serve(server)


def test_the_page_works_under_a_path_prefix(
    chromium: Any, proxied: Served, console: Console
) -> None:
    plan = httpx.post(f"{proxied.url}/v1/plans", json=paper_request(), timeout=60).json()
    context = chromium.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    page.set_default_timeout(20_000)
    page.on("console", console.on_console)
    page.on("pageerror", console.on_error)
    with ReverseProxy(proxied.url, PREFIX) as proxy:
        try:
            page.goto(f"{proxy.url}/")  # redirected to /skycast/ui/
            assert page.url in (f"{proxy.url}/ui/", f"{proxy.url}/ui/#/plans")
            page.wait_for_selector("body[data-ready=plans]")
            assert page.locator("#plans-table tbody a").count() == 1
            page.locator("#plans-table tbody a").click()
            page.wait_for_selector("body[data-ready=plan]")
            route = page.evaluate(
                """() => document.getElementById('plan-map').data
                     .find((t) => t.meta && t.meta.kind === 'route').x.length"""
            )
            assert route == len(plan["breaking_points_m"])
            page.goto(f"{proxy.url}/ui/#/new")
            page.wait_for_function("document.getElementById('editor').value.includes('uav')")

            sid = httpx.post(f"{proxied.url}/v1/sessions", json=session_request(3)).json()["id"]
            page.goto(f"{proxy.url}/ui/#/sessions/{sid}")
            page.wait_for_function(
                "() => { const d = document.getElementById('session-map').data;"
                " return d && d.length > 0; }"
            )
            httpx.post(f"{proxied.url}/v1/sessions/{sid}/slots", json=slot_body(1), timeout=30)
            page.wait_for_function(
                """() => document.getElementById('session-map').data
                     .find((t) => t.meta && t.meta.kind === 'route').x.length === 2"""
            )
        finally:
            context.close()
    assert proxy.outside == []
    assert console.errors == []
