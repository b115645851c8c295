"""Real-shaped messages of each convention through its adapter, and every rejection."""

from __future__ import annotations

import json
from datetime import UTC, datetime

import pytest

from service.feeds import Fix, Rejected, osmand, owntracks, skycast, traccar
from service.feeds.record import KNOT_MPS, unix_time

TST = 1766617200  # 2025-12-24T23:00:00Z

# OwnTracks Android 2.x, MQTT mode (topic carries user and device).
ANDROID = {
    "_type": "location",
    "BSSID": "b0:be:76:aa:bb:cc",
    "SSID": "field-wifi",
    "acc": 12,
    "alt": 51,
    "batt": 81,
    "bs": 1,
    "conn": "w",
    "created_at": TST + 1,
    "lat": 48.85833,
    "lon": 2.29513,
    "m": 1,
    "t": "u",
    "tid": "jp",
    "tst": TST,
    "vac": 3,
    "vel": 18,
    "topic": "owntracks/jane/pixel",
}
# OwnTracks iOS 17.x: cog, p (pressure), inregions, _id; no BSSID; vel 0.
IOS = {
    "_type": "location",
    "_id": "5f1a9b2c",
    "acc": 5,
    "alt": 49,
    "batt": 55,
    "bs": 2,
    "cog": 271,
    "conn": "m",
    "created_at": TST,
    "inregions": ["base"],
    "lat": 48.8584,
    "lon": 2.2945,
    "m": 2,
    "p": 101.2,
    "t": "p",
    "tid": "JJ",
    "tst": TST,
    "vac": 4,
    "vel": 0,
}


def test_owntracks_android_mqtt_message_becomes_a_fix() -> None:
    fix = owntracks.parse_mqtt("owntracks/jane/pixel", json.dumps(ANDROID).encode())
    assert fix == Fix(
        "jane/pixel", "owntracks", float(TST), 48.85833, 2.29513, 51.0, None, 12.0, 5.0
    )


def test_owntracks_ios_http_message_takes_user_from_the_limit_headers() -> None:
    fix = owntracks.parse_http(IOS, "jj", "iphone")
    assert fix is not None
    assert (fix.user, fix.lat_deg, fix.accuracy_m, fix.speed_mps) == ("jj/iphone", 48.8584, 5, 0)


def test_owntracks_http_without_headers_uses_the_body_topic() -> None:
    fix = owntracks.parse_http(ANDROID, None, None)
    assert fix is not None and fix.user == "jane/pixel"


def test_owntracks_other_types_are_ignored_not_rejected() -> None:
    lwt = {"_type": "lwt", "tst": TST}
    transition = {
        "_type": "transition",
        "event": "enter",
        "lat": 1,
        "lon": 2,
        "tst": TST,
        "wtst": TST - 100,
        "acc": 10,
        "desc": "base",
        "t": "c",
        "tid": "jj",
    }
    assert owntracks.parse_mqtt("owntracks/a/b", json.dumps(lwt).encode()) is None
    assert owntracks.parse_mqtt("owntracks/a/b/event", json.dumps(transition).encode()) is None


@pytest.mark.parametrize(
    ("topic", "payload", "field", "reason"),
    [
        ("owntracks/a/b", b"\xff\xfe", "payload", "UTF-8"),
        ("owntracks/a/b", b"{not json", "payload", "not JSON"),
        ("owntracks/a/b", b"[1, 2]", "payload", "JSON object"),
        ("owntracks/a/b", b'{"lat": 1, "lon": 2}', "_type", "required"),
        ("owntracks/a", b'{"_type": "location", "lat": 1, "lon": 2}', "topic", "<user>"),
        ("owntracks/a/b", b'{"_type": "location", "lon": 2}', "lat", "required"),
        ("owntracks/a/b", b'{"_type": "location", "lat": 91, "lon": 2}', "lat", "at most 90"),
        ("owntracks/a/b", b'{"_type": "location", "lat": "x", "lon": 2}', "lat", "number"),
        ("owntracks/a/b", b'{"_type": "location", "lat": 1, "lon": 2, "acc": -1}', "acc", "least"),
        (
            "owntracks/a/b",
            b'{"_type": "location", "lat": 1, "lon": 2, "tst": "soon"}',
            "tst",
            "time",
        ),
        ("owntracks/a/b", b'{"_type": "location", "lat": true, "lon": 2}', "lat", "boolean"),
        ("owntracks/a/b", b'{"_type": "encrypted", "data": "abc"}', "_type", "encrypted"),
    ],
)
def test_owntracks_rejections_name_the_key(
    topic: str, payload: bytes, field: str, reason: str
) -> None:
    with pytest.raises(Rejected) as caught:
        owntracks.parse_mqtt(topic, payload)
    assert caught.value.field == field
    assert reason in caught.value.reason


