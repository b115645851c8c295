"""/docs and /redoc work without internet: every asset comes from the installed packages."""

from __future__ import annotations

import re

import pytest

from tests.service.conftest import AsgiClient

_URL = re.compile(r"""(?:src|href)\s*=\s*["']([^"']+)["']|url\s*:\s*["']([^"']+)["']""")


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_reference_no_external_url_and_their_assets_are_served(
    api: AsgiClient, page: str
) -> None:
    response = api.get(page, headers={"Authorization": ""})
    assert response.status_code == 200
    html = response.text
    assert "http://" not in html and "https://" not in html and "//cdn" not in html
    referenced = [a or b for a, b in _URL.findall(html)]
    assets = [r for r in referenced if r.endswith((".js", ".css", ".png"))]
    assert any(r.endswith(".js") for r in assets), html
    for asset in assets:
        assert asset.startswith("/"), asset
        served = api.get(asset, headers={"Authorization": ""})
        assert served.status_code == 200, asset
        assert len(served.content) > 100, asset
    if page == "/docs":
        assert '"validatorUrl": null' in html  # no badge fetched from validator.swagger.io
