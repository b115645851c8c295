"""Browser fixtures: the system Chromium driven by Playwright, and a real ``skycast serve``.

Chromium is Debian's package (``make test`` installs it when it is missing and runs as
root); Playwright's own browser download is never used.  Each test gets a fresh
browser context (a new, empty profile).  Screenshots go to ``tests/artifacts/``
(git-ignored).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from mavlink_bridge import MockAutopilot
from tests.service.conftest import TOKEN
from tests.utils.serve import start_serve as spawn_serve
from tests.utils.serve import stop_process

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
# What Chromium logs for an HTTP error answer that the page expects and shows (a 401
# before the token is given, a 422 of the form); any other console error fails a test.
EXPECTED_HTTP = re.compile(r"Failed to load resource: the server responded with a status of (\d+)")


@dataclass
class Served:
    """A running ``skycast serve`` subprocess."""

    process: subprocess.Popen[str]
    url: str
    token: str | None
    mock: MockAutopilot | None = None

    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}


def start_serve(
    tmp: Path,
    *,
    token: str | None,
    root_path: str = "",
    vehicles: dict[str, str] | None = None,
) -> Served:
    """``skycast serve`` on a free loopback port with a SQLite file under ``tmp``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SKYCAST_")}
    env.update(
        SKYCAST_DATABASE_URL=f"sqlite:///{tmp / 'skycast.db'}",
        SKYCAST_PLAN_WORKERS="1",
        SKYCAST_SLOT_WORKERS="1",
        SKYCAST_VEHICLES=json.dumps(vehicles or {}),
    )
    if token:
        env["SKYCAST_API_TOKEN"] = token
    extra = ["--root-path", root_path] if root_path else []
    process, url = spawn_serve(env, tmp, extra)
    return Served(process, url, token)


def stop_serve(served: Served) -> None:
    stop_process(served.process, signal.SIGTERM)


@pytest.fixture(scope="package")
def chromium() -> Iterator[Any]:
    """A headless system Chromium (skips with the reason when there is none).

    Package-scoped, not session: Playwright's sync API runs an event loop in this thread
    while it is open, and any later test of the process that calls ``asyncio.run`` (as
    ``test_concurrency.py`` does) would fail; it closes after the last browser test.
    """
    path = shutil.which("chromium")
    if path is None:
        pytest.skip("no chromium on PATH (make test installs Debian's chromium when run as root)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=path, args=CHROMIUM_FLAGS, headless=True
        )
        yield browser
        browser.close()


@pytest.fixture(scope="session")
def mock_vehicle() -> Iterator[MockAutopilot]:
    """A mock ArduCopter in this process, so that a test can act as a second ground station."""
    with MockAutopilot(listen="tcp:127.0.0.1:0", speedup=20.0, boot_time_s=0.5) as mock:
        yield mock


ROOT_PATH = "/skycast"


@pytest.fixture(scope="session")
def flight_vehicle() -> Iterator[MockAutopilot]:
    """A second mock (``uav2``) for the live-flight test, untouched by the others."""
    with MockAutopilot(listen="tcp:127.0.0.1:0", speedup=20.0, boot_time_s=0.3) as mock:
        yield mock


@pytest.fixture(scope="session")
def served(
    tmp_path_factory: pytest.TempPathFactory,
    mock_vehicle: MockAutopilot,
    flight_vehicle: MockAutopilot,
) -> Iterator[Served]:
    """The service with a token and the mock vehicle ``uav1``, run with ``--root-path``.

    The tests reach it directly (the paths a proxy would forward, prefix stripped) and,
    in ``test_root_path.py``, through a reverse proxy under ``ROOT_PATH``: one server
    start for both (each start costs seconds on a loaded machine).
    """
    server = start_serve(
        tmp_path_factory.mktemp("ui"),
        token=TOKEN,
        root_path=ROOT_PATH,
        vehicles={"uav1": mock_vehicle.connection, "uav2": flight_vehicle.connection},
    )
    server.mock = mock_vehicle
    yield server
    stop_serve(server)


@dataclass
class Console:
    """Console errors and uncaught exceptions of a page."""

    errors: list[str] = field(default_factory=list)
    allowed_statuses: set[int] = field(default_factory=set)

    def on_console(self, message: Any) -> None:
        if message.type != "error":
            return
        match = EXPECTED_HTTP.search(message.text)
        if match and int(match.group(1)) in self.allowed_statuses:
            return
        self.errors.append(message.text)

    def on_error(self, error: Any) -> None:
        self.errors.append(f"uncaught: {error}")


@pytest.fixture
def console() -> Console:
    return Console()


def token_context(chromium: Any, **options: Any) -> Any:
    """A fresh browser context whose pages already hold the token in session storage."""
    context = chromium.new_context(**{"viewport": {"width": 1280, "height": 800}, **options})
    context.add_init_script(f"window.sessionStorage.setItem('skycast.token', {json.dumps(TOKEN)})")
    return context


@pytest.fixture(scope="package")
def shared_page(chromium: Any, served: Served) -> Iterator[Any]:
    """One page for the tests that only move between views (hash routes, no reload).

    Loading the page parses plotly.js (4.8 MB), seconds on a loaded machine; the tests
    that need a fresh profile (token prompt, second browser, proxy) make their own.
    """
    context = token_context(chromium)
    page = context.new_page()
    page.set_default_timeout(20_000)
    page.goto(f"{served.url}/ui/")
    page.wait_for_selector("body[data-ready]")
    yield page
    context.close()


@pytest.fixture
def page(shared_page: Any, console: Console) -> Iterator[Any]:
    """The shared page with this test's console watch; any console error fails the test."""
    shared_page.on("console", console.on_console)
    shared_page.on("pageerror", console.on_error)
    shared_page.set_viewport_size({"width": 1280, "height": 800})
    yield shared_page
    shared_page.remove_listener("console", console.on_console)
    shared_page.remove_listener("pageerror", console.on_error)
    assert console.errors == [], f"console errors: {console.errors}"


def screenshot(page: Any, name: str) -> Path:
    """Save a full-page screenshot under tests/artifacts/."""
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / name
    page.screenshot(path=str(path), full_page=True)
    return path
