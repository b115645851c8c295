"""Over HTTP and WebSocket, a non-finite number anywhere is 422 naming its dotted path.

Cases are generated from the service's own JSON schemas: every numeric field
of ``PlanRequest``, ``SessionRequest`` and ``SlotUpdate`` must occur in the
rich requests of ``tests/utils/requests.py`` (so a new numeric field fails
here until it is covered), and every numeric leaf of those requests is sent
as ``NaN``, ``Infinity`` and ``-Infinity`` (the literals ``json.dumps`` writes).
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import pytest
from pydantic import BaseModel
from websockets.sync.client import connect

from service.api.app import create_app
from service.api.schemas import PlanRequest, SessionRequest, SlotUpdate
from service.api.server import ServerThread
from tests.service.conftest import AUTH, AsgiClient, make_settings
from tests.utils.requests import (
    rich_plan_request,
    rich_session_request,
    rich_slot_update,
    valid_session_request,
    with_altitude_range,
    with_fleet,
    with_kinematics,
    with_wall_clock,
)
from tests.utils.schema_walk import (
    dotted,
    numeric_leaves,
    replaced,
    schema_numeric_fields,
    shape,
)

CONSTANTS = {"NaN": float("nan"), "Infinity": float("inf"), "-Infinity": float("-inf")}
JSON = {"content-type": "application/json"}


@pytest.mark.parametrize(
    ("model", "doc"),
    [
        (PlanRequest, rich_plan_request()),
        (SessionRequest, rich_session_request()),
        (SlotUpdate, rich_slot_update()),
    ],
    ids=["plan", "session", "slot"],
)
def test_rich_requests_cover_every_numeric_field_of_the_schema(
    model: type[BaseModel], doc: dict
) -> None:
    schema = schema_numeric_fields(model.model_json_schema())
    forms = [doc, with_altitude_range(doc), with_kinematics(doc)] if "uav" in doc else [doc]
    if model is SessionRequest:
        forms.append(with_wall_clock(doc))
    if model in (PlanRequest, SessionRequest):  # issue 25: every form as a fleet too
        forms += [with_fleet(form) for form in forms]
    leaves = {shape(p) for form in forms for p in numeric_leaves(form)}
    assert schema, "the schema walk found no numeric field"
    assert schema <= leaves, f"numeric fields not exercised: {sorted(schema - leaves)}"
    for form in forms:
        model.model_validate(form)  # and the rich requests are themselves valid


def _cases(doc: dict) -> list[tuple[tuple, str]]:
    return [(leaf, c) for leaf in numeric_leaves(doc) for c in CONSTANTS]


def test_plans_and_sessions_name_non_finite_altitude_range_fields(api: AsgiClient) -> None:
    for url, base in (
        ("/v1/plans", with_altitude_range(rich_plan_request())),
        ("/v1/sessions", with_altitude_range(rich_session_request())),
    ):
        for leaf, constant in _cases(base):
            if "altitude" not in dotted(leaf) and "climb" not in dotted(leaf):
                continue
            text = json.dumps(replaced(base, leaf, CONSTANTS[constant]))
            _check(api.post(url, content=text, headers=JSON), leaf)


def test_plans_and_sessions_name_non_finite_kinematic_fields(api: AsgiClient) -> None:
    """Issue 21: a non-finite kinematic number is 422 naming its field."""
    for url, base in (
        ("/v1/plans", with_kinematics(rich_plan_request())),
        ("/v1/sessions", with_kinematics(rich_session_request())),
    ):
        for leaf, constant in _cases(base):
            if (
                "velocity" not in dotted(leaf)
                and "accel" not in dotted(leaf)
                and "jerk" not in dotted(leaf)
            ):
                continue
            text = json.dumps(replaced(base, leaf, CONSTANTS[constant]))
            _check(api.post(url, content=text, headers=JSON), leaf)


def test_wall_sessions_name_non_finite_clock_fields(api: AsgiClient) -> None:
    """Issue 23: a non-finite clock number (lead, speed-up, age, accuracy, origin) is 422
    naming its field."""
    base = with_wall_clock(rich_session_request())
    plain = {dotted(leaf) for leaf in numeric_leaves(rich_session_request())}
    cases = [(leaf, c) for leaf, c in _cases(base) if dotted(leaf) not in plain]
    assert {dotted(leaf) for leaf, _ in cases} >= {"lead_s", "clock_speedup", "origin.lat_deg"}
    for leaf, constant in cases:
        text = json.dumps(replaced(base, leaf, CONSTANTS[constant]))
        _check(api.post("/v1/sessions", content=text, headers=JSON), leaf)


def _check(response: httpx.Response, leaf: tuple) -> None:
    assert response.status_code == 422, response.text
    body = response.json()
    assert body["error"] == "invalid_request"
    assert body["field"] == dotted(leaf), body
    assert body["detail"].startswith(f"{dotted(leaf)}: ")


def test_plans_name_every_non_finite_field(api: AsgiClient) -> None:
    base = rich_plan_request()
    for leaf, constant in _cases(base):
        text = json.dumps(replaced(base, leaf, CONSTANTS[constant]))
        assert constant in text
        _check(api.post("/v1/plans", content=text, headers=JSON), leaf)


def test_unknown_keys_with_non_finite_numbers_are_named(api: AsgiClient) -> None:
    request = rich_plan_request()
    request["uav"]["extra_m"] = [1.0, float("nan")]
    response = api.post("/v1/plans", content=json.dumps(request), headers=JSON)
    assert response.status_code == 422
    assert response.json()["field"].startswith("uav.extra_m")


def test_sessions_name_every_non_finite_field(api: AsgiClient) -> None:
    base = rich_session_request()
    for leaf, constant in _cases(base):
        text = json.dumps(replaced(base, leaf, CONSTANTS[constant]))
        _check(api.post("/v1/sessions", content=text, headers=JSON), leaf)


def test_slot_updates_name_every_non_finite_field(api: AsgiClient) -> None:
    created = api.post("/v1/sessions", json=valid_session_request())
    assert created.status_code == 201, created.text
    url = f"/v1/sessions/{created.json()['id']}/slots"
    base = rich_slot_update()
    for leaf, constant in _cases(base):
        text = json.dumps(replaced(base, leaf, CONSTANTS[constant]))
        _check(api.post(url, content=text, headers=JSON), leaf)
    assert api.post(url, json=base).status_code == 200  # nothing was decided before


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    thread = ServerThread(create_app(make_settings(tmp_path_factory.mktemp("nf")))).start()
    yield thread
    thread.stop()


def test_websocket_slot_updates_name_every_non_finite_field(server: ServerThread) -> None:
    created = httpx.post(f"{server.url}/v1/sessions", json=valid_session_request(), headers=AUTH)
    assert created.status_code == 201, created.text
    url = server.url.replace("http://", "ws://") + f"/v1/sessions/{created.json()['id']}/stream"
    base = rich_slot_update()
    with connect(url, additional_headers=AUTH, open_timeout=10) as ws:
        for leaf, constant in _cases(base):
            ws.send(json.dumps(replaced(base, leaf, CONSTANTS[constant])))
            message = json.loads(ws.recv(timeout=10))
            assert message["status"] == 422 and message["field"] == dotted(leaf), message
