"""One strictness rule everywhere, tested from the app's own OpenAPI document.

For every request body of every route, every object the schema reaches (through
``$ref``, arrays and every ``anyOf`` branch) gets a key it does not declare, drawn
by hypothesis; the answer must be 422 naming exactly that key.  Every query
parameter set gets an undeclared name the same way.  A route another branch adds
is covered with no change here, as long as its models derive from ``StrictIn``
(or forbid extra keys themselves).
"""

from __future__ import annotations

import copy
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from service.api.app import create_app
from service.api.wallclock import CLOCK_KEYS
from tests.service.conftest import AsgiClient, make_settings, paper_request, session_request

_OPENAPI = create_app(make_settings(Path(tempfile.mkdtemp(prefix="skycast-strict-")))).openapi()
_COMPONENTS = _OPENAPI.get("components", {}).get("schemas", {})
_KEYS = st.text(
    alphabet=st.characters(min_codepoint=33, max_codepoint=0x24F, exclude_characters="[]."),
    min_size=1,
    max_size=16,
)


def _resolve(schema: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        schema = _COMPONENTS[schema["$ref"].rsplit("/", 1)[-1]]
    return schema


def _skeleton(schema: dict[str, Any], depth: int = 0) -> Any:
    """A small instance of ``schema`` (types right; semantics need not hold)."""
    schema = _resolve(schema)
    if depth > 12:
        return None
    for union in ("anyOf", "oneOf"):
        if union in schema:
            options = [o for o in schema[union] if _resolve(o).get("type") != "null"]
            return _skeleton(options[0], depth + 1) if options else None
    if "const" in schema:
        return schema["const"]
    if "enum" in schema:
        return schema["enum"][0]
    kind = schema.get("type")
    if kind == "object" or "properties" in schema:
        return {k: _skeleton(v, depth + 1) for k, v in schema.get("properties", {}).items()}
    if kind == "array":
        items = schema.get("prefixItems") or [schema.get("items", {})] * max(
            1, schema.get("minItems", 1)
        )
        return [_skeleton(i, depth + 1) for i in items]
    if kind == "string":
        return "x" * max(1, schema.get("minLength", 1))
    if kind == "integer":
        return max(1, int(schema.get("minimum", 1)))
    if kind == "number":
        return float(schema.get("minimum", schema.get("exclusiveMinimum", 0.0)) + 1.0)
    if kind == "boolean":
        return True
    return None


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _objects(schema: dict[str, Any], path: str = "", depth: int = 0) -> Iterator[tuple[str, Any]]:
    """Every object node: (its path, a builder of an instance with an extra key there)."""
    schema = _resolve(schema)
    if depth > 12:
        return
    for union in ("anyOf", "oneOf", "allOf"):
        for option in schema.get(union, []):
            yield from _objects(option, path, depth + 1)
    kind = schema.get("type")
    if kind == "object" or "properties" in schema:
        props = schema.get("properties", {})
        base = {k: _skeleton(v, depth + 1) for k, v in props.items()}

        def here(key: str, base: dict[str, Any] = base) -> Any:
            return {**copy.deepcopy(base), key: 1}

        yield path, (here, frozenset(props))
        for name, sub in props.items():
            for sub_path, (build, known) in _objects(sub, _join(path, name), depth + 1):

                def nested(
                    key: str, build: Any = build, name: str = name, base: dict[str, Any] = base
                ) -> Any:
                    return {**copy.deepcopy(base), name: build(key)}

                yield sub_path, (nested, known)
    elif kind == "array":
        for sub_path, (build, known) in _objects(schema.get("items", {}), _join(path, 0), depth):
            yield sub_path, ((lambda key, build=build: [build(key)]), known)


def _body_cases() -> list[tuple[str, str, str]]:
    cases = []
    for route, ops in _OPENAPI["paths"].items():
        for method, op in ops.items():
            content = op.get("requestBody", {}).get("content", {})
            schema = content.get("application/json", {}).get("schema")
            if schema is None:
                continue
            for path, _ in _objects(schema):
                cases.append((method, route, path))
    return cases


BODY_CASES = _body_cases()
#: The wall clock's objects: an unknown key there is the schema's 422 before the clock's check.
WALL_OBJECTS = ("origin", "roster")
#: Issue 25: the objects of a fleet request (the skeleton's ``uav`` goes when one is the case).
FLEET_OBJECTS = ("uavs", "fleet")


def _url(route: str) -> str:
    return re.sub(r"\{[^}]+\}", "x", route)


def _operation(method: str, route: str) -> dict[str, Any]:
    return dict(_OPENAPI["paths"][route][method])


def test_every_request_schema_forbids_additional_properties() -> None:
    names = set()
    for ops in _OPENAPI["paths"].values():
        for op in ops.values():
            schema = op.get("requestBody", {}).get("content", {}).get("application/json", {})
            if "schema" in schema:
                names.update(re.findall(r"#/components/schemas/(\w+)", repr(schema["schema"])))
    pending, seen = list(names), set()
    while pending:
        name = pending.pop()
        if name in seen:
            continue
        seen.add(name)
        component = _COMPONENTS[name]
        if component.get("type") == "object" or "properties" in component:
            assert component.get("additionalProperties") is False, name
        pending.extend(re.findall(r"#/components/schemas/(\w+)", repr(component)))
    assert {"PlanRequest", "SessionRequest", "SlotUpdate", "MissionUpload", "OriginIn"} <= seen
    assert len(BODY_CASES) >= 15


def test_the_cases_reach_every_nested_object() -> None:
    paths = {(route, path) for _, route, path in BODY_CASES}
    for expected in (
        ("/v1/plans", ""),
        ("/v1/plans", "solver"),
        ("/v1/plans", "groups[0].users[0]"),
        ("/v1/sessions", "groups[0]"),
        ("/v1/sessions/{session_id}/slots", "groups[0].users[0]"),
        ("/v1/vehicles/{name}/mission", "origin"),
    ):
        assert expected in paths, expected


@pytest.mark.parametrize(("method", "route", "path"), BODY_CASES)
@settings(max_examples=6, deadline=None, suppress_health_check=list(HealthCheck))
@given(key=_KEYS)
def test_an_unknown_key_in_any_request_object_is_422_naming_it(
    api: AsgiClient, method: str, route: str, path: str, key: str
) -> None:
    schema = _operation(method, route)["requestBody"]["content"]["application/json"]["schema"]
    build, known = dict(_objects(schema))[path]
    assume(key not in known)
    body = build(key)
    if route == "/v1/sessions" and not path.startswith(WALL_OBJECTS):
        # The skeleton fills every optional field; a client session with the wall clock's
        # fields is itself a 422 (issue 23), which would hide the unknown key.
        for name in CLOCK_KEYS:
            body.pop(name, None)
    if isinstance(body, dict) and "uav" in body and "uavs" in body:
        # Issue 25: the skeleton fills both uav and uavs; a request with both is itself a 422
        # (naming uavs), which would hide the unknown key: keep the one the path is in.
        for name in ("uav",) if path.startswith(FLEET_OBJECTS) else ("uavs", "fleet"):
            body.pop(name, None)
    response = api.request(method.upper(), _url(route), json=body)
    assert response.status_code == 422, response.text
    body = response.json()
    expected = _join(path, key)
    fields = [e["field"] for e in body["errors"]]
    assert expected in fields, (expected, body)
    message = next(e["message"] for e in body["errors"] if e["field"] == expected)
    assert message.startswith("unknown field"), body


def _query_cases() -> list[tuple[str, str]]:
    """Every route's query, except the position feeds': real phone apps and trackers send
    keys of their own there, which those routes take and ignore (issue 23; tested in
    tests/service/feeds/)."""
    return [
        (method, route)
        for route, ops in _OPENAPI["paths"].items()
        for method in ops
        if method in ("get", "delete", "post") and not route.startswith("/v1/feeds/")
    ]


@pytest.mark.parametrize(("method", "route"), _query_cases())
@settings(max_examples=4, deadline=None, suppress_health_check=list(HealthCheck))
@given(key=_KEYS.filter(lambda k: k.isprintable() and "&" not in k and "=" not in k))
def test_an_unknown_query_parameter_is_422_naming_it(
    api: AsgiClient, method: str, route: str, key: str
) -> None:
    op = _operation(method, route)
    declared = {p["name"]: p for p in op.get("parameters", []) if p["in"] == "query"}
    assume(key not in declared and key.strip() == key and key)
    params: dict[str, Any] = {
        name: _skeleton(p.get("schema", {})) for name, p in declared.items() if p.get("required")
    }
    params[key] = "1"
    response = api.request(method.upper(), _url(route), params=params)
    assert response.status_code == 422, (route, response.text)
    assert response.json()["field"] == key


# --------------------------------------------------------------- the cases seen in the field


def test_solvr_is_refused_with_a_suggestion(api: AsgiClient) -> None:
    request = paper_request()
    request["solvr"] = request.pop("solver")
    body = api.post("/v1/plans", json=request).json()
    assert body["field"] == "solvr"
    assert body["detail"] == "solvr: unknown field; did you mean solver?"


def test_polcy_in_a_session_is_refused(api: AsgiClient) -> None:
    request = session_request()
    request["polcy"] = request.pop("policy")
    body = api.post("/v1/sessions", json=request).json()
    assert body["detail"] == "polcy: unknown field; did you mean policy?"


def test_a_slot_with_user_for_users_is_refused_and_the_slot_stays_open(api: AsgiClient) -> None:
    sid = api.post("/v1/sessions", json=session_request()).json()["id"]
    typo = {"slot": 1, "groups": [{"name": "g1", "user": [{"position_m": [0, 0]}]}]}
    body = api.post(f"/v1/sessions/{sid}/slots", json=typo).json()
    assert body["field"] == "groups[0].user"
    assert body["detail"] == "groups[0].user: unknown field; did you mean users?"
    fixed = {"slot": 1, "groups": [{"name": "g1", "users": [{"position_m": [0, 0]}]}]}
    assert api.post(f"/v1/sessions/{sid}/slots", json=fixed).status_code == 200


def test_unknown_group_on_a_decided_slot_is_422(api: AsgiClient) -> None:
    sid = api.post("/v1/sessions", json=session_request()).json()["id"]
    body = {"slot": 1, "groups": [{"name": "g1", "users": [{"position_m": [0, 0]}]}]}
    assert api.post(f"/v1/sessions/{sid}/slots", json=body).status_code == 200
    body["groups"][0]["name"] = "g9"
    answer = api.post(f"/v1/sessions/{sid}/slots", json=body)
    assert answer.status_code == 422 and answer.json()["field"] == "groups[0].name"


def test_origin_alt_typo_and_altitude_query_are_refused(api: AsgiClient) -> None:
    body = {"plan_id": "p", "origin": {"lat_deg": 47.4, "lon_deg": 8.5, "alt": 488}}
    answer = api.post("/v1/vehicles/uav1/mission", json=body).json()
    assert answer["detail"] == "origin.alt: unknown field; did you mean alt_m?"
    del body["origin"]["alt"]
    answer = api.post("/v1/vehicles/uav1/mission", json=body).json()
    assert answer["field"] == "origin.alt_m"  # required: never a silent 0
    query = {"lat": 47.4, "lon": 8.5, "altitude": 488}
    answer = api.get("/v1/plans/x/mission", params=query).json()
    assert answer["detail"] == "altitude: unknown field; did you mean alt?"


def test_truncated_json_is_invalid_json_with_line_and_column(api: AsgiClient) -> None:
    text = '{\n  "uav": {"start_m": [0, 0],\n  "horizon": '
    response = api.post("/v1/plans", content=text, headers={"content-type": "application/json"})
    assert response.status_code == 422
    body = response.json()
    assert body["error"] == "invalid_json" and (body["line"], body["column"]) == (3, 14)
    assert "line 3 column 14" in body["detail"] and body["field"] == "body"


@pytest.mark.parametrize("content_type", [None, "application/x-www-form-urlencoded", "text/plain"])
def test_a_body_that_is_not_declared_json_is_415_with_a_hint(
    api: AsgiClient, content_type: str | None
) -> None:
    headers = {"content-type": content_type} if content_type else {}
    response = api.post("/v1/plans", content=b'{"uav": {}}', headers=headers)
    assert response.status_code == 415
    body = response.json()
    assert body["error"] == "unsupported_media_type"
    assert "Content-Type: application/json" in body["detail"]
    ok = api.post(
        "/v1/plans",
        content=b"{}",
        headers={"content-type": "application/json; charset=utf-8"},
    )
    assert ok.status_code == 422  # declared JSON: validated (and found incomplete)


def test_browser_pages_are_not_api_and_ignore_query_strings(api: AsgiClient) -> None:
    assert api.get("/docs", params={"v": "2"}, headers={"Authorization": ""}).status_code == 200
