"""One sim followed, of any on the bus (sensorimotor.logic.simlock)."""

import pytest

from sensorimotor.logic.simlock import ForeignSim, SimLock


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_the_first_sim_is_followed_and_another_is_refused_and_counted_once_by_name():
    clock = Clock()
    lock = SimLock(handover=3.0, clock=clock)
    assert lock.state("a").use and lock.boot == "a"
    first, again = lock.state("b"), lock.state("b")
    assert (first.use, first.first) == (False, True)
    assert (again.use, again.first) == (False, False)
    with pytest.raises(ForeignSim, match="boot: features of sim 'b', not of the sim followed"):
        lock.check("features", "b")
    lock.check("features", "a")  # the followed sim's
    lock.check("features", None)  # a sensor that does not say
    assert lock.report() == {
        "stack": "",
        "boot": "a",
        "refused": {"b": 3},
        "refused_others": 0,
        "handovers": 0,
    }


def test_a_silent_sim_hands_over_to_the_next_after_the_handover_and_a_gone_one_at_once():
    clock = Clock()
    lock = SimLock(handover=3.0, clock=clock)
    lock.state("a")
    clock.t = 2.9
    assert not lock.state("b").use  # a is still heard from within 3 s
    clock.t = 3.1
    verdict = lock.state("b")
    assert (verdict.use, verdict.new, lock.boot, lock.handovers) == (True, True, "b", 1)
    assert not lock.state("a").use  # and now a is the stranger
    lock.gone()
    assert lock.state("c").new and lock.boot == "c"


def test_a_state_that_names_no_sim_is_refused_once_one_is_followed():
    lock = SimLock(clock=Clock())
    assert lock.state(None).use  # nothing followed yet: an older sim
    assert lock.state("a").use
    assert not lock.state(None).use


def test_a_flood_of_made_up_boots_is_counted_not_kept():
    lock = SimLock(clock=Clock())
    lock.state("a")
    for i in range(1000):
        lock.state(f"x{i}")
    r = lock.report()
    assert len(r["refused"]) == SimLock.NAMED and r["refused_others"] == 1000 - SimLock.NAMED


def test_a_sim_of_another_stack_is_refused_whatever_its_boot():
    clock = Clock()
    lock = SimLock(clock=clock, stack="up7447")
    assert not lock.state("b", "up7471").use
    assert not lock.state("b", None).use  # a sim that names no stack
    clock.t = 100.0  # however long the stack's own is silent
    assert not lock.state("b", "up7471").use
    assert lock.state("a", "up7447").use and lock.boot == "a"


def test_a_handover_must_be_positive():
    with pytest.raises(ValueError, match="handover: expected a positive number"):
        SimLock(handover=0)