def test_owntracks_http_with_only_a_user_header_names_the_device_header() -> None:
    with pytest.raises(Rejected, match="X-Limit-D"):
        owntracks.parse_http(IOS, "jj", None)


def test_osmand_query_of_the_osmand_app_and_traccar_client_before_9() -> None:
    # Traccar Client 8 (Android): GET /?id=...&timestamp=s&lat&lon&speed(knots)&bearing&altitude
    params = {
        "id": "123456",
        "timestamp": str(TST),
        "lat": "48.85833",
        "lon": "2.29513",
        "speed": "10.0",
        "bearing": "90.0",
        "altitude": "51.2",
        "accuracy": "8.0",
        "batt": "77.0",
        "charge": "false",
        "valid": "true",
        "cell": "208,1,1234,5678",
        "wifi": "aa:bb:cc:dd:ee:ff,-60",
    }
    fix = osmand.parse_query(params)
    assert fix.user == "123456" and fix.time_s == TST
    assert fix.speed_mps == pytest.approx(10 * KNOT_MPS)
    assert (fix.alt_m, fix.accuracy_m) == (51.2, 8.0)


def test_osmand_location_parameter_milliseconds_and_hdop() -> None:
    fix = osmand.parse_query(
        {"deviceid": "dog-7", "location": "48.1,2.2", "timestamp": str(TST * 1000), "hdop": "1.2"}
    )
    assert (fix.user, fix.lat_deg, fix.lon_deg, fix.time_s) == ("dog-7", 48.1, 2.2, TST)
    assert fix.accuracy_m == pytest.approx(1.2 * osmand.HDOP_UERE_M)


@pytest.mark.parametrize(
    "stamp",
    [
        "2025-12-24T23:00:00Z",
        "2025-12-24T23:00:00.000+00:00",
        "2025-12-24 23:00:00",
        "2025-12-25T00:00:00+01:00",
        str(TST),
        str(TST * 1000),
    ],
)
def test_time_forms_all_read_the_same_instant(stamp: str) -> None:
    assert unix_time(stamp, "timestamp") == TST


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"lat": "1", "lon": "2"}, "id"),
        ({"id": "a", "lon": "2"}, "lat"),
        ({"id": "a", "location": "1;2"}, "location"),
        ({"id": "a", "lat": "1", "lon": "200"}, "lon"),
        ({"id": "a", "lat": "1", "lon": "2", "timestamp": "yesterday"}, "timestamp"),
        ({"id": "a", "lat": "1", "lon": "2", "speed": "fast"}, "speed"),
        ({"id": "a", "lat": "1", "lon": "2", "altitude": "nan"}, "altitude"),
        ({"id": "a", "lat": "1", "lon": "2", "hdop": "-3"}, "hdop"),
    ],
)
def test_osmand_query_rejections_name_the_parameter(params: dict[str, str], field: str) -> None:
    with pytest.raises(Rejected) as caught:
        osmand.parse_query(params)
    assert caught.value.field == field


TRACCAR_CLIENT_9 = {
    "location": {
        "timestamp": "2025-12-24T23:00:00.000Z",
        "coords": {
            "latitude": 48.85833,
            "longitude": 2.29513,
            "accuracy": 4.7,
            "speed": 1.5,
            "heading": 182.3,
            "altitude": 60.1,
            "ellipsoidal_altitude": 107.0,
        },
        "is_moving": True,
        "odometer": 1532.4,
        "event": "motionchange",
        "battery": {"level": 0.63, "is_charging": False},
        "activity": {"type": "walking"},
        "uuid": "1d1f7a3e-4a0a-4a8e-9c2c-3f8c1b2a9d10",
        "extras": {},
    },
    "device_id": "48241179",
}


def test_traccar_client_9_json_body() -> None:
    fix = osmand.parse_json(TRACCAR_CLIENT_9)
    assert fix == Fix("48241179", "traccar-client", TST, 48.85833, 2.29513, 60.1, None, 4.7, 1.5)


