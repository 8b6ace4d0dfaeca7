"""The controller's convergence judge (sensorimotor.logic.convergence), on its own: the
relative and the absolute test, their hysteresis, e₀, the no-progress count, and its
refusals.  (The servo's use of it: test_servo's convergence tests.)"""

from __future__ import annotations

import numpy as np
import pytest

from sensorimotor.logic.convergence import NOISE_FLOOR, Convergence, NoProgress

SIGMA = np.array([0.5, 0.01])


def test_the_relative_test_is_a_fraction_of_the_first_error_with_hysteresis():
    c = Convergence(fraction=0.05, stall_after=0)
    big = np.array([100.0, 0.0])
    assert c.judge(big, SIGMA, converged=False) is False and c.e0 == 100.0
    assert c.judge(np.array([5.0, 0.0]), SIGMA, converged=False) is True  # 5% of e₀
    assert c.relative is True and c.within is False
    assert c.judge(np.array([5.1, 0.0]), SIGMA, converged=False) is False
    # once converged, it stays so up to twice the fraction, and not beyond
    assert c.judge(np.array([9.9, 0.0]), SIGMA, converged=True) is True
    assert c.judge(np.array([10.1, 0.0]), SIGMA, converged=True) is False
    assert c.e0 == 100.0  # (e₀ is the first error, not the latest)


def test_the_absolute_test_is_the_noise_floor_of_each_feature_or_the_tolerance_given():
    c = Convergence(fraction=1e-6)
    c.begin(np.array([1.0, 0.01]))  # e₀ of the order of σ: the relative test cannot pass
    floor = NOISE_FLOOR * SIGMA
    np.testing.assert_array_equal(c.tolerances(SIGMA), floor)
    assert c.judge(0.99 * floor, SIGMA, converged=False) is True and c.within is True
    assert c.relative is False
    assert c.judge(floor * [0.5, 1.01], SIGMA, converged=False) is False  # every feature
    assert c.judge(floor * [0.5, 1.99], SIGMA, converged=True) is True  # (hysteresis)
    given = Convergence(tolerance=[2.0, 0.5])
    np.testing.assert_array_equal(given.tolerances(SIGMA), [2.0, 0.5])
    # a tolerance of another length than the features servoed: the noise floor
    np.testing.assert_array_equal(given.tolerances(np.array([1.0, 1.0, 1.0])), [3.0] * 3)
    # no σ declared: only the relative test
    bare = Convergence(fraction=0.05)
    bare.begin(np.array([1.0, 0.0]))
    assert bare.judge(np.array([0.04, 0.0]), np.zeros(2), converged=False) is True
    assert bare.judge(np.array([0.06, 0.0]), np.zeros(2), converged=False) is False
    assert bare.within is False and bare.tolerances(np.zeros(2)).tolist() == [0.0, 0.0]


def test_e0_is_the_error_at_the_first_action_after_a_restart():
    c = Convergence(fraction=0.1)
    c.begin(np.array([3.0, 4.0]))
    c.begin(np.array([30.0, 40.0]))  # (kept: the first)
    assert c.e0 == 5.0
    assert c.judge(np.array([0.3, 0.4]), SIGMA * 0, converged=False) is True
    c.restart()
    assert c.e0 is None
    assert c.judge(np.array([0.3, 0.4]), SIGMA * 0, converged=False) is False  # e₀ = 0.5
    assert c.e0 == 0.5


def test_no_progress_counts_actions_in_a_row_without_a_one_percent_improvement():
    c = Convergence(stall_after=3)
    norms = [10.0, 9.95, 9.92, 9.91, 9.0, 9.0, 9.0, 8.99]
    got = [c.stalled(n, done=False) for n in norms]
    # 10 (best), 9.95 (1), 9.92 (2), 9.91 (3: said), 9.0 (best: 0), then 1, 2, 3 again
    assert got == [0, 0, 0, 3, 0, 0, 0, 3]
    assert c.stalled(8.99, done=True) == 0  # converged: the count starts again
    assert [c.stalled(9.5, False) for _ in range(3)] == [0, 0, 0]  # (9.5 its new best)
    c.restart(stall=True)
    assert c.stalled(100.0, False) == 0
    c.restart()  # (e₀ alone: the count goes on)
    assert [c.stalled(100.0, False) for _ in range(3)] == [0, 0, 3]
    assert Convergence(stall_after=0).stalled(1.0, False) == 0  # 0: never said


def test_no_progress_over_a_stay_counts_every_action_that_did_not_improve():
    p = NoProgress(consecutive=False)
    assert [p.step(n) for n in (5.0, 5.0, 4.0, 4.0)] == [0, 1, 1, 2]
    p.reset()
    assert p.step(100.0) == 0 and p.best == 100.0


@pytest.mark.parametrize(
    "settings, error",
    [
        ({"fraction": 0}, r"converged_fraction: expected a number > 0, got 0"),
        ({"fraction": True}, r"converged_fraction: expected a number, got True"),
        ({"fraction": float("nan")}, r"converged_fraction: expected a number > 0"),
        ({"tolerance": [1.0, 0.0]}, r"tolerance: expected positive numbers"),
        ({"tolerance": "wide"}, r"tolerance"),
        ({"stall_after": -1}, r"stall_after"),
    ],
)
def test_a_bad_setting_is_refused_by_name(settings, error):
    with pytest.raises(ValueError, match=error):
        Convergence(**settings)
