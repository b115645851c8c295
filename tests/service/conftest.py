"""Shared fixtures of the service tests: settings on a temporary SQLite file, the app
driven in-process through httpx's ASGI transport, and real uvicorn servers on loopback."""

from __future__ import annotations

import asyncio
import copy
import json
import threading
from collections.abc import Callable, Coroutine, Iterator
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest

from service.api.app import create_app
from service.api.server import ServerThread
from service.settings import Settings

T = TypeVar("T")
EXAMPLE = Path(__file__).resolve().parents[2] / "planner" / "examples" / "paper.json"
TOKEN = "test-token-123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def paper_request() -> dict[str, Any]:
    """The paper's scenario (G=3, U_g=5, N=6), solved with ``asm`` (fast)."""
    request = json.loads(EXAMPLE.read_text())
    request["solver"] = {"method": "asm"}
    return request


def session_request(
    slots: int = 6, policy: str = "greedy", offset_m: float = 0.0
) -> dict[str, Any]:
    """An online session on the paper's platform; ``offset_m`` shifts start and end north."""
    base = paper_request()
    body: dict[str, Any] = {k: copy.deepcopy(base[k]) for k in ("uav", "horizon", "channel")}
    body["horizon"]["slots"] = slots
    body["uav"]["start_m"][1] += offset_m
    body["uav"]["end_m"][1] += offset_m
    body["groups"] = [
        {"name": g["name"], "min_rate_bps_hz": g["min_rate_bps_hz"]} for g in base["groups"]
    ]
    body["policy"] = policy
    return body


def slot_body(slot: int, shift_m: float = 0.0, drop: str | None = None) -> dict[str, Any]:
    """The paper's users at ``slot``, moved east by ``shift_m * slot``; group ``drop`` left out."""
    groups = []
    for g in paper_request()["groups"]:
        if g["name"] == drop:
            continue
        users = [
            {
                "name": u["name"],
                "position_m": [u["position_m"][0] + shift_m * slot, u["position_m"][1]],
            }
            for u in g["users"]
        ]
        groups.append({"name": g["name"], "users": users})
    return {"slot": slot, "groups": groups}


def make_settings(tmp: Path, **overrides: Any) -> Settings:
    """Test settings: SQLite under ``tmp``, one worker per pool, a token."""
    values: dict[str, Any] = {
        "database_url": f"sqlite:///{tmp / 'skycast.db'}",
        "api_token": TOKEN,
        "plan_workers": 1,
        "slot_workers": 1,
    }
    values.update(overrides)
    return Settings(**values)


class AsgiClient:
    """Drive an app in-process over httpx's ASGI transport from synchronous tests.

    One event loop in a background thread runs the app's lifespan and every
    request; calls block (bounded) until the response is complete.
    """

    def __init__(self, settings: Settings, headers: dict[str, str] | None = None) -> None:
        self.app = create_app(settings)
        self.settings = settings
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self._thread.start()
        self._lifespan = self.app.router.lifespan_context(self.app)
        self.run(self._lifespan.__aenter__(), timeout=120)
        self.client = httpx.AsyncClient(
            transport=httpx.ASGITransport(app=self.app),
            base_url="http://testserver",
            headers=headers or {},
        )

    def run(self, coro: Coroutine[Any, Any, T], timeout: float = 60) -> T:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def request(self, method: str, url: str, **kwargs: Any) -> httpx.Response:
        return self.run(self.client.request(method, url, **kwargs))

    def get(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("GET", url, **kwargs)

    def post(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("POST", url, **kwargs)

    def delete(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("DELETE", url, **kwargs)

    def close(self) -> None:
        self.run(self.client.aclose())
        self.run(self._lifespan.__aexit__(None, None, None), timeout=30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10)
        self.loop.close()


@pytest.fixture(scope="session")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AsgiClient]:
    """One app for the API tests (token required, default limits)."""
    client = AsgiClient(make_settings(tmp_path_factory.mktemp("api")), headers=AUTH)
    yield client
    client.close()


@pytest.fixture(scope="session")
def small_api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AsgiClient]:
    """An app with tight limits: 4 KiB bodies, 8 slots, 2 groups, 3 users, 0.2 s solves."""
    settings = make_settings(
        tmp_path_factory.mktemp("small"),
        max_body_bytes=4096,
        max_slots=8,
        max_groups=2,
        max_users_per_group=3,
        plan_timeout_s=0.2,
        slot_timeout_s=5.0,
    )
    client = AsgiClient(settings, headers=AUTH)
    yield client
    client.close()


@pytest.fixture
def server_factory() -> Iterator[Callable[[Settings], ServerThread]]:
    """Start real uvicorn servers on loopback ports; all stopped at teardown."""
    servers: list[ServerThread] = []

    def start(settings: Settings) -> ServerThread:
        server = ServerThread(create_app(settings)).start()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.stop()
