"""The estimator's and controller's logic against known answers: a linear world y = A x,
sensors with their own rates and latencies, messages out of order, swaps, switches."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from sensorimotor import defaults
from sensorimotor.control import motor_action
from sensorimotor.logic.fusion import METHODS, Fusion
from sensorimotor.logic.servo import Servo
from sensorimotor.messages import Features, reply_payload
from sensorimotor.scenes import BeamScene
from sensorimotor.sensors import SensorSpec


def in_process(*args, **kw) -> Fusion:
    """A Fusion as the in-process loop builds one: with no bus there is no liveliness
    and no info, and a sensor that sends is a sensor (announced_only=False)."""
    return Fusion(*args, **{"announced_only": False, **kw})


#: A linear "beam": y = A x (m = 2, n = 4), of the size of the real one's Jacobian.
A_TRUE = np.array([[-250.0, 2.0, -10.0, 4.0], [5.0, 0.5, 2.0, -1.2]])


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def walk(steps: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0, 1, (steps, 4)) * [0.003, 0.003, 0.003, 0.01], axis=0)


def rel_error(A, T=A_TRUE) -> float:
    s = np.asarray(BeamScene.feature_set().scale)[:, None]
    return float(np.linalg.norm((A - T) / s) / np.linalg.norm(T / s))


def sample(sensor, seq, names, y, sigma, cal="c0"):
    return Features(sensor, seq * 0.05, seq, names, np.asarray(y), np.asarray(sigma), cal)


def test_asynchronous_sensors_are_paired_by_sim_time_not_arrival():
    """κ from a 20 Hz sensor with no latency and θ from a 10 Hz sensor 3 periods late,
    its messages arriving before the robot states they belong to: the Kalman method
    learns A from crude A0, because each sensor's motion is taken over its own interval."""
    X = walk(400)
    f = in_process("beam", "kalman", clock=Clock())
    late = []  # θ messages in flight: (arrival step, message)
    for k, x in enumerate(X):
        seq = k + 1
        y = A_TRUE @ x
        if k % 2 == 0:
            late.append((k + 3, sample("slow", seq, ["theta"], [y[1]], [0.0])))
        # the 20 Hz κ message arrives *before* its robot state
        f.on_features(sample("fast", seq, ["kappa"], [y[0]], [0.0]))
        f.on_state(seq * 0.05, seq, x)
        while late and late[0][0] <= k:
            f.on_features(late.pop(0)[1])
    assert rel_error(f.jacobian()) < 0.02
    rep = f.report()
    assert rep["sensors"]["fast"]["updates"] > 350 and rep["sensors"]["slow"]["updates"] > 150
    assert rep["owners"] == {"kappa": "fast", "theta": "slow"}
    json.dumps(rep)  # the state answer is plain data


def test_pairing_by_arrival_order_would_be_wrong():
    """The same late θ stream, paired with the latest robot state instead (what arrival
    order gives): the θ row comes out wrong.  This is what the fusion avoids."""
    X = walk(400)
    f = in_process("beam", "kalman", clock=Clock())
    for k, x in enumerate(X):
        seq = k + 1
        f.on_state(seq * 0.05, seq, x)
        if k % 2 == 0 and k >= 3:
            y_then = A_TRUE @ X[k - 3]  # measured 3 periods ago, labelled as now
            f.on_features(sample("slow", seq, ["theta"], [y_then[1]], [1e-3]))
        f.on_features(sample("fast", seq, ["kappa"], [(A_TRUE @ x)[0]], [1e-3]))
    assert np.linalg.norm(f.jacobian()[1] - A_TRUE[1]) > 0.3 * np.linalg.norm(A_TRUE[1])


def test_a_republished_state_is_not_a_restart_but_a_lower_seq_is():
    f = in_process("beam", "broyden", clock=Clock())
    seq = feed(f, "camera", walk(20), 1)
    f.on_state(0.0, seq - 1, np.zeros(4))  # lockstep re-publishes its last state
    assert not [e for e in f.events if e["event"] == "sim-restart"]
    f.on_state(0.0, 1, np.zeros(4))  # the sim restarted
    assert [e["event"] for e in f.events][-1] == "sim-restart"


def test_a_message_waits_for_its_state_and_expires():
    clock = Clock()
    f = in_process("beam", "broyden", pair_timeout=1.0, clock=clock)
    f.on_state(0.0, 1, np.zeros(4))
    assert f.on_features(sample("cam", 2, ["kappa", "theta"], [0, 0], [0.1, 0.1])) is None
    assert len(f.waiting) == 1
    out = f.on_state(0.05, 2, np.full(4, 1e-3))
    assert [o["status"] for o in out] == ["recorded"]
    f.on_features(sample("cam", 3, ["kappa", "theta"], [0, 0], [0.1, 0.1]))
    clock.now = 2.0
    f.retry()
    assert not f.waiting and f.sensors["cam"].counts["unpaired"] == 1


