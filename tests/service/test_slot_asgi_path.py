"""Issue 24: the slot route's plain ASGI handler (:mod:`service.api.slotpath`) answers every
request as the FastAPI route does: same status, same bytes, same headers, same metrics."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.api import slotpath
from tests.service.conftest import (
    AUTH,
    TOKEN,
    AsgiClient,
    make_settings,
    session_request,
    slot_body,
)

#: Headers the answers are compared on (uvicorn adds date and server, not the app).
HEADERS = ("content-type", "content-length", "www-authenticate", "connection")


@pytest.fixture
def pair(tmp_path: Path) -> Iterator[tuple[AsgiClient, AsgiClient]]:
    fast = AsgiClient(make_settings(tmp_path / "fast", max_body_bytes=20_000), headers=AUTH)
    route = AsgiClient(
        make_settings(tmp_path / "route", max_body_bytes=20_000, slot_fast_path=False),
        headers=AUTH,
    )
    yield fast, route
    fast.close()
    route.close()


@pytest.fixture
def served(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """What the fast path answered itself: ``ok`` per decision, ``error`` per handled error."""
    calls: list[str] = []
    answer, handled = slotpath.answer_bytes, slotpath._handled

    def counted_answer(document: dict[str, Any]) -> bytes:
        calls.append("ok")
        return answer(document)

    async def counted_handled(*args: Any) -> Any:
        calls.append("error")
        return await handled(*args)

    monkeypatch.setattr(slotpath, "answer_bytes", counted_answer)
    monkeypatch.setattr(slotpath, "_handled", counted_handled)
    return calls


def _same(
    fast: AsgiClient, route: AsgiClient, sids: tuple[str, str], path: str, **kwargs: Any
) -> httpx.Response:
    """Send the request to both (``{sid}`` in ``path`` is each one's session); assert the
    answers are equal but for the session id; the fast one's."""
    answers = [
        client.post(path.format(sid=sid), **kwargs)
        for client, sid in zip((fast, route), sids, strict=True)
    ]
    texts = [a.text.replace(sid, "SID") for a, sid in zip(answers, sids, strict=True)]
    assert answers[0].status_code == answers[1].status_code, texts
    assert texts[0] == texts[1]
    for name in HEADERS:
        assert answers[0].headers.get(name) == answers[1].headers.get(name), name
    return answers[0]


def _sessions(fast: AsgiClient, route: AsgiClient, slots: int = 6) -> tuple[str, str]:
    made = [c.post("/v1/sessions", json=session_request(slots=slots)) for c in (fast, route)]
    assert all(m.status_code == 201 for m in made)
    return made[0].json()["id"], made[1].json()["id"]


def test_decisions_replays_and_conflicts_are_the_routes_to_the_byte(
    pair: tuple[AsgiClient, AsgiClient], served: list[str]
) -> None:
    fast, route = pair
    sids = _sessions(fast, route, slots=3)
    slots = "/v1/sessions/{sid}/slots"
    first = _same(fast, route, sids, slots, json=slot_body(1))
    assert first.status_code == 200 and set(first.json()) >= {"propulsion_energy_j", "slot"}
    assert _same(fast, route, sids, slots, json=slot_body(1)).status_code == 200  # re-sent
    assert _same(fast, route, sids, slots, json=slot_body(1, shift_m=3.0)).status_code == 409
    assert _same(fast, route, sids, slots, json=slot_body(3)).status_code == 409  # skipped
    assert _same(fast, route, sids, slots, json=slot_body(2, drop="g2")).status_code == 200
    # Integers for floats, a user without a name: the same stored body (and digest).
    body = slot_body(3)
    body["groups"][0]["users"][0] = {"position_m": [10, -20]}
    assert _same(fast, route, sids, slots, json=body).status_code == 200
    assert _same(fast, route, sids, slots, json=body).status_code == 200
    assert _same(fast, route, sids, slots, json=slot_body(4)).status_code == 409  # past the end
    unknown = {"slot": 4, "groups": [{"name": "nope", "users": []}]}
    assert _same(fast, route, sids, slots, json=unknown).status_code == 422  # decide_slot's
    assert served == ["ok", "ok", "error", "error", "ok", "ok", "ok", "error", "error"]
    for client, sid in zip(pair, sids, strict=True):
        assert client.delete(f"/v1/sessions/{sid}").status_code == 200
    assert _same(fast, route, sids, slots, json=slot_body(4)).status_code == 404
    missing = ("no-such-session", "no-such-session")
    assert _same(fast, route, missing, slots, json=slot_body(1)).status_code == 404
    # The metrics count the fast path's answers under the route's template, as the route's.
    lines = [
        sorted(
            line
            for line in c.get("/metrics").text.splitlines()
            if "{session_id}/slots" in line and "_count" in line
        )
        for c in pair
    ]
    assert lines[0] and lines[0] == lines[1]


#: Bodies the route refuses (each handed to it by the fast path, which answers none itself).
INVALID: list[tuple[str, str | bytes]] = [
    ("unknown key", json.dumps({"slot": 1, "slto": 2})),
    ("slot zero", json.dumps({"slot": 0})),
    ("slot a string", json.dumps({"slot": "1"})),
    ("slot a bool", json.dumps({"slot": True})),
    ("slot a float", json.dumps({"slot": 1.0})),
    ("no slot", json.dumps({"groups": []})),
    (
        "three coordinates",
        json.dumps(
            {"slot": 1, "groups": [{"name": "g1", "users": [{"position_m": [1.0, 2.0, 3.0]}]}]}
        ),
    ),
    ("NaN", '{"slot": 1, "groups": [{"name": "g1", "users": [{"position_m": [NaN, 2]}]}]}'),
    ("empty name", json.dumps({"slot": 1, "groups": [{"name": "", "users": []}]})),
    ("user key", json.dumps({"slot": 1, "groups": [{"name": "g1", "users": [{"pos": [1, 2]}]}]})),
    ("not JSON", '{"slot": 1,'),
    ("not UTF-8", b'{"slot": "\xff"}'),
    ("an array", "[1, 2]"),
    ("empty", ""),
    ("too large", json.dumps({"slot": 1, "pad": "x" * 30_000})),
]


@pytest.mark.parametrize(("case", "content"), INVALID, ids=[c for c, _ in INVALID])
def test_invalid_bodies_get_the_routes_errors(
    pair: tuple[AsgiClient, AsgiClient], served: list[str], case: str, content: str | bytes
) -> None:
    fast, route = pair
    sids = _sessions(fast, route)
    headers = {"Content-Type": "application/json"}
    answer = _same(fast, route, sids, "/v1/sessions/{sid}/slots", content=content, headers=headers)
    assert answer.status_code in (400, 413, 422), (case, answer.text)
    assert served == []
    # The session is untouched: slot 1 is still the next one.
    assert (
        _same(fast, route, sids, "/v1/sessions/{sid}/slots", json=slot_body(1)).status_code == 200
    )


def test_requests_it_does_not_take_get_the_routes_answers(
    pair: tuple[AsgiClient, AsgiClient], served: list[str]
) -> None:
    fast, route = pair
    sids = _sessions(fast, route)
    slots = "/v1/sessions/{sid}/slots"
    body = json.dumps(slot_body(1))
    cases: list[tuple[dict[str, str], str, int]] = [
        ({"Authorization": "Bearer wrong"}, slots, 401),
        ({"Authorization": ""}, slots, 401),
        ({"Content-Type": "text/plain"}, slots, 415),
        ({}, slots + "?debug=1", 422),
        ({"Authorization": f"bearer  {TOKEN}"}, slots, 200),  # the route accepts it
    ]
    for headers, path, status in cases:
        sent = {"Content-Type": "application/json", **headers}
        answer = _same(fast, route, sids, path, content=body, headers=sent)
        assert answer.status_code == status, (headers, path, answer.text)
    assert served == []
    assert _same(fast, route, sids, slots, json=slot_body(2)).status_code == 200
    assert served == ["ok"]


def test_a_chunked_body_is_read_whole(
    pair: tuple[AsgiClient, AsgiClient], served: list[str]
) -> None:
    fast, route = pair
    sids = _sessions(fast, route)
    text = json.dumps(slot_body(1)).encode()

    async def chunks() -> Any:
        for start in range(0, len(text), 100):
            yield text[start : start + 100]

    answers = [
        client.run(
            client.client.post(
                f"/v1/sessions/{sid}/slots",
                content=chunks(),
                headers={"Content-Type": "application/json"},
            )
        )
        for client, sid in zip(pair, sids, strict=True)
    ]
    assert [a.status_code for a in answers] == [200, 200]
    assert answers[0].content == answers[1].content
    assert served == ["ok"]
    assert re.search(rb'"slot":1\b', answers[0].content)
