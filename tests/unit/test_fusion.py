"""The estimator's logic (sensorimotor.logic.fusion) against known answers: a linear
world y = A x, sensors with their own rates and latencies, messages out of order, swaps,
switches.  (The controller's: test_servo.)"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from sensorimotor.logic.fusion import METHODS, Fusion, Pairing
from sensorimotor.messages import Features, reply_payload
from sensorimotor.scenes import BeamScene
from sensorimotor.sensors import SensorSpec


def in_process(*args, **kw) -> Fusion:
    """A Fusion as the in-process loop builds one: with no bus there is no liveliness
    and no info, and a sensor that sends is a sensor (announced_only=False)."""
    pairing = {k: kw.pop(k) for k in list(kw) if k in Pairing.__dataclass_fields__}
    return Fusion(*args, pairing=Pairing(**{"announced_only": False, **pairing}), **kw)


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
    f = Fusion("beam", "broyden", clock=Clock())  # (announced_only: the default)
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


def test_the_pairing_is_one_frozen_section_rebuilt_from_a_recordings_settings():
    """Its defaults and checks live in Pairing alone; a recording's settings reply (with
    the method's own fields beside) rebuilds it, the defaults filling what an older one
    lacks, and a hostile value is refused by name."""
    recorded = {"method": "kalman", "params": {}, "stale_after": 0.5, "history": 64}
    p = Pairing.of(recorded)
    assert (p.stale_after, p.history) == (0.5, 64)
    assert (p.pair_timeout, p.seq_window, p.announced_only) == (2.0, 10, True)
    assert Fusion("planar", "kalman", pairing=p).history == 64
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.history = 1  # type: ignore[misc]
    for bad, error in (
        ({"history": 0}, "history: expected 16 to 1e"),
        ({"history": "4096"}, "history: expected an integer >= 0, got '4096'"),
        ({"seq_window": -1}, "seq_window: expected an integer >= 0"),
        ({"pair_timeout": 0.0}, "pair_timeout: expected a number > 0"),
        ({"announced_only": "yes"}, "announced_only: expected true or false"),
    ):
        with pytest.raises(ValueError, match=error):
            Pairing.of({**recorded, **bad})