def test_a_sample_is_taken_only_within_the_window_of_the_newest_state():
    clock = Clock()
    f = in_process("beam", "broyden", seq_window=5, clock=clock)
    for k in range(1, 21):
        f.on_state(0.05 * k, k, np.full(4, 1e-3 * k))
    cam = f._track("cam")
    # ahead of any state the sim has published (10⁹ would be fresh forever): refused,
    # and it does not keep the sensor fresh
    for seq in (22, 10**9):
        assert f.on_features(sample("cam", seq, ["kappa", "theta"], [0, 0], [0.1, 0.1])) == {
            "sensor": "cam",
            "status": "ahead",
        }
    assert cam.last_wall is None and not f.waiting
    # older than the window: refused; at its edge, and one ahead (its state in flight): taken
    assert (
        f.on_features(sample("cam", 14, ["kappa", "theta"], [0, 0], [0.1, 0.1]))["status"] == "old"
    )
    assert f.on_features(sample("cam", 15, ["kappa", "theta"], [0, 0], [0.1, 0.1])) is not None
    assert f.on_features(sample("cam", 21, ["kappa", "theta"], [0, 0], [0.1, 0.1])) is None  # waits
    assert cam.counts["ahead"] == 2 and cam.counts["old"] == 1 and len(f.waiting) == 1


def test_announced_only_uses_a_sensor_once_it_is_alive_and_has_answered_its_info():
    f = Fusion("beam", "broyden", announced_only=True, clock=Clock())
    f.on_state(0.0, 1, np.zeros(4))
    msg = sample("camera", 1, ["kappa", "theta"], [0, 0], [0.1, 0.1])
    assert f.on_features(msg)["status"] == "unannounced"  # neither
    f.on_alive("camera", True)
    assert f.on_features(msg)["status"] == "unannounced"  # no info yet
    f.on_info("camera", {"kind": "camera", "features": ["kappa", "theta"]})
    assert f.on_features(msg)["status"] == "recorded"
    f.on_alive("camera", False)
    assert f.on_features(msg)["status"] == "unannounced"
    assert f.sensors["camera"].counts["unannounced"] == 3


def test_two_live_sources_of_one_feature_are_reported_and_only_the_owner_is_used():
    clock = Clock()
    f = in_process("beam", "broyden", clock=clock)
    for k in range(1, 4):
        f.on_state(0.05 * k, k, np.full(4, 1e-3 * k))
        f.on_features(sample("camera", k, ["kappa", "theta"], [0, 0], [0.1, 0.1]))
        out = f.on_features(sample("evil", k, ["kappa", "theta"], [5, 5], [0.1, 0.1]))
        assert out["status"] == "standby"
    assert f.report()["conflicts"] == {"kappa": ["camera", "evil"], "theta": ["camera", "evil"]}
    assert f.owner == ["camera", "camera"]
    clock.now = 10.0  # both stale: nothing is claimed twice any more
    assert f.conflicts() == {}


def feed(f, sensor, X, start, offset=0.0, cal="c0", A=A_TRUE):
    for k, x in enumerate(X):
        seq = start + k
        f.on_state(seq * 0.05, seq, x)
        f.on_features(sample(sensor, seq, ["kappa", "theta"], A @ x + offset, [0.01, 0.001], cal))
    return start + len(X)


@pytest.mark.parametrize("method", ["parametric", "distributed"])
def test_a_whole_vector_is_of_one_state_whatever_order_its_sensors_arrive_in(method):
    """κ and θ from two sensors measuring every state, θ's message for each state
    arriving after κ's for the next (over the bus, the camera's lagged the force's and
    the ultrasound's): every vector observed pairs both rows with the x they were
    measured at, exactly.  (Rows of the latest messages paired θ(k) with x(k+1).)
    Then sensors of different rates, that share no state: vectors still form."""
    f = in_process("beam", method, clock=Clock())
    seen = []
    observe = f.estimator.observe

    def spy(u, y, **kw):
        seen.append((np.array(y) * f.fscale, kw["x"]))
        return observe(u, y, **kw)

    f.estimator.observe = spy
    X = walk(60)
    late = None
    for k, x in enumerate(X):
        seq = k + 1
        f.on_state(seq * 0.05, seq, x)
        y = A_TRUE @ x
        f.on_features(sample("fast", seq, ["kappa"], [y[0]], [0.01]))
        if late is not None:
            f.on_features(late)
        late = sample("slow", seq, ["theta"], [y[1]], [0.001])
    assert len(seen) == len(X) - 1  # each state but the last (its θ still in flight)
    for y, x in seen:
        np.testing.assert_allclose(y, A_TRUE @ x, rtol=1e-9, atol=1e-12)
    # κ at odd states, θ at even ones: no state has both
    seen.clear()
    for k, x in enumerate(walk(20, seed=1) + X[-1]):
        seq = len(X) + 1 + k
        f.on_state(seq * 0.05, seq, x)
        y = A_TRUE @ x
        name, i = ("kappa", 0) if seq % 2 else ("theta", 1)
        f.on_features(sample("fast" if i == 0 else "slow", seq, [name], [y[i]], [0.01]))
    assert len(seen) >= 9


