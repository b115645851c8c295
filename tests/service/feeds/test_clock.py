"""The wall clock's state machine and the choice of users at a deadline (fake clock)."""

from __future__ import annotations

import pytest

from service.feeds.clock import (
    ClockConfig,
    Decide,
    Done,
    StoredFix,
    Wait,
    WallClock,
    select_users,
)

ORIGIN = {"lat_deg": 48.0, "lon_deg": 2.0, "alt_m": 100.0}


def config(**over: object) -> ClockConfig:
    data = {
        "t0_s": 1000.0,
        "slot_s": 5.0,
        "unknown_users": "ignore",
        "max_age_s": 10.0,
        "max_accuracy_m": 50.0,
        "origin": ORIGIN,
        "roster": [
            {"user": "a/p", "group": "g1"},
            {"user": "b", "group": "g2"},
            {"user": "c", "group": "g2"},
        ],
    }
    data.update(over)
    return ClockConfig.from_json(data)


def test_waits_for_t0_then_decides_each_slot_at_its_deadline() -> None:
    clock = WallClock(1000.0, 5.0, 3)
    assert clock.step(0, 999.0) == Wait(1000.0)
    assert clock.step(0, 1000.0) == Decide(1, 1000.0, 0.0)
    assert clock.step(1, 1004.9) == Wait(1005.0)
    assert clock.step(1, 1005.25) == Decide(2, 1005.0, 0.25)
    assert clock.step(3, 2000.0) == Done()


def test_a_replica_that_comes_back_late_decides_the_missed_slot_first_with_its_lateness() -> None:
    clock = WallClock(1000.0, 5.0, 4)
    step = clock.step(1, 1017.0)  # slots 2 (1005) and 3 (1010) are overdue
    assert step == Decide(2, 1005.0, 12.0)


def fix(user: str, time_s: float, lat: float = 48.0005, accuracy: float | None = 5.0) -> StoredFix:
    return StoredFix(user, time_s, lat, 2.0, 100.0, None, accuracy, "owntracks")


def test_fresh_accurate_fixes_count_the_rest_are_absent_with_their_reason() -> None:
    now = 2000.0
    fixes = [
        fix("a/p", now - 1.0),
        fix("b", now - 11.0),  # older than max_age_s
        fix("c", now - 1.0, accuracy=80.0),  # worse than max_accuracy_m
        fix("stranger", now),  # not in the roster, unknown_users ignore
    ]
    chosen = select_users(fixes, config(), ["g1", "g2"], now)
    assert [u for u, _ in chosen.users["g1"]] == ["a/p"]
    assert chosen.users["g2"] == []
    east, north = chosen.users["g1"][0][1]
    assert east == pytest.approx(0.0, abs=1e-6)
    assert north == pytest.approx(0.0005 * 111_200, rel=0.01)
    assert chosen.used == [
        {"user": "a/p", "group": "g1", "age_s": 1.0, "accuracy_m": 5.0, "source": "owntracks"}
    ]
    assert {(a["user"], a["reason"]) for a in chosen.absent} == {
        ("b", "stale"),
        ("c", "inaccurate"),
    }


def test_a_roster_user_that_never_reported_is_absent_and_unknown_users_can_join_a_group() -> None:
    chosen = select_users([fix("stranger", 10.0)], config(unknown_users="g2"), ["g1", "g2"], 11.0)
    assert [u for u, _ in chosen.users["g2"]] == ["stranger"]
    assert {a["user"]: a["reason"] for a in chosen.absent} == {
        "a/p": "no_fix",
        "b": "no_fix",
        "c": "no_fix",
    }


def test_a_fix_from_the_future_beyond_the_tolerance_does_not_count() -> None:
    chosen = select_users([fix("a/p", 1010.0), fix("b", 1004.0)], config(), ["g1", "g2"], 1000.0)
    assert chosen.users["g1"] == []
    assert [u for u, _ in chosen.users["g2"]] == ["b"]
    assert chosen.absent[0]["reason"] == "future"


def test_the_selection_is_what_freshness_and_the_roster_say_of_each_fix() -> None:
    """:func:`select_users` (its checks inlined for speed) against the plain rule: each fix
    of a user the session takes counts when :func:`freshness` has no reason, in user order;
    the roster's users without a fix are absent with ``no_fix``."""
    from service.feeds.clock import freshness, local_m

    now = 5000.0
    fixes = [
        fix(
            f"u{i:03d}",
            now - (i % 7) * 2.0 + (7.0 if i % 11 == 0 else 0.0),
            48.0 + i * 1e-5,
            accuracy=None if i % 5 == 0 else float(i % 90),
        )
        for i in range(120)
    ][::-1]
    fixes.append(StoredFix("local", now - 1.0, None, None, None, (3.0, 4.0), None, "skycast"))
    roster = [{"user": f"u{i:03d}", "group": f"g{i % 3}"} for i in range(0, 130, 2)]
    for unknown in ("ignore", "g1"):
        cfg = config(roster=roster, unknown_users=unknown, max_age_s=9.0)
        got = select_users(fixes, cfg, ["g0", "g1"], now)
        users: dict[str, list[tuple[str, tuple[float, float]]]] = {"g0": [], "g1": []}
        used, absent = [], []
        for f in sorted(fixes, key=lambda f: f.user):
            group = cfg.group_of(f.user)
            if group is None or group not in users:
                continue
            age = round(now - f.time_s, 3)
            reason = freshness(f, cfg, now)
            if reason is not None:
                absent.append({"user": f.user, "group": group, "age_s": age, "reason": reason})
                continue
            users[group].append((f.user, local_m(f, cfg.origin)))
            used.append(
                {
                    "user": f.user,
                    "group": group,
                    "age_s": age,
                    "accuracy_m": f.accuracy_m,
                    "source": f.source,
                }
            )
        seen = {f.user for f in fixes}
        absent += [
            {"user": u, "group": cfg.roster[u], "age_s": None, "reason": "no_fix"}
            for u in sorted(set(cfg.roster) - seen)
        ]
        assert {"stale", "future", "inaccurate", "no_fix"} <= {a["reason"] for a in absent}
        assert used and got.used == used and got.absent == absent
        assert got.users.keys() == users.keys()
        for group, expected in users.items():
            assert [u for u, _ in got.users[group]] == [u for u, _ in expected]
            for (_, p), (_, q) in zip(got.users[group], expected, strict=True):
                assert p == pytest.approx(q, abs=1e-6)
