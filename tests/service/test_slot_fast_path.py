"""The next slot of a session this process knows is decided without reading the session
first (issue 24 section 5); what another replica did meanwhile is found by the write."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.service.conftest import AUTH, AsgiClient, make_settings, session_request, slot_body


@pytest.fixture
def replicas(tmp_path: Path) -> Iterator[tuple[AsgiClient, AsgiClient]]:
    settings = make_settings(tmp_path)
    first, second = AsgiClient(settings, headers=AUTH), AsgiClient(settings, headers=AUTH)
    yield first, second
    first.close()
    second.close()


def _moved(body: dict[str, Any]) -> dict[str, Any]:
    body["groups"][0]["users"][0]["position_m"][0] += 7.0
    return body


def test_a_slot_decided_by_another_replica_is_replayed_or_refused_not_decided_twice(
    replicas: tuple[AsgiClient, AsgiClient],
) -> None:
    first, second = replicas
    sid = first.post("/v1/sessions", json=session_request(slots=6)).json()["id"]
    assert first.post(f"/v1/sessions/{sid}/slots", json=slot_body(1)).status_code == 200
    repo = first.app.state.skycast.repo
    assert repo.next_slot_state(sid, 2) is not None  # known here: no read before the solve
    # The other replica decides slot 2 (and 3) behind this one's back.
    other = second.post(f"/v1/sessions/{sid}/slots", json=slot_body(2))
    assert other.status_code == 200
    same = first.post(f"/v1/sessions/{sid}/slots", json=slot_body(2))
    assert same.status_code == 200 and same.json() == other.json()
    assert second.post(f"/v1/sessions/{sid}/slots", json=slot_body(3)).status_code == 200
    refused = first.post(f"/v1/sessions/{sid}/slots", json=_moved(slot_body(3)))
    assert refused.status_code == 409, refused.text
    decided = repo.decisions(repo.get_session(sid).pk)
    assert [d.slot for d in decided] == [1, 2, 3]
    # Skipping a slot is still 409 (slot 5 before 4: not the next slot known here).
    skipped = first.post(f"/v1/sessions/{sid}/slots", json=slot_body(5))
    assert skipped.status_code == 409 and "out of order" in skipped.json()["detail"]


def test_a_session_ended_by_either_replica_answers_404_to_its_next_slot(
    replicas: tuple[AsgiClient, AsgiClient],
) -> None:
    first, second = replicas
    here = first.post("/v1/sessions", json=session_request(slots=6)).json()["id"]
    there = first.post("/v1/sessions", json=session_request(slots=6)).json()["id"]
    for sid in (here, there):
        assert first.post(f"/v1/sessions/{sid}/slots", json=slot_body(1)).status_code == 200
    assert first.delete(f"/v1/sessions/{here}").status_code == 200
    assert second.delete(f"/v1/sessions/{there}").status_code == 200
    for sid in (here, there):
        answer = first.post(f"/v1/sessions/{sid}/slots", json=slot_body(2))
        assert answer.status_code == 404, answer.text
    repo = first.app.state.skycast.repo
    for sid in (here, there):
        assert [d.slot for d in repo.decisions(repo.get_session(sid).pk)] == [1]
