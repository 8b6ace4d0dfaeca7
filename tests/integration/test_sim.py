"""The sim service over real Zenoh on loopback: commands, state, ground truth, control."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest

from sensorimotor.messages import SCHEMA_VERSION, decode, encode
from sensorimotor.scenes import BeamScene
from tests.integration.conftest import ROOT, sim_status, wait_for

pytestmark = pytest.mark.integration


class StateLog:
    def __init__(self, procs):
        self.states = []
        self.sub = procs.client.declare_subscriber(
            procs.key("robot/state"),
            lambda s: self.states.append(decode("robot_state", s.payload.to_bytes())),
        )

    def next_after(self, seq, timeout=10.0):
        return wait_for(
            lambda: next((s for s in self.states if s.seq > seq), None),
            timeout,
            f"a state after seq {seq}",
        )

    @property
    def last(self):
        return self.states[-1]


@pytest.fixture
def beam(procs):
    procs.start("sim", "--scene", "beam", "--mode", "lockstep")
    procs.connect()
    procs.wait_alive("router", "sim")
    log = StateLog(procs)
    wait_for(lambda: log.states, what="the first state")
    yield procs, log
    log.sub.undeclare()


def command(procs, u, seq=0):
    procs.client.put(
        procs.key("robot/command"),
        encode("command", t=0.0, seq=seq, source="test", u=np.asarray(u, float)),
    )


def test_lockstep_command_advances_one_period_and_moves_x(beam):
    procs, log = beam
    s0 = log.last
    u = np.array([0.004, 0.0, -0.002, 0.02])
    command(procs, u)
    s1 = log.next_after(s0.seq)
    assert s1.t == pytest.approx(s0.t + 0.05)
    np.testing.assert_allclose(s1["x_target"] - s0["x_target"], u, atol=1e-12)
    np.testing.assert_allclose(s1["x"], s1["x_target"], atol=1e-3)
    assert s1["commands"] == s0["commands"] + 1 and s1["names"] == ["px", "py", "pz", "pitch"]
    # the workspace box, stated: BeamScene.workspace about the home pose
    lo, hi = BeamScene.workspace
    np.testing.assert_allclose(s1["x_max"] - s1["x_min"], np.subtract(hi, lo), atol=1e-12)
    assert np.all(s1["x_min"] <= s1["x_target"]) and np.all(s1["x_target"] <= s1["x_max"])


@pytest.mark.parametrize(
    "payload",
    [
        b"not msgpack at all",
        msgpack.packb(
            {
                "v": SCHEMA_VERSION + 1,
                "kind": "command",
                "t": 0,
                "seq": 0,
                "source": "x",
                "u": {"shape": [4], "data": [0.0] * 4},
            }
        ),
        msgpack.packb(
            {
                "v": SCHEMA_VERSION,
                "kind": "command",
                "t": 0,
                "seq": 0,
                "source": "x",
                "u": {"shape": [3], "data": [0.0] * 3},
            }
        ),
        msgpack.packb(
            {
                "v": SCHEMA_VERSION,
                "kind": "command",
                "t": 0,
                "seq": 0,
                "source": "x",
                "u": {"shape": [4], "data": [0.0, float("nan"), 0, 0]},
            }
        ),
        msgpack.packb({"v": SCHEMA_VERSION, "kind": "command", "t": 0, "seq": 0, "source": "x"}),
        encode("command", t=0.0, seq=0, source="x", u=np.array([1e307, 0.0, 0.0, 0.0])),
        encode("command", t=0.0, seq=0, source="x", u=np.array([0.0, 0.0, 50.0, 0.0])),
    ],
    ids=["garbage", "schema-version", "wrong-size", "nan", "missing-u", "1e307", "absurd"],
)
def test_bad_commands_are_rejected_counted_and_the_robot_holds(beam, payload):
    """Rejected, counted, no motion and, in lockstep, no state published for it (a flood
    of them was a flood of states); the next good command steps as ever."""
    procs, log = beam
    s0 = log.last
    procs.client.put(procs.key("robot/command"), payload)
    wait_for(lambda: sim_status(procs)["rejected"] == 1, what="the rejection counted")
    assert all(s.seq == s0.seq for s in log.states if s.seq >= s0.seq)  # no new state
    np.testing.assert_array_equal(log.last["x_target"], s0["x_target"])
    command(procs, [0.001, 0, 0, 0])  # and the service still works
    s1 = log.next_after(s0.seq)
    assert s1["rejected"] == 1 and s1.t == pytest.approx(s0.t + 0.05)
    assert s1["commands"] == s0["commands"] + 1


def test_refused_commands_never_silence_the_lockstep_heartbeat(beam):
    """An idle lockstep sim re-publishes its last state every ``republish`` s (0.5), even
    while commands it refuses keep coming: the heartbeat waited for a quiet 10 ms, and
    another stack's controller at 250 Hz (two bridged stacks of one robot id) kept one
    sim silent for 20 s, its own controller and estimator, which had missed its first
    state, holding for want of one."""
    procs, log = beam
    s0 = log.last
    n0 = len(log.states)
    end = time.monotonic() + 1.6
    while time.monotonic() < end:
        procs.client.put(procs.key("robot/command"), b"garbage")
        time.sleep(0.004)
    copies = [s for s in log.states[n0:] if s.seq == s0.seq]
    assert all(s.seq == s0.seq for s in log.states[n0:])  # (the refused moved nothing)
    assert len(copies) >= 2, f"{len(copies)} re-publications in 1.6 s of refused commands"
    assert sim_status(procs)["rejected"] > 100


def test_world_state_carries_what_sensors_need(beam):
    procs, _log = beam
    got = []
    sub = procs.client.declare_subscriber(
        procs.key("world/state"), lambda s: got.append(decode("world_state", s.payload.to_bytes()))
    )
    try:
        command(procs, [0.001, 0, 0, 0])
        w = wait_for(lambda: got and got[-1], what="a world state")
        assert w["scene"] == "beam" and len(w["model"]) == 16
        assert w["qpos"].shape == (28,) and w["params"]["stiffness"] == 2.0
    finally:
        sub.undeclare()


def test_ground_truth_jacobian_in_json_agrees_with_published_features(beam):
    procs, log = beam
    ok, truth = procs.query("sim/jacobian?format=json")
    assert ok and truth["features"] == ["kappa", "theta"] and truth["names"][0] == "px"
    J = np.array(truth["jacobian"])
    assert J.shape == (2, 4) and np.abs(J).max() > 1.0
    # Finite differences through the interface: +h, then back, on the dominant axis.
    j = int(np.argmax(np.abs(J).max(axis=0)))
    h = 0.002 if j < 3 else 0.008
    u = np.zeros(4)
    u[j] = h
    command(procs, u)
    log.next_after(log.last.seq)
    ok, plus = procs.query("sim/jacobian?format=json")
    fd = (np.array(plus["y"]) - np.array(truth["y"])) / h
    np.testing.assert_allclose(fd, J[:, j], rtol=0.25, atol=0.05 * np.abs(J[:, j]).max())
    ok, packed = procs.query("sim/jacobian")  # msgpack by default
    assert ok and len(packed["jacobian"]) == 2


def test_control_reset_set_and_errors(beam):
    procs, log = beam
    command(procs, [0.005, 0, 0, 0])
    log.next_after(log.last.seq)
    ok, body = procs.query("sim/control", json.dumps({"op": "set", "params": {"stiffness": 4.0}}))
    assert ok and body["params"]["stiffness"] == 4.0
    ok, body = procs.query("sim/control?format=json", msgpack.packb({"op": "reset"}))
    assert ok and body["t"] == 0.0
    assert wait_for(lambda: log.last.t == 0.0, what="a state at t = 0")
    for req, match in [
        ({"op": "teleport"}, "op: expected reset, set, perturb or status"),
        ({"op": "set", "params": {"stifness": 1}}, "params.stifness: unknown"),
        ({"op": "perturb", "body": "nope"}, "body: no body named 'nope'"),
    ]:
        ok, body = procs.query("sim/control?format=json", json.dumps(req))
        assert not ok and match in body["error"]
    ok, body = procs.query("sim/control?format=json", b"{not json")
    assert not ok and "payload: expected a JSON object or a msgpack map" in body["error"]
    ok, status = procs.query("sim/control?format=json", json.dumps({"op": "status"}))
    assert ok and status["rejected"] == 0 and status["params"]["stiffness"] == 4.0


def test_a_bad_perturbation_is_refused_and_the_sim_carries_on(beam):
    procs, log = beam
    for req, match in (
        ({"op": "perturb", "body": -1}, "body: expected a body's name, got int"),
        ({"op": "perturb", "body": "seg6", "force": [0, 0, 1e12]}, "force: 1e+12 beyond"),
        ({"op": "perturb", "body": "seg6", "duration": 1e9}, "duration: 1e+09 beyond"),
    ):
        ok, body = procs.query("sim/control?format=json", json.dumps(req))
        assert not ok and match in body["error"]
    s0 = log.last
    command(procs, [0.001, 0, 0, 0])
    assert log.next_after(s0.seq)["commands"] == s0["commands"] + 1
    assert sim_status(procs)["instabilities"] == 0


def test_in_realtime_a_burst_of_commands_moves_the_robot_one_step_per_period(procs):
    """100 commands of a full step each, in one burst: the sim applies the latest in
    each period (the others dropped, counted in ``superseded``), so x_target never moves
    by more than max_step per period.  (It applied each in turn: 32 × max_step.)"""
    from sensorimotor.scenes import UltrasoundScene

    procs.start("sim", "--scene", "ultrasound", "--mode", "realtime", "--command-timeout", "5")
    procs.connect()
    procs.wait_alive("sim")
    log = StateLog(procs)
    try:
        wait_for(lambda: len(log.states) > 3, what="states")
        step = np.asarray(UltrasoundScene.max_step)
        start = len(log.states)
        for k in range(100):
            command(procs, step * np.array([1, 0, -1, 0, 0, 0]) * (1 if k % 2 else 0.5), seq=k)
        wait_for(lambda: sim_status(procs)["commands"] >= 1, what="commands applied")
        wait_for(lambda: len(log.states) > start + 20, what="20 more periods")
        X = np.array([s["x_target"] for s in log.states[start - 1 :]])
        worst = np.max(np.abs(np.diff(X, axis=0)) / step)
        st = sim_status(procs)
        assert worst <= 1.0 + 1e-9, worst
        assert st["commands"] + st["superseded"] == 100 and st["superseded"] > 0
        print(f"burst: largest x_target change per period {worst:.4f} x max_step; {st}")
    finally:
        log.sub.undeclare()


def test_realtime_watchdog_holds_the_robot_and_commands_resume(procs):
    procs.start("sim", "--scene", "ultrasound", "--mode", "realtime", "--command-timeout", "0.3")
    procs.connect()
    procs.wait_alive("sim")
    log = StateLog(procs)
    try:
        held = wait_for(lambda: next((s for s in log.states if s["holding"]), None), 5.0, "holding")
        assert held["mode"] == "realtime" and held["scene"] == "ultrasound"
        x0 = held["x_target"]
        wait_for(lambda: log.last.t > held.t + 0.5, what="time passing")
        np.testing.assert_allclose(log.last["x"], x0, atol=1e-3)  # it holds still
        # States come at the control rate, in sim time.
        ts = np.array([s.t for s in log.states[-10:]])
        np.testing.assert_allclose(np.diff(ts), 0.05, atol=1e-9)
        command(procs, [0.002, 0, 0, 0, 0, 0])
        moving = wait_for(
            lambda: next((s for s in log.states[-3:] if not s["holding"]), None),
            5.0,
            "commands resumed",
        )
        assert moving["commands"] == 1
    finally:
        log.sub.undeclare()


def test_unknown_scene_parameter_fails_at_start_up_naming_it():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.sim.main",
            "--param",
            "stifness=3",
            "--connect",
            "tcp/127.0.0.1:1",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode != 0
    assert "params.stifness: unknown parameter of scene 'beam'" in out.stderr


def test_without_a_router_the_sim_gives_up_with_a_clear_error():
    out = subprocess.run(
        [sys.executable, "-m", "services.sim.main", "--connect", "tcp/127.0.0.1:1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env={**__import__("os").environ, "SENSORIMOTOR_BUS_CONNECT_TIMEOUT": "1"},
    )
    assert out.returncode != 0
    assert "no Zenoh router answered" in out.stderr
