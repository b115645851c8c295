"""``/ui/``: the dashboard (static files) and ``/`` redirecting to it.

Every URL inside the page is relative, so it works under a path prefix behind
a reverse proxy (``skycast serve --root-path /prefix``).  Caching: the page and
its own scripts are ``no-cache`` (always revalidated against their ETag, so
an upgrade shows at once); plotly.js is served under a versioned URL and is
``immutable``.
"""

from __future__ import annotations

import hashlib
import json
from functools import cache
from importlib import metadata, resources
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, RedirectResponse, Response
from starlette.staticfiles import StaticFiles
from starlette.types import Scope

from service.api.errors import NotFoundError
from service.ui import STATIC_DIR

router = APIRouter(include_in_schema=False)
REVALIDATE = "no-cache"
IMMUTABLE = "public, max-age=31536000, immutable"
EXAMPLES = ("paper", "issue")


@cache
def plotly_version() -> str:
    """The installed ``plotly`` package's version (the page's script URL carries it)."""
    return metadata.version("plotly")


def plotly_js() -> Path:
    """``plotly.min.js`` inside the installed ``plotly`` package."""
    path = Path(str(resources.files("plotly").joinpath("package_data/plotly.min.js")))
    if not path.is_file():
        raise NotFoundError(f"plotly.min.js is missing from the plotly package at {path}")
    return path


@cache
def _index() -> tuple[bytes, str]:
    html = (STATIC_DIR / "index.html").read_text(encoding="utf-8")
    body = html.replace("%PLOTLY_VERSION%", plotly_version()).encode()
    return body, '"' + hashlib.sha256(body).hexdigest()[:32] + '"'


def _root(request: Request) -> str:
    return str(request.scope.get("root_path", "")).rstrip("/")


@router.get("/")
async def root(request: Request) -> RedirectResponse:
    """``/`` → ``/ui/`` (under the root path)."""
    return RedirectResponse(f"{_root(request)}/ui/", status_code=307)


@router.get("/ui")
async def ui_no_slash(request: Request) -> RedirectResponse:
    """``/ui`` → ``/ui/``, so that the page's relative URLs resolve inside ``/ui/``."""
    return RedirectResponse(f"{_root(request)}/ui/", status_code=307)


@router.get("/ui/")
async def index(request: Request) -> Response:
    """The page (``no-cache``: revalidated by ETag)."""
    body, etag = _index()
    headers = {"Cache-Control": REVALIDATE, "ETag": etag}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    return Response(body, media_type="text/html; charset=utf-8", headers=headers)


@router.get("/ui/vendor/plotly-{version}.min.js")
async def plotly(version: str) -> FileResponse:
    """plotly.js from the installed package; the versioned URL makes it immutable."""
    if version != plotly_version():
        raise NotFoundError(f"plotly.js {version} is not installed (installed: {plotly_version()})")
    return FileResponse(
        plotly_js(), media_type="text/javascript", headers={"Cache-Control": IMMUTABLE}
    )


@router.get("/ui/examples/{name}.json")
async def example(name: str) -> Response:
    """A bundled planner request (``planner/examples``), the form's starting point."""
    if name not in EXAMPLES:
        raise NotFoundError(f"no example {name!r} (examples: {', '.join(EXAMPLES)})")
    text = resources.files("planner").joinpath(f"examples/{name}.json").read_text()
    data: Any = json.loads(text)
    return Response(
        json.dumps(data, indent=1),
        media_type="application/json",
        headers={"Cache-Control": REVALIDATE},
    )


class _Assets(StaticFiles):
    """Static files with ``Cache-Control: no-cache`` (StaticFiles adds ETag and 304s)."""

    def file_response(self, *args: Any, **kwargs: Any) -> Response:
        response = super().file_response(*args, **kwargs)
        response.headers["Cache-Control"] = REVALIDATE
        return response

    async def get_response(self, path: str, scope: Scope) -> Response:
        if path in ("", ".", "index.html"):
            raise NotFoundError("the page is /ui/")
        return await super().get_response(path, scope)


assets = _Assets(directory=STATIC_DIR)
