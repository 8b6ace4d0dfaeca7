"""The exploration of Â's unknown columns (sensorimotor.logic.explore), on its own:
which columns, the probes and their returns, the rounds, and its refusals.  (The servo's
use of it: test_servo's exploration tests.)"""

from __future__ import annotations

import numpy as np
import pytest

from sensorimotor.logic.explore import Explorer, rank_deficient

TASK = ("q1", "q2", "q3")
LO, HI = np.array([-1.0, -2.0, 0.0]), np.array([1.0, 2.0, 0.5])
SCALE = np.array([1.0, 1.0])


def probe_all(ex: Explorer, A, x):
    """The actions of one round from ``x``: (column probed, u) for each probe, with the
    return between them taken."""
    out = []
    while unknown := ex.due(A, SCALE):
        u, _ = ex.next(unknown, x, (LO, HI))
        if u is None:
            return out
        out.append((int(np.flatnonzero(u)[0]), u))
        np.testing.assert_array_equal(ex.take_back(), -u)
        assert ex.back is None
    return out


def test_from_a_zero_jacobian_each_column_is_probed_once_inwards_and_stepped_back():
    ex = Explorer(TASK, fraction=0.1, tries=3, wait=2)
    x = np.array([0.9, -1.0, 0.1])
    probes = probe_all(ex, np.zeros((2, 3)), x)
    assert [j for j, _ in probes] == [0, 1, 2]  # back to back, in order
    # a tenth of each box width, towards the farther bound
    np.testing.assert_allclose([u[j] for j, u in probes], [-0.2, 0.4, 0.05])
    assert ex.explored == {0: 1, 1: 1, 2: 1}


def test_a_column_still_unknown_waits_then_gets_twice_the_step_until_its_tries_run_out():
    ex = Explorer(TASK, fraction=0.1, tries=3, wait=2)
    x = np.zeros(3)
    A = np.array([[1.0, 0.0, 2.0], [0.0, 0.0, 1.0]])  # q2's column zero: rank 2 = min(m, n)
    assert ex.due(A, SCALE) == []  # full rank: an estimator that says nothing, no episode
    A[:, 2] = 0.0  # rank 1: deficient
    seen = []
    for _ in range(40):
        unknown = ex.due(A, SCALE)
        if not unknown:
            break
        u, why = ex.next(unknown, x, (LO, HI))
        seen.append(None if u is None else round(float(u[np.flatnonzero(u)[0]]), 12))
        if u is not None:
            ex.take_back()
    # round 1: q2 and q3 once, back to back; then 2 waits before each later probe, of
    # twice the step in round 2 and four times in round 3
    wait = [None, None]
    assert seen == [0.4, 0.05, *wait, 0.8, *wait, 0.1, *wait, 1.6, *wait, 0.2]
    assert ex.explored == {1: 3, 2: 3} and ex.due(A, SCALE) == []  # now counted as zero
    assert why == "probing q3: its column of Â is unknown (probe 3 of 3)"


def test_the_estimators_word_decides_and_a_column_unknown_again_starts_afresh():
    ex = Explorer(TASK, fraction=0.1, tries=1, wait=0)
    A = np.ones((2, 3))
    ex.reported = [1]  # (the estimator says: q2 never excited, whatever its values)
    assert ex.due(A, SCALE) == [1]
    ex.next([1], np.zeros(3), (LO, HI))
    assert ex.due(A, SCALE) == []  # its one try spent
    ex.reported = [0]  # q1 unknown now, q2 known
    assert ex.due(A, SCALE) == [0]
    ex.next([0], np.zeros(3), (LO, HI))
    ex.reported = [0, 1]  # q2 unknown again (the estimator was reset): probed afresh
    assert ex.due(A, SCALE) == [1] and ex.explored == {0: 1}
    ex.reported = None  # an estimator that does not say: columns exactly zero, if any
    assert ex.due(A, SCALE) == []


def test_without_a_pose_or_a_box_the_probe_is_the_fraction_itself_and_0_never_explores():
    u, _ = Explorer(TASK, 0.25, 1, 0).next([2])
    np.testing.assert_array_equal(u, [0.0, 0.0, 0.25])
    assert Explorer(TASK, 0.0, 3, 10).due(np.zeros((2, 3)), SCALE) == []


def test_rank_is_judged_on_the_scaled_rows():
    A = np.array([[1e3, 2e3], [1e-9, 0.0]])  # px per m, and (tiny) rad per m
    assert rank_deficient(A, np.ones(2))  # unscaled: the second row is lost in the first
    assert not rank_deficient(A, np.array([1e3, 1e-9]))
    assert rank_deficient(np.zeros((2, 4)), np.ones(2))


@pytest.mark.parametrize(
    "args, error",
    [
        ((-0.1, 3, 10), r"explore_fraction: expected a number >= 0, got -0.1"),
        (("x", 3, 10), r"explore_fraction: expected a number, got 'x'"),
        ((0.1, -1, 10), r"explore_tries"),
        ((0.1, 3, 1.5), r"explore_wait"),
    ],
)
def test_a_bad_setting_is_refused_by_name(args, error):
    with pytest.raises(ValueError, match=error):
        Explorer(TASK, *args)