def test_a_new_sensor_takes_over_when_the_owner_goes_and_is_not_differenced_with_it():
    clock = Clock()
    f = in_process("beam", "kalman", clock=clock)
    X = walk(300)
    seq = feed(f, "camera", X[:150], 1)
    before = f.sensors["camera"].counts["updates"]
    f.on_alive("camera", False)
    # The tracker reads with an offset of its own (another pipeline): never differenced
    # with the camera's last reading, so no spurious jump is learned.
    seq = feed(f, "tracker", X[150:], seq, offset=np.array([0.5, 0.05]))
    ev = [e for e in f.events if e["event"] == "takeover"]
    assert len(ev) == 1 and ev[0]["sensor"] == "tracker" and ev[0]["inflated"]
    assert f.sensors["tracker"].counts["recorded"] == 1
    assert f.sensors["camera"].counts["updates"] == before
    assert rel_error(f.jacobian()) < 0.05
    assert f.report()["owners"] == {"kappa": "tracker", "theta": "tracker"}


def test_a_second_live_sensor_with_the_same_features_stands_by_until_the_owner_is_stale():
    clock = Clock()
    f = in_process("beam", "broyden", stale_after=1.0, clock=clock)
    f.on_state(0.0, 1, np.zeros(4))
    f.on_features(sample("camera", 1, ["kappa", "theta"], [0, 0], [0.1, 0.1]))
    assert (
        f.on_features(sample("tracker", 1, ["kappa", "theta"], [0, 0], [0.1, 0.1]))["status"]
        == "standby"
    )
    clock.now = 1.5  # the camera fell silent
    f.on_state(0.05, 2, np.full(4, 1e-2))
    assert (
        f.on_features(sample("tracker", 2, ["kappa", "theta"], [1, 1], [0.1, 0.1]))["status"]
        == "recorded"
    )


def test_an_announced_recalibration_inflates_and_relearns():
    f = in_process("beam", "kalman", clock=Clock())
    X = walk(400)
    seq = feed(f, "camera", X[:200], 1)
    P = f.estimator.covariance_summary()[0]["trace"]
    A_moved = A_TRUE * [[1.5], [0.5]]  # what the moved camera sees
    feed(f, "camera", X[200:201], seq, cal="c1", A=A_moved)
    ev = [e for e in f.events if e["event"] == "recalibrated"]
    assert ev and ev[0]["inflated"] and f.inflations >= 1
    assert f.estimator.covariance_summary()[0]["trace"] > 10 * P
    feed(f, "camera", X[201:], seq + 1, cal="c1", A=A_moved)
    assert rel_error(f.jacobian(), A_moved) < 0.05


@pytest.mark.parametrize("method", ["broyden", "gradient", "distributed", "combined", "parametric"])
def test_switching_method_hands_over_the_jacobian(method):
    f = in_process("beam", "kalman", clock=Clock())
    X = walk(200)
    seq = feed(f, "camera", X, 1)
    A = f.jacobian()
    f.switch(method)
    np.testing.assert_allclose(f.jacobian(), A, rtol=1e-9, atol=1e-9)
    feed(f, "camera", walk(100, seed=1) + X[-1], seq)
    assert f.method == method and rel_error(f.jacobian()) < 0.25


