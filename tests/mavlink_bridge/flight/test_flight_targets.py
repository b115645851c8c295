"""Target rows of the flight view: formatted once per change, never shared between views."""

from __future__ import annotations

from mavlink_bridge.flight.targets import Target, iso

T0 = 1_800_000_000.0


def test_target_row_follows_every_change_and_is_a_new_dict_each_time() -> None:
    target = Target(3, (10.0, -2.5), T0, sent_at=T0, scheduled_at=T0 + 5.0)
    first = target.row()
    assert first == {
        "slot": 3,
        "target_m": [10.0, -2.5],
        "sent_at": iso(T0),
        "reached_at": None,
        "scheduled_at": iso(T0 + 5.0),
        "late_s": None,
        "miss_m": None,
    }
    first["target_m"].append(99.0)  # a caller's change stays its own
    first["late_s"] = "mine"
    assert target.row()["target_m"] == [10.0, -2.5] and target.row()["late_s"] is None
    target.miss_m = 3.21234
    target.reached_at = T0 + 5.25
    again = target.row()
    assert (again["miss_m"], again["late_s"], again["reached_at"]) == (3.212, 0.25, iso(T0 + 5.25))
    assert again is not target.row()
