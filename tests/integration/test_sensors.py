"""Sensor services over real Zenoh on loopback: features from the sim's world state,
info and control queryables, liveliness, relocation, camera ↔ tracker swap."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sensorimotor.messages import decode, encode
from tests.integration.conftest import wait_for

pytestmark = pytest.mark.integration


class FeatureLog:
    def __init__(self, procs, sensor="*"):
        self.msgs = []
        self.sub = procs.client.declare_subscriber(
            procs.key(f"sensors/{sensor}/features"),
            lambda s: self.msgs.append(decode("features", s.payload.to_bytes())),
        )

    def of(self, sensor):
        return [m for m in self.msgs if m["sensor"] == sensor]


def step(procs, n, u=None, seq=0):
    """Lockstep: put n commands (zero motion by default)."""
    for i in range(n):
        procs.client.put(
            procs.key("robot/command"),
            encode("command", t=0.0, seq=seq + i, source="test", u=np.asarray(u, float)),
        )


@pytest.fixture
def ultrasound(procs):
    procs.start("sim", "--scene", "ultrasound", "--mode", "realtime")
    for kind in ("camera", "force", "ultrasound", "tracker"):
        procs.start(kind, "--scene", "ultrasound", "--rate", "10")
    procs.connect()
    procs.wait_alive("router", "sim", "camera", "force", "ultrasound", "tracker")
    log = FeatureLog(procs)
    yield procs, log
    log.sub.undeclare()


@pytest.mark.slow
def test_every_ultrasound_sensor_publishes_features_at_its_rate(ultrasound):
    procs, log = ultrasound
    wait_for(
        lambda: all(len(log.of(s)) >= 6 for s in ("camera", "force", "ultrasound")),
        timeout=30,
        what="features from every sensor",
    )
    for sensor, names in (
        ("camera", ["omega"]),
        ("force", ["phi"]),
        ("ultrasound", ["mu"]),
        ("tracker", ["omega"]),
    ):
        msgs = log.of(sensor)
        assert msgs[0]["names"] == names
        ts = np.array([m.t for m in msgs])
        # 10 Hz in sim time: consecutive measurements 0.1 s apart (one control period slack)
        assert np.all(np.diff(ts) >= 0.1 - 1e-6) and np.median(np.diff(ts)) < 0.16
        assert all(m["state_seq"] > 0 for m in msgs)
    phi = np.array([m["y"][0] for m in log.of("force")])
    assert phi.mean() > 1.0  # the probe starts in contact
    ok, info = procs.query("sensors/force/info?format=json")
    assert ok and info["id"] == "force" and info["features"] == ["phi"]
    assert info["units"] == ["N"] and info["rate"] == 10.0 and "calibration" in info


@pytest.mark.slow
def test_relocating_the_camera_over_zenoh_bumps_its_calibration(ultrasound):
    procs, log = ultrasound
    wait_for(lambda: log.of("camera"), timeout=30, what="camera features")
    ok, info = procs.query("sensors/camera/info?format=json")
    calib = info["calibration"]["id"]
    ok, out = procs.query(
        "sensors/camera/control?format=json", json.dumps({"op": "relocate", "shift": [0, 0, 0.02]})
    )
    assert ok and out["announced"] is True
    n = len(log.msgs)
    wait_for(
        lambda: any(m["calibration"] != calib for m in log.msgs[n:] if m["sensor"] == "camera"),
        timeout=10,
        what="features with the new calibration",
    )
    ok, out = procs.query("sensors/camera/control?format=json", json.dumps({"op": "teleport"}))
    assert not ok and "op" in out["error"]
    ok, out = procs.query("sensors/camera/control?format=json", b"{not json")
    assert not ok and out["error"]


@pytest.mark.slow
def test_camera_and_tracker_are_interchangeable_on_the_beam(procs):
    procs.start("sim", "--scene", "beam", "--mode", "realtime")
    procs.start("camera", "--scene", "beam", "--rate", "10")
    procs.connect()
    procs.wait_alive("router", "sim", "camera")
    log = FeatureLog(procs)
    try:
        wait_for(lambda: len(log.of("camera")) >= 3, timeout=30, what="camera features")
        cam = np.array([m["y"] for m in log.of("camera")])
        procs.stop("camera")
        # The tracker takes the camera's place under the camera's id: nothing else changes.
        procs.start("tracker", "--scene", "beam", "--id", "camera", "--rate", "10")
        procs.wait_alive("camera")
        n = len(log.msgs)
        wait_for(lambda: len(log.msgs) >= n + 3, timeout=30, what="tracker features")
        new = log.msgs[n:]
        assert {m["names"] == ["kappa", "theta"] for m in new} == {True}
        assert {m["sensor"] for m in new} == {"camera"}
        ok, info = procs.query("sensors/camera/info?format=json")
        assert ok and info["kind"] == "tracker"
        trk = np.array([m["y"] for m in new])
        # the same beam at rest, seen two ways: within the camera's stated tolerance
        np.testing.assert_allclose(trk.mean(0), cam.mean(0), atol=0.3)
    finally:
        log.sub.undeclare()


def test_a_world_state_from_another_model_is_rejected_and_counted(procs):
    procs.start("tracker", "--scene", "beam")
    procs.connect()
    procs.wait_alive("router", "tracker")
    procs.client.put(
        procs.key("world/state"),
        encode(
            "world_state",
            t=0.0,
            seq=1,
            source="test",
            scene="beam",
            model="f" * 16,
            params={},
            qpos=np.zeros(3),
            qvel=np.zeros(3),
            sensordata={},
        ),
    )
    procs.client.put(procs.key("world/state"), b"\x93garbage")
    ok, info = wait_for(
        lambda: (
            (r := procs.query("sensors/tracker/info?format=json"))[1]["rejected_states"] >= 2 and r
        ),
        timeout=10,
        what="two rejected states",
    )
    assert ok and info["counts"]["published"] == 0


def test_a_sensor_behind_the_sim_measures_the_newest_world_state_not_a_backlog(procs):
    """A burst of 300 world states, faster than the tracker measures: each turn of its
    loop measures the newest that came and counts the rest as superseded, and its last
    features are of the burst's last state.  (A camera slower than the sim once measured
    its backlog in order, 134 periods behind, and the watchdog, which counts the loop's
    turns, restarted it every 30 s.)"""
    import mujoco

    from sensorimotor.scenes import make_scene

    procs.start("tracker", "--scene", "planar")
    procs.connect()
    procs.wait_alive("router", "tracker")
    seqs = []
    sub = procs.client.declare_subscriber(
        procs.key("sensors/tracker/features"),
        lambda s: seqs.append(decode("features", s.payload.to_bytes())["state_seq"]),
    )
    try:
        scene = make_scene("planar")
        mujoco.mj_forward(scene.model, scene.data)
        fields = scene.world_fields()  # (what the sim publishes, at its home pose)
        payloads = [
            encode("world_state", t=0.05 * k, seq=k, source="test", **fields) for k in range(1, 301)
        ]
        for p in payloads:
            procs.client.put(procs.key("world/state"), p)
        ok, info = wait_for(
            lambda: (
                (r := procs.query("sensors/tracker/info?format=json"))[1]["superseded_states"]
                + r[1]["counts"]["measured"]
                >= 300
                and r
            ),
            timeout=30,
            what="every world state measured or superseded",
        )
        wait_for(lambda: seqs and seqs[-1] == 300, 10, "the features of the last state")
    finally:
        sub.undeclare()
    assert ok and info["rejected_states"] == 0, info
    assert info["superseded_states"] > 0 and info["counts"]["measured"] < 300, info
    assert sorted(seqs) == seqs and len(seqs) == info["counts"]["measured"], seqs
