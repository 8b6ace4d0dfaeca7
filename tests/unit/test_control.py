"""The motor action against the paper's closed-form laws."""

import numpy as np
import pytest

from sensorimotor.control import motor_action
from sensorimotor.maths import sat

RNG = np.random.default_rng(7)


def test_sat_keeps_direction_and_bounds_the_largest_component():
    v = np.array([3.0, -6.0, 1.5])
    s = sat(v, 2.0)
    assert np.abs(s).max() == pytest.approx(2.0)
    np.testing.assert_allclose(s, v / 3.0)  # same direction, scaled as a whole


def test_sat_leaves_small_vectors_and_none_alone():
    v = np.array([0.1, -0.2])
    np.testing.assert_array_equal(sat(v, 1.0), v)
    np.testing.assert_array_equal(sat(100 * v, None), 100 * v)


@pytest.mark.parametrize(("m", "n"), [(2, 4), (5, 3), (3, 3)])
def test_three_cases_match_the_closed_forms(m, n):
    A = RNG.normal(size=(m, n))
    y, y_star = RNG.normal(size=m), RNG.normal(size=m)
    e = y - y_star
    if n > m:
        want = -0.7 * A.T @ np.linalg.inv(A @ A.T) @ e
    elif m > n:
        want = -0.7 * np.linalg.inv(A.T @ A) @ A.T @ e
    else:
        want = -0.7 * np.linalg.inv(A) @ e
    np.testing.assert_allclose(motor_action(A, y, y_star, 0.7), want, rtol=1e-10, atol=1e-12)


def test_right_pseudo_inverse_solves_the_features_exactly():
    A = RNG.normal(size=(2, 4))
    e = np.array([0.3, -0.1])
    u = motor_action(A, e, np.zeros(2), gain=1.0)
    np.testing.assert_allclose(A @ u, -e, atol=1e-12)


def test_saturation_is_applied_to_the_error_before_the_inverse():
    A = np.eye(2)
    u = motor_action(A, [10.0, 5.0], [0.0, 0.0], gain=1.0, limit=1.0)
    np.testing.assert_allclose(u, [-1.0, -0.5])


@pytest.mark.parametrize(
    "A",
    [
        np.zeros((2, 2)),
        np.array([[1.0, 2.0], [2.0, 4.0]]),
        np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]),
    ],
)
def test_singular_matrix_raises_without_damping_and_is_finite_with_it(A):
    y = np.ones(A.shape[0])
    with pytest.raises(ValueError, match="A: matrix is singular"):
        motor_action(A, y, np.zeros_like(y), 1.0)
    u = motor_action(A, y, np.zeros_like(y), 1.0, damping=0.1)
    assert np.isfinite(u).all()


def test_damped_least_squares_formula():
    A = RNG.normal(size=(3, 2))
    e = RNG.normal(size=3)
    mu = 0.3
    want = -np.linalg.solve(A.T @ A + mu**2 * np.eye(2), A.T @ e)
    np.testing.assert_allclose(motor_action(A, e, np.zeros(3), 1.0, damping=mu), want)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"A": np.ones(3)}, r"A: expected shape \(k, k\)"),
        ({"y": np.ones(3)}, r"y: expected shape \(2,\)"),
        ({"y_star": [np.nan, 0.0]}, "y_star: contains NaN"),
        ({"A": [[np.inf, 0.0], [0.0, 1.0]]}, "A: contains NaN or Inf"),
        ({"gain": -1.0}, "gain: expected a number >= 0"),
        ({"damping": -0.1}, "damping: expected a number >= 0"),
        ({"limit": 0.0}, "limit: expected a number > 0"),
        ({"gain": "fast"}, "gain: expected a number"),
    ],
)
def test_bad_inputs(kwargs, match):
    args = {"A": np.eye(2), "y": np.ones(2), "y_star": np.zeros(2), "gain": 0.5}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        motor_action(**args)


