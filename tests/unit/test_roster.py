"""The sensors that are part of a stack (sensorimotor.logic.roster)."""

import pytest

from sensorimotor.logic.roster import Roster, stack_sensors


def test_only_members_are_admitted_and_strangers_are_counted_by_name():
    r = Roster(["camera"])
    assert r.admits("camera")
    assert not r.admits("tracker") and not r.admits("tracker")
    assert r.report() == {"members": ["camera"], "strangers": {"tracker": 2}, "strangers_others": 0}


def test_an_adopted_sensor_is_a_member_from_then_on():
    r = Roster(["camera"])
    r.admits("tracker")
    assert r.adopt("tracker") is True and r.adopt("tracker") is False
    assert r.admits("tracker") and r.report()["strangers"] == {}


def test_no_roster_admits_every_sensor():
    r = Roster(None)
    assert r.admits("anything") and r.adopt("x") is False


def test_made_up_ids_are_counted_not_kept():
    r = Roster(["camera"])
    for i in range(500):
        r.admits(f"rogue{i}")
    rep = r.report()
    assert len(rep["strangers"]) == Roster.NAMED and rep["strangers_others"] == 500 - Roster.NAMED


@pytest.mark.parametrize(
    ("sensor", "match"),
    [
        ("", "sensor: expected a sensor's id"),
        ("a/b", "sensor: expected a sensor's id"),
        ("x" * 65, "sensor: expected a sensor's id"),
        (3, "sensor: expected a sensor's id"),
    ],
)
def test_a_bad_id_is_refused_by_name(sensor, match):
    with pytest.raises(ValueError, match=match):
        Roster([]).adopt(sensor)


def test_a_roster_has_a_most():
    r = Roster([f"s{i}" for i in range(Roster.MOST)])
    with pytest.raises(ValueError, match="sensor: the stack has 16 sensors already"):
        r.adopt("one-more")


def test_a_stack_defaults_to_the_scenes_sensor_services():
    assert stack_sensors("beam", None) == ["camera"]
    assert stack_sensors("ultrasound", None) == ["camera", "force", "ultrasound"]
    assert stack_sensors("beam", ["tracker"]) == ["tracker"]
