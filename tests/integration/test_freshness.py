"""Freshness and provenance on the running stack (planar scene, realtime): impersonated
sensors are not used, a sample stamped ahead of the sim is refused, two sources of one
feature are flagged, and the robot stops within 3 control periods of losing a sensor or
the estimator.

The plain-TCP stack, where any client may publish: the checks here are the services'
own (the secure profile's ACL, tests/integration/test_secure.py, keeps such clients off
the keys altogether).
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import threading
import time

import msgpack
import numpy as np
import pytest

from sensorimotor.messages import decode
from tests.harness import LocalStack, features, wait_for
from tests.integration.conftest import converged

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SERVICES = ("sim", "tracker", "estimator", "controller")
PERIOD = 0.05  # the sim's default control period
#: The robot must stop within this many control periods of losing an input.
STOP_PERIODS = 3


@pytest.fixture(scope="module")
def stack():
    s = LocalStack("fresh")
    s.start("router")
    s.start("sim", "--scene", "planar")
    for name in SERVICES[1:]:
        s.start(name, "--scene", "planar")
    try:
        s.connect()
        s.wait_alive(*SERVICES, timeout=40)
        converged(s, timeout=60)
        yield s
    finally:
        s.close()


class Tape:
    """Every robot state, tracker features and Jacobian, as they arrive."""

    def __init__(self, stack):
        self.states: list[tuple[int, float, list[float]]] = []
        self.features: list[int] = []
        self.jacobians: list[float] = []
        self.lock = threading.Lock()
        c = stack.client
        self.subs = [
            c.declare_subscriber(stack.key("robot/state"), self._state),
            c.declare_subscriber(stack.key("sensors/tracker/features"), self._features),
            c.declare_subscriber(stack.key("estimator/jacobian"), self._jacobian),
        ]

    def _state(self, sample):
        m = decode("robot_state", sample.payload.to_bytes())
        with self.lock:
            self.states.append((m.seq, m.t, m["x_target"].tolist()))

    def _features(self, sample):
        with self.lock:
            self.features.append(msgpack.unpackb(bytes(sample.payload))["state_seq"])

    def _jacobian(self, sample):
        with self.lock:
            self.jacobians.append(msgpack.unpackb(bytes(sample.payload))["t"])

    def close(self):
        for s in self.subs:
            s.undeclare()

    def last_motion(self) -> tuple[int, float]:
        """(seq, t) of the last robot state whose x_target differs from the one before."""
        with self.lock:
            states = sorted(self.states)
        moved = [
            (s1, t1)
            for (_, _, x0), (s1, t1, x1) in itertools.pairwise(states)
            if np.max(np.abs(np.subtract(x1, x0))) > 1e-12
        ]
        return moved[-1]


def _moving(stack):
    """Keep the robot moving for seconds: a slow gain towards a target far off."""
    ok, st = stack.query("controller/state?format=json")
    assert ok, st
    ok, out = stack.query("controller/control?format=json", json.dumps({"gain": 0.03}), timeout=5.0)
    assert ok, out
    far = (np.asarray(st["target"]) + np.array([-60.0, 40.0])).tolist()
    stack.client.put(stack.key("controller/target"), json.dumps({"target": far}))
    time.sleep(1.0)
    return st["target"]


def _back(stack, home):
    ok, out = stack.query("controller/control?format=json", json.dumps({"gain": 0.3}))
    assert ok, out
    stack.client.put(stack.key("controller/target"), json.dumps({"target": home}))


def _controller(stack) -> dict:
    ok, st = stack.query("controller/state?format=json")
    assert ok, st
    return st


def _estimator(stack) -> dict:
    ok, st = stack.query("estimator/state?format=json")
    assert ok, st
    return st


def _newest_seq(stack) -> int:
    ok, st = stack.query("sim/control?format=json", json.dumps({"op": "status"}))
    assert ok, st
    return int(st["seq"])


def _features(sensor: str, state_seq: int, y) -> bytes:
    return features(sensor, state_seq, ["u1", "v1"], y)


def test_an_unannounced_sensor_and_a_sample_ahead_of_the_sim_are_not_used(stack):
    c, e0 = _controller(stack), _estimator(stack)
    c0, c0_roster = c["counts"], c["roster"]["strangers"]
    ahead0 = e0["sensors"]["tracker"]["ahead"]
    for _ in range(20):
        seq = _newest_seq(stack)
        stack.client.put(stack.key("sensors/evil/features"), _features("evil", seq, [9e3, 9e3]))
        stack.client.put(
            stack.key("sensors/tracker/features"), _features("tracker", 10**9, [9e3, 9e3])
        )
        time.sleep(0.05)
    time.sleep(0.3)
    c1, e1 = _controller(stack), _estimator(stack)
    # "evil" is not part of the stack (it is not among its sensors): counted, not used
    strangers0 = c0_roster.get("evil", 0)
    assert c1["roster"]["strangers"]["evil"] >= strangers0 + 20
    assert c1["counts"]["ahead"] >= c0["ahead"] + 20
    assert {v["sensor"] for v in c1["inputs"].values()} == {"tracker"}
    assert max(abs(v) for v in c1["features"]) < 1e3  # never the fakes' 9000 px
    assert e1["roster"]["strangers"]["evil"] >= 20 and "evil" not in e1["sensors"]
    assert e1["sensors"]["tracker"]["ahead"] >= ahead0 + 20
    assert e1["owners"] == {"u1": "tracker", "v1": "tracker"}


def test_a_second_announced_source_of_a_feature_is_flagged_never_mixed(stack):
    """A client that announces itself as a sensor (a token, an info reply), adopted as
    part of the stack (a stranger's features are not even looked at), and sends the
    tracker's features: both the estimator and the controller report the conflict, and
    keep using the tracker."""
    c = stack.client
    for key in ("estimator/control?format=json", "controller/control?format=json"):
        ok, out = stack.query(key, json.dumps({"op": "adopt", "sensor": "rival"}))
        assert ok, out
    info = {"id": "rival", "kind": "tracker", "features": ["u1", "v1"], "calibration": "c0"}
    queryable = c.declare_queryable(
        stack.key("sensors/rival/info"),
        lambda q: q.reply(stack.key("sensors/rival/info"), msgpack.packb(info)),
    )
    token = c.liveliness().declare_token(stack.key("alive/rival"))
    try:
        deadline = time.monotonic() + 10.0
        conflicts = ({}, {})
        while time.monotonic() < deadline:
            seq = _newest_seq(stack)
            c.put(stack.key("sensors/rival/features"), _features("rival", seq, [1.0, 1.0]))
            time.sleep(0.05)
            conflicts = (_controller(stack)["conflicts"], _estimator(stack)["conflicts"])
            if all(conflicts):
                break
        assert conflicts[0] == {"u1": ["tracker", "rival"], "v1": ["tracker", "rival"]}
        assert conflicts[1] == {"u1": ["tracker", "rival"], "v1": ["tracker", "rival"]}
        st = _controller(stack)
        assert {v["sensor"] for v in st["inputs"].values()} == {"tracker"}
        assert _estimator(stack)["owners"] == {"u1": "tracker", "v1": "tracker"}
    finally:
        token.undeclare()
        queryable.undeclare()


def _stop_after(stack, name: str, sig: int) -> tuple[Tape, float]:
    """Keep the robot moving, send ``sig`` to service ``name``; the tape over 1.5 s."""
    home = _moving(stack)
    tape = Tape(stack)
    time.sleep(0.5)
    os.kill(stack.procs[name].pid, sig)
    time.sleep(1.5)
    tape.close()
    if sig == signal.SIGSTOP:
        os.kill(stack.procs[name].pid, signal.SIGCONT)
    _back(stack, home)
    return tape


def test_the_robot_stops_within_3_periods_of_a_frozen_sensor(stack):
    tape = _stop_after(stack, "tracker", signal.SIGSTOP)
    last_features = max(tape.features)
    seq, _ = tape.last_motion()
    assert seq - last_features <= STOP_PERIODS, (seq, last_features)
    assert len([s for s in tape.states if s[0] <= last_features]) > 5  # it was moving before
    print(f"frozen tracker: last motion {seq - last_features} periods after its last features")
    converged(stack, timeout=60)


def test_the_robot_stops_within_3_periods_of_a_frozen_estimator(stack):
    tape = _stop_after(stack, "estimator", signal.SIGSTOP)
    _, t = tape.last_motion()
    periods = (t - max(tape.jacobians)) / PERIOD
    assert periods <= STOP_PERIODS + 1e-6, periods
    print(f"frozen estimator: last motion {periods:.1f} periods after its last Jacobian")
    converged(stack, timeout=60)


def test_the_robot_stops_within_3_periods_of_losing_the_estimator(stack):
    """SIGKILL: its liveliness token goes with its connection, and the controller holds
    at once (not after stale_after)."""
    tape = _stop_after(stack, "estimator", signal.SIGKILL)
    _, t = tape.last_motion()
    periods = (t - max(tape.jacobians)) / PERIOD
    assert periods <= STOP_PERIODS + 1e-6, periods
    print(f"killed estimator: last motion {periods:.1f} periods after its last Jacobian")
    wait_for(lambda: _controller(stack)["status"] == "stale", 5.0, "the controller to hold")


def _restart_controller(s, args, before=lambda: None) -> None:
    """SIGKILL the controller, wait until its token is gone (a query in between would
    find the old one's token and no queryable), then start it again and wait until it
    answers."""
    s.procs["controller"].kill()
    s.procs["controller"].wait()

    def gone():
        replies = s.client.liveliness().get(s.key("alive/controller"), timeout=1.0)
        return not [r for r in replies if r.ok is not None]

    wait_for(gone, 10.0, "the killed controller's token to go")
    before()
    s.start("controller", *args)
    s.wait_alive("controller", timeout=40)

    def answers():
        try:
            return s.query("controller/state?format=json", timeout=2.0)[0]
        except LookupError:
            return False

    wait_for(answers, 20.0, "the controller answering")


def test_a_restarted_controller_keeps_its_target(tmp_path):
    """The controller keeps the targets it was given in its state file: killed and
    started again, it servoes to the one set, not to the scene's default; a state file
    it cannot read is moved aside and the default applies."""
    state = tmp_path / "controller.state"
    s = LocalStack("keep", quiet=True)
    args = ("--scene", "planar", "--state-file", str(state))
    try:
        s.start("router")
        s.start("sim", "--scene", "planar", "--mode", "lockstep")
        s.start("tracker", "--scene", "planar")
        s.start("controller", *args)
        s.connect()
        s.wait_alive("sim", "tracker", "controller", timeout=40)
        default = _controller(s)["target"]
        wanted = [default[0] - 20.0, default[1] + 10.0]
        ok, out = s.query("controller/target?format=json", json.dumps({"target": wanted}))
        assert ok, out
        _restart_controller(s, args)
        assert _controller(s)["target"] == pytest.approx(wanted)
        # An unreadable file: aside, and the default again.
        _restart_controller(s, args, before=lambda: state.write_bytes(b"\x93garbage"))
        assert _controller(s)["target"] == pytest.approx(default)
        assert [p.name for p in tmp_path.glob("controller.state.bad-*")]
    finally:
        s.close()