def test_huge_matrix_with_damping_gives_a_finite_action_or_a_clear_error():
    A = np.array([[1e200, 0.0], [0.0, 1e-200]])
    u = motor_action(A, [1.0, 1.0], [0.0, 0.0], 1.0, damping=1e-3)
    assert np.isfinite(u).all()
    with pytest.raises(ValueError, match="A: matrix is singular"):
        motor_action(A, [1.0, 1.0], [0.0, 0.0], 1.0)


def test_a_near_singular_jacobian_is_reported_and_the_bounded_action_keeps_its_direction():
    from sensorimotor.control import NEAR_SINGULAR, action

    A = np.diag([1.0, 1e-9])  # cond 1e9: the exact law asks for u_1 ≈ 1e9 × e_1
    y, y_star = np.array([0.1, 0.1]), np.zeros(2)
    free = action(A, y, y_star, gain=1.0)
    assert free.condition == pytest.approx(1e9) and free.near_singular and not free.bounded
    np.testing.assert_allclose(free.u, [-0.1, -1e8])
    bound = np.array([0.5, 0.2])
    act = action(A, y, y_star, gain=1.0, bound=bound)
    assert act.bounded and np.max(np.abs(act.u) / bound) == pytest.approx(1.0)
    np.testing.assert_allclose(act.u / np.linalg.norm(act.u), free.u / np.linalg.norm(free.u))
    well = action(np.eye(2), y, y_star, gain=0.5, bound=bound)
    assert well.condition == 1.0 and not well.near_singular and not well.bounded
    np.testing.assert_array_equal(well.u, motor_action(np.eye(2), y, y_star, gain=0.5))
    assert NEAR_SINGULAR < 1e9
    with pytest.raises(ValueError, match="bound: expected numbers > 0"):
        action(A, y, y_star, gain=1.0, bound=[1.0, 0.0])


def test_the_servo_says_when_its_jacobian_is_near_singular():
    from sensorimotor.logic.servo import Servo
    from sensorimotor.messages import Features

    servo = Servo("planar", target=[0.0, 0.0], clock=lambda: 0.0, announced_only=False)
    names = servo.features
    servo.on_features(Features("tracker", 0.0, 1, names, np.array([10.0, 10.0]), np.ones(2), ""))
    servo.on_state([0.0, 0.0], [-1.0, -1.0], [1.0, 1.0])
    servo.on_jacobian(servo.features, servo.task, np.diag([100.0, 1e-6]))
    u, status = servo.action()
    report = servo.report()
    assert report["conditioning"]["near_singular"] and report["conditioning"]["bounded"]
    assert "near-singular (condition number 1e+08)" in report["reason"]
    assert np.max(np.abs(u)) == pytest.approx(2.0)  # the box's width, direction kept
    assert report["counts"]["near_singular"] == 1 and status == "converging"