def test_traccar_client_9_unknown_speed_is_no_speed() -> None:
    body = json.loads(json.dumps(TRACCAR_CLIENT_9))
    body["location"]["coords"]["speed"] = -1
    assert osmand.parse_json(body).speed_mps is None


@pytest.mark.parametrize(
    ("path", "value", "field"),
    [
        (("device_id",), None, "device_id"),
        (("location",), "x", "location"),
        (("location", "coords"), None, "location.coords"),
        (("location", "coords", "latitude"), "north", "location.coords.latitude"),
        (("location", "coords", "longitude"), None, "location.coords.longitude"),
        (("location", "timestamp"), "12/24/2025", "location.timestamp"),
        (("location", "coords", "accuracy"), -4, "location.coords.accuracy"),
    ],
)
def test_traccar_client_9_rejections(path: tuple[str, ...], value: object, field: str) -> None:
    body = json.loads(json.dumps(TRACCAR_CLIENT_9))
    target = body
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(Rejected) as caught:
        osmand.parse_json(body)
    assert caught.value.field == field


FORWARD = {
    "position": {
        "id": 912,
        "attributes": {
            "batteryLevel": 88,
            "distance": 3.1,
            "totalDistance": 1200.5,
            "motion": True,
            "ignition": False,
        },
        "deviceId": 4,
        "protocol": "teltonika",
        "serverTime": "2025-12-24T23:00:01.000+00:00",
        "deviceTime": "2025-12-24T22:59:59.000+00:00",
        "fixTime": "2025-12-24T23:00:00.000+00:00",
        "outdated": False,
        "valid": True,
        "latitude": 48.85833,
        "longitude": 2.29513,
        "altitude": 55.0,
        "speed": 5.0,
        "course": 90.0,
        "address": None,
        "accuracy": 0.0,
        "network": None,
        "geofenceIds": None,
    },
    "device": {
        "id": 4,
        "attributes": {},
        "groupId": 0,
        "calendarId": 0,
        "name": "team-red-1",
        "uniqueId": "352093081234567",
        "status": "online",
        "lastUpdate": "2025-12-24T23:00:01.000+00:00",
        "positionId": 911,
        "phone": None,
        "model": "FMB920",
        "contact": None,
        "category": "person",
        "disabled": False,
        "expirationTime": None,
    },
}


def test_traccar_forward_json() -> None:
    fix = traccar.parse_forward(FORWARD)
    assert (fix.user, fix.time_s, fix.alt_m) == ("352093081234567", TST, 55.0)
    assert fix.accuracy_m is None  # Traccar's 0.0 is "unknown"
    assert fix.speed_mps == pytest.approx(5 * KNOT_MPS)


@pytest.mark.parametrize(
    ("where", "key", "value", "field"),
    [
        ("device", "uniqueId", None, "device.uniqueId"),
        ("position", "valid", False, "position.valid"),
        ("position", "latitude", None, "position.latitude"),
        ("position", "longitude", "east", "position.longitude"),
        ("position", "fixTime", "noon", "position.fixTime"),
        ("position", "speed", -2, "position.speed"),
    ],
)
def test_traccar_forward_rejections(where: str, key: str, value: object, field: str) -> None:
    body = json.loads(json.dumps(FORWARD))
    body[where][key] = value
    with pytest.raises(Rejected) as caught:
        traccar.parse_forward(body)
    assert caught.value.field == field


def test_skycast_positions_take_both_forms_and_report_each_rejection() -> None:
    when = datetime.fromtimestamp(TST, UTC).isoformat()
    fixes, rejected = skycast.parse_positions(
        {
            "positions": [
                {"user": "a", "lat": 48.1, "lon": 2.2, "alt": 30, "time": when, "accuracy_m": 3},
                {"user": "b", "position_m": [10, -5], "time": TST},
                {"user": "c", "position_m": [1], "time": TST},
                {"user": "d", "lat": 48.1, "lon": 2.2, "position_m": [0, 0]},
                {"lat": 1, "lon": 2},
                {"user": "e", "lat": 1, "lon": 2, "batt": 3},
            ]
        }
    )
    assert [(i, f.user, f.time_s) for i, f in fixes] == [(0, "a", TST), (1, "b", TST)]
    assert fixes[1][1].position_m == (10.0, -5.0)
    assert [(i, r.field) for i, r in rejected] == [
        (2, "positions[2].position_m"),
        (3, "positions[3].lat"),
        (4, "positions[4].user"),
        (5, "positions[5].batt"),
    ]
