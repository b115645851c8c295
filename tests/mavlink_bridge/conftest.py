"""Fixtures for the bridge tests: a fake clock, the origin, mock autopilots on ephemeral ports."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from mavlink_bridge import MockAutopilot, Origin
from tests.mavlink_bridge.bridge_helpers import ORIGIN, FakeClock


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def origin() -> Origin:
    return ORIGIN


@pytest.fixture
def mock_factory() -> Iterator[Callable[..., MockAutopilot]]:
    """Start mock autopilots on ephemeral loopback ports; all stopped at teardown."""
    started: list[MockAutopilot] = []

    def make(listen: str = "tcp:127.0.0.1:0", **kwargs: Any) -> MockAutopilot:
        kwargs.setdefault("boot_time_s", 0.0)
        mock = MockAutopilot(listen, **kwargs).start()
        started.append(mock)
        return mock

    yield make
    for mock in started:
        mock.stop()


@pytest.fixture
def mock(mock_factory: Callable[..., MockAutopilot]) -> MockAutopilot:
    """An ArduPilot-flavoured mock, already booted."""
    return mock_factory()


@pytest.fixture
def mission_raw_for() -> Iterator[Callable[[MockAutopilot], Any]]:
    """Connect a MAVSDK ground station to a mock; yields its MissionRaw plugin."""
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

    instances: list[Any] = []

    def connect(mock: MockAutopilot) -> Any:
        config = mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.GROUND_STATION
        )
        sdk = mavsdk.Mavsdk(config)
        instances.append(sdk)
        assert sdk.add_any_connection(mock.mavsdk_url) == mavsdk.ConnectionResult.SUCCESS
        system = sdk.first_autopilot(5.0)
        assert system is not None, "MAVSDK did not discover the mock autopilot"
        return MissionRaw(system)

    yield connect
    for sdk in instances:
        sdk.destroy()
