"""The controller's logic (sensorimotor.logic.servo) against known answers: the law on
a linear world y = A x, its holds and statuses, freshness, provenance, recovery, the
bounds, exploration and tours, as the servo puts its parts together.  (Each part on its
own: test_servo_features, _convergence, _explore, _bounds, _tour.)"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from sensorimotor import defaults
from sensorimotor.control import motor_action
from sensorimotor.logic.servo import Servo
from sensorimotor.messages import Features
from tests.unit.test_fusion import A_TRUE, Clock

NAMES, TASK = ["kappa", "theta"], ["px", "py", "pz", "pitch"]


# ----------------------------------------------------------------- the servo
def reading(sensor, t, state_seq, names, y, reason=None):
    """A features record as the servo takes it (σ and calibration do not matter to it)."""
    y = None if y is None else np.asarray(y, dtype=float)
    return Features(sensor, t, state_seq, list(names), y, np.zeros(len(names)), "", reason)


#: The controller's probe of an unknown column, a fraction of its box width.
EF = defaults.CONTROLLER["explore_fraction"]


def servo(**kw):
    clock = Clock()
    return Servo("beam", clock=clock, **{"announced_only": False, **kw}), clock


def test_the_action_is_the_motor_law_on_the_scaled_saturated_error():
    s, _ = servo(target=[-6.0, -0.3], gain=0.4, limit=None, damping=0.0)
    s.on_features(reading("cam", 0.0, 1, ["kappa", "theta"], np.array([-4.0, -0.2])))
    s.on_jacobian(["kappa", "theta"], ["px", "py", "pz", "pitch"], A_TRUE)
    u, status = s.action()
    np.testing.assert_allclose(u, motor_action(A_TRUE, [-4.0, -0.2], [-6.0, -0.3], 0.4))
    np.testing.assert_allclose(A_TRUE @ u, -0.4 * np.array([2.0, 0.1]))
    assert status == "converging"
    # Saturated: the scaled error (2/1, 0.1/0.1) = (2, 1) is halved to peak 1; direction kept
    s.set_gains(limit=1.0)
    u2, _ = s.action()
    np.testing.assert_allclose(A_TRUE @ u2, -0.4 * np.array([1.0, 0.05]))


def test_holds_on_loss_staleness_and_missing_jacobian():
    s, clock = servo()
    assert s.action()[1] == "holding"  # nothing yet
    s.on_features(reading("cam", 0.0, 1, ["kappa", "theta"], np.array([-4.0, -0.2])))
    assert s.action() == (pytest.approx(np.zeros(4)), "holding") and "Jacobian" in s.reason
    s.on_jacobian(["kappa", "theta"], ["px", "py", "pz", "pitch"], A_TRUE)
    assert s.action()[1] == "converging"
    s.on_features(reading("cam", 0.05, 2, ["kappa", "theta"], None, reason="point cloud: 3 points"))
    u, st = s.action()
    assert st == "holding" and not u.any() and "point cloud" in s.reason
    s.on_features(reading("cam", 0.1, 3, ["kappa", "theta"], np.array([-4.0, -0.2])))
    clock.now = 5.0
    u, st = s.action()
    assert st == "stale" and not u.any()
    s.on_jacobian(["kappa", "theta"], ["px", "py", "pz", "pitch"], A_TRUE)
    s.on_features(reading("cam", 0.15, 4, ["kappa", "theta"], np.array([-4.0, -0.2])))
    assert s.action()[1] == "converging"
    s.on_sensor_gone("cam")
    assert s.action()[1] == "holding" and "gone" in s.reason


def _period(s, k, sensor="cam", jacobian=True):
    """Robot state k (sim time 0.05 k), its features from ``sensor``, and a Jacobian of
    that state from the estimator."""
    s.on_state(np.zeros(4), seq=k, t=0.05 * k)
    if sensor:
        s.on_features(reading(sensor, 0.05 * k, k, NAMES, np.array([-4.0, -0.2])))
    if jacobian:
        s.on_jacobian(NAMES, TASK, A_TRUE, t=0.05 * k)


def test_a_sensor_is_stale_after_its_own_periods_and_declared_latency():
    """A 10 Hz sensor at a 20 Hz control rate (its own period is 2 states), 0.1 s late:
    stale 3 × 2 + 2 = 8 states after the state it measured, not 3 (between two samples
    it lags up to 1 + 2 states: the fixed three flapped it)."""
    s, _ = servo(stale_periods=3)
    for k in range(1, 4):
        s.on_state(np.zeros(4), seq=k, t=0.05 * k)
    s.on_jacobian(NAMES, TASK, A_TRUE, t=0.15)
    slow = reading("slow", 0.05, 1, NAMES, np.array([-4.0, -0.2]))
    s.on_features(dataclasses.replace(slow, rate=10.0, latency=0.1))
    for k in range(4, 9):  # states 4..8: lag 3..7, fresh by its own clock
        s.on_state(np.zeros(4), seq=k, t=0.05 * k)
        s.on_jacobian(NAMES, TASK, A_TRUE, t=0.05 * k)
        assert s.action()[1] == "converging", k
    s.on_state(np.zeros(4), seq=9, t=0.45)
    s.on_jacobian(NAMES, TASK, A_TRUE, t=0.45)
    assert s.action()[1] == "stale" and "features stale" in s.reason
    # a sensor that measures every state and declares no latency: 3 states, as before
    assert s.stale_bound(dataclasses.replace(s.latest["kappa"], rate=0.0, latency=0.0)) == 3


def test_inputs_go_stale_after_stale_periods_robot_states_whatever_the_wall_clock():
    s, _ = servo(stale_periods=3)  # (the wall clock never moves here)
    for k in range(1, 5):
        _period(s, k)
    assert s.action()[1] == "converging"
    # The sensor freezes after state 4: states 5 and 6 still act, state 7 holds, so the
    # robot's last motion is the command of state 6, applied by state 7: 3 periods on.
    for k in range(5, 7):
        _period(s, k, sensor=None)
        assert s.action()[1] == "converging", k
    _period(s, 7, sensor=None)
    assert s.action()[1] == "stale" and "features stale" in s.reason
    assert s.report()["inputs"]["kappa"]["periods"] == 3
    # The estimator freezes instead: its Jacobian, dated by sim time, goes stale alike.
    s, _ = servo(stale_periods=3)
    for k in range(1, 5):
        _period(s, k)
    for k in range(5, 7):
        _period(s, k, jacobian=False)
        assert s.action()[1] == "converging", k
    _period(s, 7, jacobian=False)
    assert s.action()[1] == "stale" and "Jacobian" in s.reason


def test_the_estimator_gone_holds_at_once_and_its_next_jacobian_resumes():
    s, _ = servo()
    for k in range(1, 3):
        _period(s, k)
    assert s.action()[1] == "converging"
    s.on_estimator_gone()
    assert s.action()[1] == "stale" and s.report()["jacobian_age"] is None
    _period(s, 3)
    assert s.action()[1] == "converging"


def test_a_sample_ahead_of_the_newest_state_is_refused():
    s, _ = servo()
    _period(s, 5)
    with pytest.raises(ValueError, match="state_seq: 1000000000 is ahead"):
        s.on_features(reading("cam", 0.0, 10**9, NAMES, np.array([9.0, 9.0])))
    s.on_features(reading("cam", 0.3, 6, NAMES, np.array([-4.0, -0.2])))  # one ahead: in flight
    assert s.counts["ahead"] == 1 and s.latest["kappa"].state_seq == 6


def test_one_source_per_feature_others_are_reported_not_mixed():
    s, _ = servo()
    _period(s, 1)
    s.on_features(reading("evil", 0.05, 1, NAMES, np.array([9.0, 9.0])))
    assert s.y().tolist() == [-4.0, -0.2]
    assert s.report()["conflicts"] == {"kappa": ["cam", "evil"], "theta": ["cam", "evil"]}
    s.on_sensor_gone("cam")  # the source goes: the other takes over, no longer a conflict
    s.on_features(reading("evil", 0.05, 1, NAMES, np.array([9.0, 9.0])))
    assert s.y().tolist() == [9.0, 9.0] and s.conflicts() == {}


def test_announced_only_takes_features_from_sensors_holding_a_token():
    s, _ = servo(announced_only=True)
    _period(s, 1)
    assert "kappa" not in s.latest and s.counts["unannounced"] == 1
    s.on_sensor_alive("cam")
    _period(s, 2)
    assert s.latest["kappa"].sensor == "cam"
    s.on_sensor_gone("cam")
    _period(s, 3)
    assert s.latest["kappa"].value is None and s.counts["unannounced"] == 2


def _sigma_reading(k, y, sigma):
    return Features("cam", 0.05 * k, k, NAMES, np.asarray(y, float), np.asarray(sigma), "")


def test_converged_absolutely_within_the_tolerance_per_feature_and_relatively():
    s, _ = servo(target=[-6.0, -0.3], gain=0.1)
    s.on_jacobian(NAMES, TASK, A_TRUE)
    s.on_features(_sigma_reading(1, [-4.0, -0.2], [0.05, 0.005]))
    s.action()  # e₀ = ‖(2, 0.1)‖
    # 3σ = (0.15, 0.015): κ inside, θ outside: neither test passes
    s.on_features(_sigma_reading(2, [-5.9, -0.28], [0.05, 0.005]))
    assert s.action()[1] == "converging" and s.within_tolerance is False
    assert s.report()["tolerance"] == pytest.approx([0.15, 0.015])
    s.on_features(_sigma_reading(3, [-5.9, -0.29], [0.05, 0.005]))
    assert s.action()[1] == "converged"
    # by the absolute test alone: ‖e‖ = 0.1005 > 0.05 ‖e₀‖ = 0.1001
    assert s.within_tolerance is True and s.converged_relative is False
    # an explicit tolerance, in the features' units
    s2, _ = servo(target=[-6.0, -0.3], tolerance=[0.5, 0.05])
    s2.on_jacobian(NAMES, TASK, A_TRUE)
    s2.on_features(_sigma_reading(1, [-5.6, -0.27], [0.0, 0.0]))
    assert s2.action()[1] == "converged" and s2.converged_relative is False
    with pytest.raises(ValueError, match="tolerance"):
        servo(tolerance=[0.5, -1.0])


def test_a_target_re_sent_unchanged_changes_nothing():
    s, _ = servo(target=[-6.0, -0.3])
    s.on_jacobian(NAMES, TASK, A_TRUE)
    s.on_features(_sigma_reading(1, [-4.0, -0.2], [0.0, 0.0]))
    s.action()
    e0 = s.e0_norm
    s.on_features(_sigma_reading(2, [-5.95, -0.299], [0.0, 0.0]))
    assert s.action()[1] == "converged"
    s.set_target([-6.0, -0.3])
    assert s.e0_norm == e0 and s.action()[1] == "converged"
    s.set_target([-5.0, -0.3])  # a new one: measured afresh
    assert s.e0_norm is None


def test_an_unreachable_target_says_no_progress():
    s, _ = servo(target=[-60.0, -3.0], stall_after=5, limit=None)
    s.on_jacobian(NAMES, TASK, A_TRUE)
    for k in range(1, 5):
        s.on_features(_sigma_reading(k, [-4.0, -0.2], [0.0, 0.0]))
        s.action()
        assert s.reason is None or "no progress" not in s.reason
    s.on_features(_sigma_reading(5, [-4.0, -0.2], [0.0, 0.0]))
    s.action()
    s.on_features(_sigma_reading(6, [-4.0, -0.2], [0.0, 0.0]))
    _, st = s.action()
    assert st == "converging" and "no progress for 5 actions" in s.reason
    s.on_features(_sigma_reading(7, [-10.0, -0.5], [0.0, 0.0]))  # it moves: progress
    s.action()
    assert s.reason is None or "no progress" not in s.reason


def test_a_feature_lost_for_long_takes_the_robot_back_to_where_all_were_seen():
    s, _ = servo(recover_after=3, limit=None)
    names, task = ["kappa", "theta"], ["px", "py", "pz", "pitch"]
    s.on_jacobian(names, task, A_TRUE)
    good = np.array([0.1, 0.0, 0.2, 0.3])
    s.on_state(good)
    s.on_features(reading("cam", 0.0, 1, names, np.array([-4.0, -0.2])))
    u, st = s.action()
    assert st == "converging"
    # The command (or a push) took the beam out of view: the camera measures nothing.
    s.on_state(good + np.array([0.01, -0.02, 0.0, 0.04]))
    s.on_features(reading("cam", 0.05, 2, names, None, reason="beam out of view"))
    assert [s.action()[1] for _ in range(2)] == ["holding", "holding"]
    u, st = s.action()  # the third state with theta lost
    assert st == "recovering" and "going back" in s.reason
    np.testing.assert_allclose(u, [-0.01, 0.02, 0.0, -0.04])
    # Partway back (the position interface bounds the step): the rest of the way.
    s.on_state(good + np.array([0.005, -0.01, 0.0, 0.02]))
    np.testing.assert_allclose(s.action()[0], [-0.005, 0.01, 0.0, -0.02])
    # Back there and still lost: hold (nothing else to try), and say so.
    s.on_state(good)
    u, st = s.action()
    assert st == "holding" and not u.any() and "at the last pose" in s.reason
    # Seen again: the law acts, and the count starts over.
    s.on_features(reading("cam", 0.1, 3, names, np.array([-4.0, -0.2])))
    assert s.action()[1] == "converging"
    s.on_features(reading("cam", 0.15, 4, names, None, reason="dropout"))
    assert s.action()[1] == "holding"
    assert s.counts["recovering"] == 2
    assert s.report()["last_good_pose"] == good.tolist()
    assert s.report()["pose"] == good.tolist()  # (where it stands now: back there)


def test_a_sensor_that_went_is_waited_for_not_recovered_from():
    s, _ = servo(recover_after=1)
    names = ["kappa", "theta"]
    s.on_jacobian(names, ["px", "py", "pz", "pitch"], A_TRUE)
    s.on_state(np.zeros(4))
    s.on_features(reading("cam", 0.0, 1, names, np.array([-4.0, -0.2])))
    s.action()
    s.on_state(np.full(4, 0.01))
    s.on_sensor_gone("cam")  # swapped out: its replacement is coming
    assert [s.action()[1] for _ in range(5)] == ["holding"] * 5
    with pytest.raises(ValueError, match="recover_after: expected an integer >= 0"):
        servo(recover_after=-1)
    with pytest.raises(ValueError, match="x: contains NaN or Inf"):
        s.on_state([0.0, np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"x: expected shape \(4,\)"):
        s.on_state([0.0, 0.0])


def test_converged_with_hysteresis():
    s, _ = servo(target=[-6.0, -0.3], converged_fraction=0.05)
    s.on_jacobian(["kappa", "theta"], ["px", "py", "pz", "pitch"], A_TRUE)
    for y, want in (
        ([-4.0, -0.3], "converging"),
        ([-5.96, -0.3], "converged"),
        ([-5.93, -0.3], "converged"),
        ([-5.7, -0.3], "converging"),
    ):
        s.on_features(reading("cam", 0.0, 1, ["kappa", "theta"], np.array(y)))
        assert s.action()[1] == want, y


def test_bad_targets_and_gains_are_named_and_counted():
    s, _ = servo()
    for bad in ([1.0], [1.0, float("nan")], "x", [[1.0, 2.0]]):
        with pytest.raises(ValueError, match="target"):
            s.set_target(bad)
    assert s.counts["rejected_targets"] == 4
    with pytest.raises(ValueError, match="gain"):
        s.set_gains(gain=-1)
    with pytest.raises(ValueError, match="jacobian"):
        s.on_jacobian(["mu", "phi"], ["px"], np.zeros((2, 1)))
    json.dumps(s.report())


def held_law(A, y, y_star, gain, held):
    """u = −λ Â_F⁺ e on the free columns F, 0 on the ``held`` ones (control.action_in_box)."""
    free = np.setdiff1d(np.arange(A.shape[1]), held)
    u = np.zeros(A.shape[1])
    u[free] = motor_action(A[:, free], y, y_star, gain)
    return u


def test_a_coordinate_at_a_workspace_bound_that_u_pushes_beyond_is_named():
    # the exact law (damping 0) is what the assertions below compare with
    s, _ = servo(target=[-6.0, -0.3], gain=0.4, limit=None, damping=0.0)
    names, task = ["kappa", "theta"], ["px", "py", "pz", "pitch"]
    s.on_jacobian(names, task, A_TRUE)
    s.on_features(reading("cam", 0.0, 1, names, np.array([-4.0, -0.2])))
    lo, hi = np.full(4, -1.0), np.full(4, 1.0)
    law = motor_action(A_TRUE, [-4.0, -0.2], [-6.0, -0.3], 0.4)
    s.on_state(np.zeros(4), lo, hi)  # inside
    u, st = s.action()
    assert st == "converging" and s.reason is None and s.report()["at_bounds"] == {}
    # pz at the bound u points to, pitch at the other one: only pz is named
    x = np.zeros(4)
    x[2] = hi[2] if law[2] > 0 else lo[2]
    x[3] = lo[3] if law[3] > 0 else hi[3]
    s.on_state(x, lo, hi)
    u, st = s.action()
    # pz held, and the law solved again without it: exact for the three others
    np.testing.assert_allclose(u, held_law(A_TRUE, [-4.0, -0.2], [-6.0, -0.3], 0.4, [2]))
    np.testing.assert_allclose(A_TRUE @ u, -0.4 * np.array([2.0, 0.1]), atol=1e-12)
    side = "upper" if law[2] > 0 else "lower"
    assert st == "converging" and s.report()["at_bounds"] == {"pz": side}
    assert s.reason == (
        "at a workspace bound that the law would push beyond (held there, the others "
        f"solved without it): pz ({side})"
    )
    s.on_state(x)  # a robot that states no box: nothing to name
    s.action()
    assert s.report()["at_bounds"] == {} and s.reason is None
    with pytest.raises(ValueError, match="x_min, x_max: expected x_min <= x_max"):
        s.on_state(x, hi, lo)
    with pytest.raises(ValueError, match="x_min, x_max: expected both or neither"):
        s.on_state(x, lo)


def test_pinned_at_a_bound_without_progress_it_probes_inwards_once():
    # the exact law (damping 0) is what the last assertion compares with
    s, _ = servo(
        target=[-6.0, -0.3], gain=0.4, limit=None, probe_after=3, probe_fraction=0.1, damping=0.0
    )
    names, task = ["kappa", "theta"], ["px", "py", "pz", "pitch"]
    s.on_jacobian(names, task, A_TRUE)
    law = motor_action(A_TRUE, [-4.0, -0.2], [-6.0, -0.3], 0.4)
    lo, hi = np.array([-1.0, -1.0, -0.5, -2.0]), np.array([1.0, 1.0, 0.5, 2.0])
    x = np.zeros(4)
    x[2] = hi[2] if law[2] > 0 else lo[2]  # pz pinned where the law pushes
    side = 1.0 if law[2] > 0 else -1.0

    def act(y, seq):
        s.on_state(x, lo, hi)
        s.on_features(reading("cam", 0.05 * seq, seq, names, np.array(y)))
        return s.action()

    # the error falls by more than 1% a step: progress, no probe
    for k, y in enumerate(
        [[-4.0, -0.2], [-4.2, -0.21], [-4.4, -0.22], [-4.6, -0.23], [-4.8, -0.24]]
    ):
        u, st = act(y, k)
        assert st == "converging" and "probing" not in (s.reason or "")
    assert s.counts["probes"] == 0
    # no progress: the 3rd action without the error falling 1% below its best probes
    us = [act([-4.8, -0.24], 10 + k)[0] for k in range(3)]
    want = np.zeros(4)
    want[2] = -side * 0.1 * (hi[2] - lo[2])  # inwards, a tenth of the box, nothing else
    np.testing.assert_allclose(us[-1], want)
    where = f"pz ({'upper' if side > 0 else 'lower'})"
    assert s.counts["probes"] == 1
    assert s.reason == f"pinned at a workspace bound: probing inwards on {where}"
    # and the count starts again: the next action is the law (pz held)
    u, _ = act([-4.8, -0.24], 20)
    np.testing.assert_allclose(u, held_law(A_TRUE, [-4.8, -0.24], [-6.0, -0.3], 0.4, [2]))


def test_pinned_by_a_bound_the_box_does_not_state_it_probes_against_the_push():
    """The beam's reach sphere clips inside the box: x stays put under the law's u, and
    no coordinate is at the box.  The no-progress count then probes the coordinates the
    interface did not move, against u, in turn; where the interface moves x by u, no
    probe, however little the error falls."""
    names, task = ["kappa", "theta"], ["px", "py", "pz", "pitch"]
    lo, hi = np.array([-1.0, -1.0, -0.5, -2.0]), np.array([1.0, 1.0, 0.5, 2.0])
    y = np.array([-4.0, -0.2])
    for moves in (False, True):
        s, _ = servo(target=[-6.0, -0.3], gain=0.4, limit=None, probe_after=3, probe_fraction=0.1)
        s.on_jacobian(names, task, A_TRUE)
        x, probes = np.zeros(4), []
        law = motor_action(A_TRUE, y, [-6.0, -0.3], 0.4, damping=s.damping)
        for k in range(10):
            s.on_state(x, lo, hi)
            s.on_features(reading("cam", 0.05 * k, k, names, y))  # no progress, ever
            u, _ = s.action()
            if "probing" in (s.reason or ""):
                probes.append((k, u))
            elif moves:
                x = x + u  # the interface did as asked
        assert s.report()["at_bounds"] == {}
        if moves:
            assert probes == [] and s.counts["probes"] == 0
            continue
        # the 5th and 10th actions: after each probe, one law action to see x not move,
        # one to set the best error, then probe_after = 3 without progress
        assert [k for k, _ in probes] == [4, 9]
        for (_, probe), j in zip(probes, (0, 1), strict=True):
            want = np.zeros(4)
            want[j] = -np.sign(law[j]) * 0.1 * (hi[j] - lo[j])  # against the push, alone
            np.testing.assert_allclose(probe, want)
        assert s.reason.startswith("pinned at a workspace bound: probing inwards on py")
        assert "a bound it does not state" in s.reason


def test_pinned_in_two_coordinates_the_probes_take_them_in_turn():
    # Stepping both at once would teach Â only along their sum (servo module notes).
    s, _ = servo(target=[-6.0, -0.3], gain=0.4, limit=None, probe_after=2, probe_fraction=0.1)
    names, task = ["kappa", "theta"], ["px", "py", "pz", "pitch"]
    s.on_jacobian(names, task, A_TRUE)
    y = [-4.0, -0.2]
    law = motor_action(A_TRUE, y, [-6.0, -0.3], 0.4, damping=s.damping)
    lo, hi = np.array([-1.0, -1.0, -0.5, -2.0]), np.array([1.0, 1.0, 0.5, 2.0])
    x = np.zeros(4)
    for j in (0, 2):  # px and pz pinned where the law pushes; py and pitch free
        x[j] = hi[j] if law[j] > 0 else lo[j]
    probes = []
    for k in range(9):
        s.on_state(x, lo, hi)
        s.on_features(reading("cam", 0.05 * k, k, names, np.array(y)))
        u, _ = s.action()
        if "probing" in (s.reason or ""):
            probes.append(u)
    assert s.counts["probes"] == len(probes) == 3  # the 3rd, 6th and 9th actions
    for probe, j in zip(probes, (0, 2, 0), strict=True):
        want = np.zeros(4)
        want[j] = -np.sign(law[j]) * 0.1 * (hi[j] - lo[j])  # inwards, that one alone
        np.testing.assert_allclose(probe, want)
    assert s.reason.endswith(f"probing inwards on px ({'upper' if law[0] > 0 else 'lower'})")


def test_no_probe_when_converged_or_disabled():
    # disabled, pinned far from the target; enabled, pinned but within 5% of ‖e0‖ = 2
    for kw, y in (({"probe_after": 0}, [-4.0, -0.2]), ({"probe_after": 2}, [-5.95, -0.298])):
        s, _ = servo(target=[-6.0, -0.3], limit=None, **kw)
        names, task = ["kappa", "theta"], ["px", "py", "pz", "pitch"]
        s.on_jacobian(names, task, A_TRUE)
        s.on_features(reading("cam", 0.0, 0, names, np.array([-4.0, -0.2])))  # e0
        s.action()
        u = motor_action(A_TRUE, y, [-6.0, -0.3], 0.3)
        x = np.where(u > 0, 1.0, -1.0)  # every coordinate pinned where the law pushes
        for k in range(6):
            s.on_state(x, -np.ones(4), np.ones(4))
            s.on_features(reading("cam", 0.05 * k, k + 1, names, np.array(y)))
            s.action()
            assert len(s.at_bounds) == 4  # pinned in every coordinate, all along
        assert s.counts["probes"] == 0
    with pytest.raises(ValueError, match="probe_fraction: expected a number > 0"):
        servo(probe_fraction=0)


def test_from_a_zero_jacobian_the_servo_probes_each_column_inwards_once():
    s, clock = servo(target=[-6.0, -0.3], limit=None)
    names, task = ["kappa", "theta"], ["px", "py", "pz", "pitch"]
    lo, hi = np.array([-1.0, -1.0, -0.5, -2.0]), np.array([1.0, 1.0, 0.5, 2.0])
    x = np.array([0.2, -0.3, 0.0, 0.0])  # nearer the upper bound in px, the lower in py
    A = np.zeros((2, 4))
    s.on_jacobian(names, task, A)
    probes = []
    for seq in range(1, 12):
        clock.now += 0.05
        s.on_state(x, lo, hi)
        s.on_features(reading("cam", 0.05 * seq, seq, names, np.array([-4.0, -0.2])))
        u, st = s.action()
        if st != "exploring":
            break  # every column known: the law
        if not np.any(u):
            assert "waiting" in s.reason
            s.on_jacobian(names, task, A)  # an estimate that has seen the probe
            continue
        assert st == "exploring" and np.count_nonzero(u) == 1  # one coordinate alone
        j = int(np.flatnonzero(u)[0])
        if s.reason == "back from the probe":
            assert (j, -u[j]) == probes[-1]  # straight back
            continue
        probes.append((j, u[j]))
        assert lo[j] <= x[j] + u[j] <= hi[j]
        A[:, j] = [1.0, 0.5]  # learned
    assert [j for j, _ in probes] == [0, 1, 2, 3]
    widths = hi - lo
    np.testing.assert_allclose(
        [v for _, v in probes], [-EF * w if j == 0 else EF * w for j, w in enumerate(widths)]
    )
    assert s.counts["explorations"] == 8  # 4 probes, and back from each
    assert st == "converging"


def test_a_full_rank_estimate_is_not_explored_and_a_dead_column_gives_up():
    names, task = ["kappa", "theta"], ["px", "py", "pz", "pitch"]
    s, clock = servo(target=[-6.0, -0.3], limit=None, explore_tries=2)
    s.on_jacobian(names, task, [[-100.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, -0.5]])  # crude A0
    s.on_features(reading("cam", 0.0, 1, names, np.array([-4.0, -0.2])))
    assert s.action()[1] == "converging"  # rank 2 = min(m, n): no exploration
    # From A0 = 0 with px a dead column (it never learns): probed twice, doubling (no
    # bounds known: in task units), then it counts as zero and the law takes over.
    s, clock = servo(target=[-6.0, -0.3], limit=None, explore_tries=2)
    s.on_features(reading("cam", 0.0, 1, names, np.array([-4.0, -0.2])))
    A = np.zeros((2, 4))
    px = []
    for k in range(60):  # 4 probes and returns, a wait, the doubled one, the wait again
        clock.now += 0.05
        s.on_features(reading("cam", 0.05 * k, k + 2, names, np.array([-4.0, -0.2])))
        s.on_jacobian(names, task, A)
        u, st = s.action()
        if st != "exploring":
            break
        j = int(np.flatnonzero(u)[0]) if np.any(u) else None
        if s.reason == "back from the probe":
            continue
        if j == 0:
            px.append(u[0])
        elif j is not None:
            A[:, j] = [1.0 + j, 3.0 - j]
    assert px == [EF, 2 * EF] and s.report()["explored"]["px"] == 2
    assert st == "converging"


def test_a_full_rank_estimate_with_columns_the_estimator_calls_unknown_is_explored():
    """Persistent excitation: Â is full rank, but the estimator says pz was never
    excited (zero in the A0 it was given): the servo probes pz alone, inwards, then acts."""
    names, task = ["kappa", "theta"], ["px", "py", "pz", "pitch"]
    s, _ = servo(target=[-6.0, -0.3], limit=None)
    lo, hi = np.array([-1.0, -1.0, -0.5, -2.0]), np.array([1.0, 1.0, 0.5, 2.0])
    A = [[-100.0, 5.0, 0.0, 10.0], [1.0, 0.0, 0.0, -0.5]]
    s.on_state(np.array([0.0, 0.0, 0.3, 0.0]), lo, hi)
    s.on_features(reading("cam", 0.0, 1, names, np.array([-4.0, -0.2])))
    s.on_jacobian(names, task, A, unknown=["pz"])
    u, st = s.action()
    assert st == "exploring" and "probing pz" in s.reason
    np.testing.assert_allclose(u, [0.0, 0.0, -EF * 1.0, 0.0])  # inwards from the upper
    assert s.report()["unknown_columns"] == ["pz"]
    u, st = s.action()
    assert st == "exploring" and s.reason == "back from the probe"
    np.testing.assert_allclose(u, [0.0, 0.0, EF, 0.0])
    A[0][2], A[1][2] = -10.0, 2.0
    s.on_jacobian(names, task, A, unknown=[])  # the estimator has seen it, and learned
    assert s.action()[1] == "converging"
    with pytest.raises(ValueError, match=r"unknown: \['wrist'\] are not task coordinates"):
        s.on_jacobian(names, task, A, unknown=["wrist"])


def test_a_tour_visits_its_key_poses_and_probes_each_axis_within_the_box():
    """An ideal position interface (x ← x + u): the tour goes to each key pose, makes
    n orthogonal probes of amplitude × width there (out and back), never steps more than
    step × width or leaves the box, stands still ``settle`` actions at each waypoint, and
    ends where it began."""
    names = ["kappa", "theta"]
    s, clock = servo(target=[-6.0, -0.3], limit=None)
    lo, hi = np.array([-1.0, -1.0, -0.5, -2.0]), np.array([1.0, 1.0, 0.5, 2.0])
    w = hi - lo
    x = np.array([0.9, 0.0, 0.0, 0.0])
    key = np.array([-0.5, 0.5, 0.2, 1.0])
    s.on_state(x, lo, hi)
    with pytest.raises(ValueError, match=r"poses: expected an integer in \[1, 100\]"):
        s.start_tour(poses=0)
    with pytest.raises(ValueError, match="amplitude: expected a number in"):
        s.start_tour(amplitude=1.0)
    with pytest.raises(ValueError, match="key_poses: expected poses inside the workspace box"):
        s.start_tour(poses=2, key_poses=[[5.0, 0.0, 0.0, 0.0]])
    out = s.start_tour(poses=2, amplitude=0.1, step=0.05, key_poses=[key], settle=2)
    assert out["waypoints"] == 2 * (1 + 2 * 4) + 1
    path, statuses = [x.copy()], []
    for seq in range(1, 2000):
        clock.now += 0.05
        s.on_state(x, lo, hi)
        s.on_features(reading("cam", 0.05 * seq, seq, names, np.array([-4.0, -0.2])))
        u, st = s.action()
        statuses.append(st)
        if s.tour() is None:
            break
        assert np.all(np.abs(u) <= 0.05 * w + 1e-12)
        x = x + u
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        path.append(x.copy())
    assert set(statuses[:-1]) == {"exploring"} and s.counts["tours"] == 1
    np.testing.assert_allclose(path[-1], path[0], atol=1e-12)  # back where it began
    P = np.array(path)
    assert np.min(np.abs(P - key).max(axis=1)) < 1e-12  # the key pose visited
    for p in (path[0], key):  # at each: every axis probed by ±0.1 w alone
        for j in range(4):
            probe = p.copy()
            probe[j] = p[j] + (0.1 * w[j] if hi[j] - p[j] >= p[j] - lo[j] else -0.1 * w[j])
            assert np.min(np.abs(P - probe).max(axis=1)) < 1e-12
    # standing still at each of the 19 waypoints (settle = 2: two zero actions each)
    steps = np.diff(P, axis=0)
    assert np.sum(~np.any(steps != 0, axis=1)) == 2 * 19


def test_the_targets_round_trip_and_a_bad_one_changes_nothing():
    s, _ = servo()
    s.set_target([-5.0, -0.2])
    kept = s.targets()
    assert kept == {"kappa,theta": [-5.0, -0.2]}
    t, _ = servo()
    t.restore_targets(kept)
    assert t.target.tolist() == [-5.0, -0.2]
    for bad in ({"kappa,theta": [1.0]}, {"nope": [1.0, 2.0]}, {"kappa,theta": ["x", 1]}, []):
        u, _ = servo()
        before = u.target.copy()
        with pytest.raises(ValueError):
            u.restore_targets(bad)
        assert u.target.tolist() == before.tolist()
