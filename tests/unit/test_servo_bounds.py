"""Pinned at the workspace's bounds, and the probe out (sensorimotor.logic.bounds), on
their own.  (The servo's use of them: test_servo's bound tests, and test_recovery's
corner on the bus.)"""

from __future__ import annotations

import numpy as np

from sensorimotor.logic.bounds import BoundProbe, blocked, pinned

LO, HI = np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, 2.0])


def test_pinned_is_held_at_a_bound_or_pushed_beyond_one():
    x = np.array([1.0, -1.0, 0.5])
    held = np.array([True, False, False])
    u = np.array([0.0, -0.1, 0.2])  # x₂ at its lower bound, pushed below it
    np.testing.assert_array_equal(pinned(held, x, u, LO, HI), [1, -1, 0])
    # at a bound but pulled inwards, not held: not pinned; held inside the box: not pinned
    np.testing.assert_array_equal(
        pinned(np.array([False, False, True]), x, np.array([-0.1, 0.1, 0.0]), LO, HI), [0, 0, 0]
    )


def test_blocked_is_what_the_interface_did_not_carry_out_of_the_laws_last_u():
    x0, u0 = np.array([0.0, 0.0, 1.0]), np.array([0.2, -0.1, 0.05])
    assert blocked(None, x0).tolist() == [0, 0, 0]
    np.testing.assert_array_equal(blocked((x0, u0), x0 + u0), [0, 0, 0])  # all as asked
    # scaled down to a step bound, direction kept: still as asked
    np.testing.assert_array_equal(blocked((x0, u0), x0 + 0.3 * u0), [0, 0, 0])
    # the second coordinate stopped by a bound the box does not state
    np.testing.assert_array_equal(blocked((x0, u0), x0 + u0 * [1, 0.05, 1]), [0, -1, 0])
    # nothing moved (by less than a tenth of u overall): every asked coordinate is cut
    np.testing.assert_array_equal(blocked((x0, u0), x0 + 0.01 * u0), [1, -1, 1])
    assert blocked((x0, np.zeros(3)), x0).tolist() == [0, 0, 0]  # nothing asked


def test_the_probe_comes_after_its_count_without_progress_and_takes_the_pins_in_turn():
    probe = BoundProbe(after=3, fraction=0.1)
    sides = np.array([1, -1, 0])  # pinned up on x₁, down on x₂
    got = [probe.step(sides, LO, HI, norm=5.0, done=False) for _ in range(4)]
    # the first sets the best; three more without a 1% improvement: the last probes x₁
    assert got[:3] == [None, None, None]
    np.testing.assert_allclose(got[3], [-0.2, 0.0, 0.0])  # inwards, 0.1 × its width
    later = [probe.step(sides, LO, HI, norm=5.0, done=False) for _ in range(4)]
    assert later[:3] == [None, None, None]  # (the count, and the best, start again)
    np.testing.assert_allclose(later[3], [0.0, 0.2, 0.0])  # the next pin, in turn
    # an improvement is not counted; nothing pinned, or the target reached, ends the stay
    assert probe.step(sides, LO, HI, norm=1.0, done=False) is None
    assert probe.step(np.zeros(3), LO, HI, norm=1.0, done=False) is None
    assert [probe.step(sides, LO, HI, 1.0, done=True) for _ in range(5)] == [None] * 5
    assert BoundProbe(after=0, fraction=0.1).step(sides, LO, HI, 5.0, False) is None