def test_bad_methods_and_parameters_are_named():
    f = in_process("beam", "broyden")
    with pytest.raises(ValueError, match="method"):
        f.switch("newton")
    with pytest.raises(ValueError, match="gian"):
        f.switch("broyden", {"gian": 0.3})
    assert f.method == "broyden"
    with pytest.raises(ValueError, match="x"):
        f.on_state(0.0, 1, [0.0, np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="A0"):
        in_process("beam", A0=np.zeros((3, 3)))


def test_snapshot_round_trip_carries_on():
    f = in_process("beam", "kalman", clock=Clock())
    feed(f, "camera", walk(200), 1)
    snap = f.snapshot()
    g = in_process("beam", "broyden", clock=Clock())
    g.restore(msgpack_round_trip(snap))
    np.testing.assert_array_equal(g.jacobian(), f.jacobian())
    assert g.method == "kalman" and g.updates == f.updates
    with pytest.raises(ValueError, match="snapshot"):
        in_process("ultrasound").restore(snap)


def msgpack_round_trip(d):
    import msgpack

    return msgpack.unpackb(reply_payload(d, None), raw=False)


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


NAMES, TASK = ["kappa", "theta"], ["px", "py", "pz", "pitch"]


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


def test_a_reset_starts_from_the_a0_it_is_given_and_says_which():
    f = in_process("beam", "broyden")
    out = f.reset("zeros")
    assert out["A0"] == [[0.0] * 4] * 2
    np.testing.assert_array_equal(f.jacobian(), np.zeros((2, 4)))
    A = np.arange(8.0).reshape(2, 4)
    np.testing.assert_array_equal(f.reset(A.tolist())["A0"], A)
    np.testing.assert_array_equal(f.reset()["A0"], A)  # the last A0 is kept
    for bad in ("ones", [[1.0, 2.0]], [[np.nan] * 4] * 2):
        with pytest.raises(ValueError, match="A0: expected"):
            f.reset(bad)
    np.testing.assert_array_equal(f.jacobian(), A)  # a refused reset changes nothing


@pytest.mark.parametrize("method", list(METHODS))
def test_every_fusion_path_that_forgets_works_for_every_method(method):
    """A takeover, an announced recalibration, a sim restart and a snapshot restore each
    forget rows' last samples; none may fail, for any method (Distributed's forgetting
    factor once shadowed forget(rows), and every one of these paths raised)."""
    from sensorimotor.logic.loop import Loop

    with Loop("beam", ["tracker"], method=method) as loop:
        loop.run(15)
        c = loop.scene.backbone().mean(axis=0)
        loop.sensor("tracker").relocate({"rotate": [0.0, 0.0, 0.2], "about": c.tolist()})
        loop.run(10)
        loop.swap("tracker", "tracker", SensorSpec(id="tracker2", seed=7))
        loop.run(10)
        f = loop.fusion
        events = [e["event"] for e in f.events]
        assert "recalibrated" in events and "takeover" in events
        f.on_state(0.0, 1, loop.scene.x_target.copy())  # seq went back: a sim restart
        assert f.events[-1]["event"] == "sim-restart"
        snap = f.snapshot()
        again = in_process("beam", method)
        again.restore(snap)
        np.testing.assert_allclose(again.jacobian(), f.jacobian())
        assert np.isfinite(loop.fusion.jacobian()).all() and loop.errors[-1] is not None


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


def test_the_excitation_record_tells_a_coordinate_never_moved_alone():
    """s_j = 1/(E⁻¹)_jj: motions along x₀ alone excite x₀ only; motions of x₁ and x₂ in
    lockstep excite neither of them apart (their separate effects are unknown)."""
    from sensorimotor.estimation import Broyden

    est = Broyden(2, 3)
    est.observe(np.zeros(3), np.zeros(2))
    for k in range(4):
        est.observe([0.1, 0.0, 0.0], [0.1 * (k + 1), 0.0])
    s = est.excitation()
    assert s[0] == pytest.approx(4 * 0.01) and s[1] < 1e-12 and s[2] < 1e-12
    for _ in range(4):
        est.observe([0.0, 0.2, 0.2], [0.4, 0.3])
    s = est.excitation()
    assert s[0] == pytest.approx(4 * 0.01) and s[1] < 1e-9 and s[2] < 1e-9
    est.observe([0.0, 0.2, -0.2], [0.4, 0.3])  # now apart: both known
    s = est.excitation()
    assert s[1] > 0.01 and s[2] > 0.01
    est.reset()
    np.testing.assert_array_equal(est.excitation(), np.zeros(3))


def test_from_a_given_a0_its_zero_columns_are_unknown_until_excited():
    f = in_process("beam", "kalman")
    assert f.A0_source == "scene" and f.unknown_columns() == []  # the scene's zeros: known
    out = f.reset("zeros")
    assert out["A0_source"] == "given" and f.unknown_columns() == ["px", "py", "pz", "pitch"]
    lo, hi = (np.asarray(b) for b in f.scene.priors.box)
    x = (lo + hi) / 2
    f.on_state(0.0, 1, x)
    sigma = np.full(2, 0.01)
    f.on_features(Features("cam", 0.0, 1, ["kappa", "theta"], np.array([-4.0, -0.2]), sigma, ""))
    x = x + np.array([0.02 * (hi[0] - lo[0]), 0.0, 0.0, 0.0])  # one probe along px
    f.on_state(0.05, 2, x)
    f.on_features(Features("cam", 0.05, 2, ["kappa", "theta"], np.array([-4.5, -0.2]), sigma, ""))
    assert f.unknown_columns() == ["py", "pz", "pitch"]
    assert f.report()["unknown_columns"] == ["py", "pz", "pitch"]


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


def test_placing_the_units_puts_them_on_the_poses_visited_and_fits_each_region():
    """A map with two regions, y = A₁x left of 0 and A₂x right of it: an exploration
    probing around x = −2 and x = +2 places a 2-unit lattice there, and each unit holds
    its region's Jacobian (σ given small, so that neither blends the other's samples)."""
    from sensorimotor.estimation import Distributed

    A1, A2 = np.array([[1.0, 2.0]]), np.array([[-3.0, 0.5]])

    def y_of(x):
        return (A1 if x[0] < 0 else A2) @ x

    d = Distributed([[0.0, 0.0]], 1, sigma=0.1, A0=[[0.0, 0.0]], ridge=1e-9)
    with pytest.raises(ValueError, match="explore: no exploration under way"):
        d.place()
    d.begin_exploration()
    with pytest.raises(ValueError, match="explore: the exploration kept no sample"):
        d.place()
    rng = np.random.default_rng(0)
    mids = {-2.0: [], 2.0: []}
    for centre in mids:
        x = np.array([centre, 0.0])
        d.forget()
        d.observe(np.zeros(2), y_of(x), x=x)
        for _ in range(20):
            u = 0.05 * rng.standard_normal(2)
            x = x + u
            d.observe(u, y_of(x), x=x)
            mids[centre].append(x - 0.5 * u)
    assert d.exploring == 40
    out = d.place(shape=2)
    assert out["units"] == 2 and out["samples"] == 40 and d.exploring is None
    C = d.centres[np.argsort(d.centres[:, 0])]
    # each unit at the mean of the poses it won (Kohonen ending as k-means)
    np.testing.assert_allclose(C, [np.mean(mids[-2.0], 0), np.mean(mids[2.0], 0)], atol=0.02)
    np.testing.assert_allclose(d.jacobian_at([-2.0, 0.0]), A1, atol=1e-6)
    np.testing.assert_allclose(d.jacobian_at([2.0, 0.0]), A2, atol=1e-6)
    # a snapshot keeps the placed units
    again = Distributed.from_state(d.state())
    np.testing.assert_array_equal(again.centres, d.centres)
    np.testing.assert_array_equal(again.units, d.units)


def test_the_estimator_explores_only_with_units_to_place():
    f = in_process("beam", "kalman")
    with pytest.raises(ValueError, match="op: explore places units; kalman has none"):
        f.explore("start")
    f = in_process("beam", "distributed")
    with pytest.raises(ValueError, match='action: expected "start" or "finish"'):
        f.explore("begin")
    assert f.explore("start") == {"ok": True, "op": "explore", "action": "start"}
    assert f.report()["exploring"] == 0


def test_a_switch_hands_over_what_was_learned_and_a_bad_snapshot_changes_nothing():
    f = in_process("beam", "broyden", A0="zeros")
    lo, hi = (np.asarray(b) for b in f.scene.priors.box)
    x = (lo + hi) / 2
    sigma = np.full(2, 0.01)
    f.on_state(0.0, 1, x)
    f.on_features(Features("cam", 0.0, 1, ["kappa", "theta"], np.array([-4.0, -0.2]), sigma, ""))
    x = x + np.array([0.02 * (hi[0] - lo[0]), 0.0, 0.0, 0.0])
    f.on_state(0.05, 2, x)
    f.on_features(Features("cam", 0.05, 2, ["kappa", "theta"], np.array([-4.5, -0.2]), sigma, ""))
    assert f.unknown_columns() == ["py", "pz", "pitch"]
    f.switch("kalman")  # a fresh estimator, with no excitation record, from the learned Â
    assert f.unknown_columns() == ["py", "pz", "pitch"]  # px stays known
    before = f.jacobian().copy()
    snap = f.snapshot()
    snap["calibrations"] = ["not", "a", "map"]
    with pytest.raises(ValueError, match="snapshot.calibrations: expected a map"):
        f.restore(snap)
    assert f.method == "kalman"
    np.testing.assert_array_equal(f.jacobian(), before)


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
