"""The feed's state: invalid messages counted each time, logged once per source."""

from __future__ import annotations

import logging

import pytest

from service.api.feedstate import FeedStatus


def test_an_invalid_source_is_logged_once_and_counted_every_time(
    caplog: pytest.LogCaptureFixture,
) -> None:
    status = FeedStatus()
    with caplog.at_level(logging.WARNING, logger="skycast.feeds"):
        for _ in range(3):
            status.invalid_from("owntracks/bad/phone", "lat: must be at most 90, got 123")
        status.invalid_from("owntracks/other/phone", "payload: not JSON")
    assert status.invalid == 4
    logged = [r.getMessage() for r in caplog.records]
    assert len(logged) == 2
    assert "owntracks/bad/phone" in logged[0] and "lat: must be at most 90" in logged[0]


def test_the_state_changes_keep_the_last_error_and_the_time_of_the_change() -> None:
    status = FeedStatus()
    assert status.as_json()["mqtt"] == "disabled"
    status.set("connected")
    since = status.since_s
    status.set("connected")
    assert status.since_s == since
    status.set("reconnecting", "MqttError: Connection refused")
    shown = status.as_json()
    assert (shown["mqtt"], shown["last_error"]) == ("reconnecting", "MqttError: Connection refused")
