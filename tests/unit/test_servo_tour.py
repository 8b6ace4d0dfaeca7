"""The controller's tour of key poses (sensorimotor.logic.tour), on its own: its plan,
its moves through an ideal or a limited position interface, and its refusals.  (The
servo's use of it: test_servo's tour test.)"""

from __future__ import annotations

import numpy as np
import pytest

from sensorimotor.logic.tour import LIMITS, PATIENCE, Tour, inwards

LO, HI = np.array([-1.0, -1.0, -0.5, -2.0]), np.array([1.0, 1.0, 0.5, 2.0])
W = HI - LO
TASK = ("px", "py", "pz", "pitch")


def drive(tour: Tour, x, interface=lambda x, u: x + u, limit: int = 5000):
    """The tour's moves through ``interface`` until it is done: (poses, moves)."""
    path, moves = [np.array(x, float)], []
    for _ in range(limit):
        move = tour.next(path[-1])
        if move is None:
            return np.array(path), moves
        moves.append(move)
        path.append(interface(path[-1], move[0]))
    raise AssertionError("the tour never ended")


def test_the_plan_is_each_key_pose_then_a_probe_out_and_back_along_each_axis():
    x = np.array([0.9, 0.0, 0.0, 0.0])
    key = np.array([-0.5, 0.5, 0.2, 1.0])
    t = Tour(x, (LO, HI), TASK, poses=3, amplitude=0.1, key_poses=[key], seed=4)
    assert len(t.waypoints) == 3 * (1 + 2 * 4) + 1
    starts = [p for p, _, what in t.waypoints if what == "moving"]
    np.testing.assert_array_equal(starts[0], x)  # where it stands, first
    np.testing.assert_array_equal(starts[1], key)  # then the given key poses
    margin = 0.15 * W  # the drawn ones leave room for their probes
    assert np.all(starts[2] >= LO + margin) and np.all(starts[2] <= HI - margin)
    for k, p in enumerate(starts):
        mine = [(q, what) for q, i, what in t.waypoints if i == k][1:]
        for j in range(4):
            (out, probing), (back, what) = mine[2 * j], mine[2 * j + 1]
            assert probing == f"probing {TASK[j]}" and what == "back"
            step = out - p
            assert np.count_nonzero(step) == 1  # one axis alone
            assert step[j] == pytest.approx(inwards(p, j, 0.1 * W[j], LO, HI))
            assert abs(step[j]) == pytest.approx(0.1 * W[j])  # (room for all of it)
            np.testing.assert_array_equal(back, p)
    (last, k, what) = t.waypoints[-1]
    assert what == "returning" and k == 0
    np.testing.assert_array_equal(last, x)
    # the same seed draws the same tour
    again = Tour(x, (LO, HI), TASK, poses=3, amplitude=0.1, key_poses=[key], seed=4)
    np.testing.assert_array_equal(again.waypoints[-10][0], t.waypoints[-10][0])


def test_inwards_steps_towards_the_farther_bound_and_never_past_it():
    x = np.array([0.9, -0.95])
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    assert inwards(x, 0, 0.5, lo, hi) == pytest.approx(-0.5)
    assert inwards(x, 1, 0.5, lo, hi) == pytest.approx(0.5)
    assert inwards(x, 0, 5.0, lo, hi) == pytest.approx(-1.9)  # to the bound, no further


def test_through_an_ideal_interface_it_visits_every_waypoint_within_its_step_and_settles():
    x = np.array([0.2, -0.3, 0.1, 0.5])
    t = Tour(x, (LO, HI), TASK, poses=2, amplitude=0.05, step=0.04, settle=3)
    path, moves = drive(t, x)
    for p, _, _ in t.waypoints:
        assert np.min(np.abs(path - p).max(axis=1)) < 1e-12, p
    us = np.array([u for u, _ in moves])
    assert np.all(np.abs(us) <= 0.04 * W + 1e-12)
    assert np.all(path >= LO - 1e-12) and np.all(path <= HI + 1e-12)
    np.testing.assert_allclose(path[-1], x, atol=1e-12)
    still = [why for u, why in moves if not np.any(u)]
    assert len(still) == 3 * len(t.waypoints)  # settle actions at each waypoint
    assert set(still) == {"tour: standing still, for the body to settle"}
    assert t.skipped == 0 and t.where()["waypoint"] == len(t.waypoints) + 1
    # what it says it is doing, on the way
    first = next(why for u, why in moves if np.any(u))  # (after settling where it stands)
    assert first == "tour: key pose 1 of 2, probing px (waypoint 2 of 19)"


def test_a_waypoint_the_interface_cannot_reach_is_skipped_after_its_patience():
    """px cannot go above 0.3 (a joint limit short of the box): each waypoint beyond it
    is given up after PATIENCE actions without progress, and counted."""
    x = np.zeros(4)  # (its px probe goes up, to 0.4)

    def limited(x, u):
        y = x + u
        y[0] = min(y[0], 0.3)
        return y

    t = Tour(x, (LO, HI), TASK, poses=1, amplitude=0.2, step=0.05, settle=0)
    beyond = sum(p[0] > 0.3 for p, _, _ in t.waypoints)
    path, moves = drive(t, x, limited)
    assert beyond == 1 and t.skipped == 1
    assert len(moves) > PATIENCE
    np.testing.assert_allclose(path[-1], x, atol=1e-12)


@pytest.mark.parametrize(
    "settings, error",
    [
        ({"poses": 0}, r"poses: expected an integer in \[1, 100\], got 0"),
        ({"poses": 2.5}, r"poses: expected an integer in \[1, 100\], got 2.5"),
        ({"amplitude": 1.0}, r"amplitude: expected a number in \[0.0001, 0.25\], got 1.0"),
        ({"step": True}, r"step: expected a number"),
        ({"seed": -1}, r"seed: expected an integer in \[0, 4294967296\]"),
        ({"settle": 101}, r"settle: expected an integer in \[0, 100\]"),
        ({"poses": 2, "key_poses": [[5.0, 0, 0, 0]]}, "key_poses: expected poses inside"),
        ({"poses": 2, "key_poses": [[0.0, 0.0]]}, "key_poses: expected fewer than 2 poses of 4"),
        ({"poses": 2, "key_poses": [[0, 0, 0, 0]] * 2}, "key_poses: expected fewer than 2"),
        ({"poses": 2, "key_poses": [[np.nan, 0, 0, 0]]}, "key_poses: expected fewer than 2"),
    ],
)
def test_a_setting_out_of_range_is_refused_by_name(settings, error):
    with pytest.raises(ValueError, match=error):
        Tour(np.zeros(4), (LO, HI), TASK, **settings)
    assert set(LIMITS) == {"poses", "amplitude", "step"}
