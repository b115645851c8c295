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