def test_at_a_bound_the_law_is_solved_again_for_the_free_coordinates():
    """min ‖Â u + λ e‖ with u_j = 0 for the coordinate held at its bound: u_F = −λ Â_F⁺ e,
    which still solves the features exactly (two free coordinates for two features),
    where the clipped minimum-norm u would not."""
    from sensorimotor.control import action, action_in_box

    A = np.array([[2.0, 1.0, 0.2], [0.5, -0.4, 1.0]])
    e = np.array([0.4, -0.2])
    lo, hi = -np.ones(3), np.ones(3)
    full = action(A, e, np.zeros(2), gain=0.5).u
    assert full[0] < 0  # the minimum-norm law moves coordinate 0 down ...
    x = np.array([-1.0, 0.2, 0.0])  # ... and it stands at its lower bound
    act, held = action_in_box(A, e, np.zeros(2), 0.5, x, lo, hi)
    np.testing.assert_array_equal(held, [True, False, False])
    F = A[:, 1:]
    want = -0.5 * F.T @ np.linalg.solve(F @ F.T, e)
    np.testing.assert_allclose(act.u, [0.0, *want], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(A @ act.u, -0.5 * e, atol=1e-12)  # e' = (1 − λ) e exactly
    clipped = full * [0.0, 1.0, 1.0]  # what the interface's clip would have left:
    assert np.linalg.norm(A @ clipped + 0.5 * e) > 0.5 * np.linalg.norm(0.5 * e)  # far off
    # away from the bounds, or pushed inwards, nothing is held and the law is action()'s
    for inside in (np.zeros(3), np.array([1.0, 0.2, 0.0])):
        act, held = action_in_box(A, e, np.zeros(2), 0.5, inside, lo, hi)
        assert not held.any()
        np.testing.assert_array_equal(act.u, full)


def test_holding_coordinates_goes_on_until_none_is_pushed_and_stops_where_none_can_do():
    from sensorimotor.control import action, action_in_box

    # x0 held at its lower bound; the law on (x1, x2), square, then pushes x1 below its
    # own (the full law moved it inwards), and x2 alone is the normal equation
    A = np.array([[-1.2, -0.7, -0.1], [-0.9, -0.1, 0.1]])
    e, x, lo, hi = np.array([0.0, -0.5]), np.array([-1.0, -1.0, 0.0]), -np.ones(3), np.ones(3)
    assert action(A, e, np.zeros(2), 1.0).u[1] > 0
    act, held = action_in_box(A, e, np.zeros(2), 1.0, x, lo, hi)
    np.testing.assert_array_equal(held, [True, True, False])
    a = A[:, 2]
    np.testing.assert_allclose(act.u, [0.0, 0.0, -(a @ e) / (a @ a)])  # = 2.5
    act, held = action_in_box(A, e, np.zeros(2), 1.0, x, lo, hi, bound=[1.0, 1.0, 0.25])
    np.testing.assert_allclose(act.u, [0.0, 0.0, 0.25])
    assert act.bounded
    # the free coordinate has no effect on the feature: the law cannot do without the
    # held one, and the full action comes back (the interface clips it, as before)
    A = np.array([[1.0, 0.0]])
    x, lo, hi = np.array([1.0, 0.0]), -np.ones(2), np.ones(2)
    act, held = action_in_box(A, [-0.3], [0.0], 1.0, x, lo, hi)
    assert not held.any()
    np.testing.assert_allclose(act.u, action(A, [-0.3], [0.0], 1.0).u)
    # every coordinate pushed beyond: nothing is left to solve with
    act, held = action_in_box(np.eye(2), [-0.3, -0.3], [0.0, 0.0], 1.0, hi, lo, hi)
    np.testing.assert_allclose(act.u, [0.3, 0.3])


def test_the_servo_holds_a_pinned_coordinate_and_says_so():
    from sensorimotor.logic.servo import Servo
    from sensorimotor.messages import Features

    servo = Servo("planar", target=[0.0, 0.0], clock=lambda: 0.0, announced_only=False)
    y = np.array([8.0, -4.0])  # within the saturation (20 px × 1)
    servo.on_features(Features("tracker", 0.0, 1, servo.features, y, np.ones(2), ""))
    A = np.array([[10.0, 1.0], [2.0, 8.0]])
    servo.on_jacobian(servo.features, servo.task, A)
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    assert np.linalg.solve(A, -y)[0] < 0
    servo.on_state([-1.0, 0.0], lo, hi)  # x0 at its lower bound, the law pushes below
    u, status = servo.action()
    assert status == "converging"
    a, mu = A[:, 1], servo.damping  # (damped least squares on the free column)
    np.testing.assert_allclose(u, [0.0, -servo.gain * (a @ y) / (a @ a + mu * mu)], rtol=1e-12)
    report = servo.report()
    assert report["at_bounds"] == {servo.task[0]: "lower"}
    assert "held there" in report["reason"] and report["counts"]["held_at_bounds"] == 1
