"""``POST /v1/plans`` with churn: ``null`` track entries, and the simulate round trip."""

from __future__ import annotations

import json

from planner import problem_from_request, simulate
from tests.planner.conftest import paper_request
from tests.planner.test_churn import TIMING, churn_request
from tests.service.conftest import AsgiClient
from tests.utils.reference import check_result


def test_posting_the_simulated_tracks_reproduces_the_offline_result(api: AsgiClient) -> None:
    request = paper_request(6, slots=5, duration_s=10.0)
    doc = json.loads(
        json.dumps(simulate(problem_from_request(request), poisson_rate=3.0, seed=2))
    )
    assert any(p is None for slot in doc["tracks_m"] for users in slot for p in users)
    rebuilt = churn_request(doc, request)
    response = api.post("/v1/plans", json=rebuilt)
    assert response.status_code == 201, response.text
    body = response.json()
    stored = {k: v for k, v in body.items() if k not in TIMING | {"id", "created_at"}}
    assert stored == {k: v for k, v in doc["offline"].items() if k not in TIMING}
    check_result(rebuilt, body)
    again = api.get(f"/v1/plans/{body['id']}")
    assert again.json()["total_rate_bps_hz"] == doc["offline"]["total_rate_bps_hz"]


def test_a_user_absent_in_every_slot_is_422_naming_the_field(api: AsgiClient) -> None:
    request = paper_request(1, slots=4, duration_s=8.0, method="asm")
    request["groups"][0]["users"][2] = {"name": "ghost", "track_m": [None] * 4}
    response = api.post("/v1/plans", json=request)
    assert response.status_code == 422, response.text
    assert response.json()["field"] == "groups[0].users[2].track_m"
