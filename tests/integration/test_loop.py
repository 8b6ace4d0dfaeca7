"""The closed loop over real Zenoh: sim, sensors, estimator and controller as processes,
driven and inspected from a plain Zenoh client on loopback, as a new user would."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest

from sensorimotor.messages import encode
from sensorimotor.scenes.beam import BeamScene
from tests.integration.conftest import ROOT, converged, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SENSORS = {"beam": ["camera"], "ultrasound": ["camera", "force", "ultrasound"]}


def start_stack(procs, scene, method="kalman", estimator_args=(), sensors=None):
    procs.start("sim", "--scene", scene, "--mode", "realtime")
    sensors = SENSORS[scene] if sensors is None else sensors
    for s in sensors:
        procs.start(s, "--scene", scene)
    procs.start("estimator", "--scene", scene, "--method", method, *estimator_args)
    procs.start("controller", "--scene", scene)
    procs.connect()
    procs.wait_alive("router", "sim", "estimator", "controller", *sensors, timeout=60)


def state(procs):
    ok, st = procs.query("controller/state?format=json")
    assert ok, st
    return st


def estimator(procs):
    ok, st = procs.query("estimator/state?format=json")
    assert ok, st
    return st


def adopt(procs, sensor: str) -> None:
    """The operator's half of a swap: ``sensor`` is part of the stack (both services)."""
    for key in ("estimator/control?format=json", "controller/control?format=json"):
        ok, out = procs.query(key, json.dumps({"op": "adopt", "sensor": sensor}))
        assert ok and out["new"], out


def test_beam_reaches_the_default_and_a_json_target_relocation_and_swap(procs):
    start_stack(procs, "beam")
    st = converged(procs)
    assert st["target"] == [-6.5, -0.3]
    # the initial error is at least 10× the camera's declared noise
    ok, info = procs.query("sensors/camera/info?format=json")
    assert st["initial_error_norm"] >= 10 * np.linalg.norm(info["noise"]["sigma"])
    e1 = estimator(procs)
    assert e1["method"] == "kalman" and e1["sensors"]["camera"]["updates"] > 10
    assert e1["jacobian"] != [[-100.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, -0.5]]  # it learned

    # A target put in JSON by a plain client
    procs.client.put(procs.key("controller/target"), json.dumps({"target": [-5.0, -0.2]}))
    wait_for(lambda: state(procs)["target"] == [-5.0, -0.2], what="the new target")
    converged(procs)

    # Relocate the camera: orbit 0.3 rad about the beam.  The features jump, the
    # estimator inflates that sensor's rows, and the loop re-converges.
    ok, out = procs.query(
        "sensors/camera/control?format=json",
        json.dumps({"op": "relocate", "rotate": [0, 0, 0.3], "about": [0.64, 0.0, 0.3]}),
    )
    assert ok, out
    wait_for(
        lambda: any(e["event"] == "recalibrated" for e in estimator(procs)["events"]),
        timeout=10,
        what="the recalibration event",
    )
    ev = [e for e in estimator(procs)["events"] if e["event"] == "recalibrated"]
    assert ev[0]["sensor"] == "camera" and ev[0]["inflated"]
    converged(procs)

    # Swap: stop the camera, start the tracker; the tracker takes over κ, θ (an
    # operator's act: it is adopted first, as `sensorimotor swap` does).
    adopt(procs, "tracker")
    procs.stop("camera")
    wait_for(lambda: state(procs)["status"] in ("holding", "stale"), timeout=10, what="a hold")
    procs.start("tracker", "--scene", "beam")
    procs.wait_alive("tracker")
    wait_for(
        lambda: estimator(procs)["owners"] == {"kappa": "tracker", "theta": "tracker"},
        timeout=20,
        what="the tracker's takeover",
    )
    converged(procs)
    e2 = estimator(procs)
    assert any(e["event"] == "takeover" and e["sensor"] == "tracker" for e in e2["events"])
    assert e2["updates"] > e1["updates"] and e2["sensors"]["tracker"]["updates"] > 0
    assert e2["sensors"]["camera"]["stale"] and e2["inflations"] >= 2


def test_ultrasound_reaches_the_default_and_a_json_target(procs):
    start_stack(procs, "ultrasound")
    st = converged(procs, fraction=0.05)
    assert st["names"] == ["mu", "phi", "omega"]
    procs.client.put(procs.key("controller/target"), json.dumps({"target": [190.0, 10.0, 0.03]}))
    wait_for(lambda: state(procs)["target"] == [190.0, 10.0, 0.03], what="the new target")
    converged(procs)
    e = estimator(procs)
    assert set(e["sensors"]) >= {"camera", "force", "ultrasound"}
    assert e["owners"] == {"mu": "ultrasound", "phi": "force", "omega": "camera"}
    assert all(e["sensors"][s]["updates"] > 10 for s in ("camera", "force", "ultrasound"))
    assert e["covariance"]  # the per-group covariance summary

    # An operator's jog along the elevation axis takes the inclusion out of the image
    # slice (±3 mm): μ is lost, the controller holds, then goes back to the last pose
    # where every feature was measured, and the loop converges again.  (In realtime the
    # sim applies the latest command of each period: the jog must outlast the
    # controller's own commands in some of them, so it is repeated until μ is lost.  A
    # whole 5 mm each: 1 mm jogs walked the probe to the slice's edge, where the last
    # pose with every feature measured was itself about to lose μ.  The retries get
    # 30 s: on a machine whose cores the parallel suite fills, the controller's commands
    # won every period for more than 10 s.)
    jog = np.array([0.0, 0.005, 0.0, 0.0, 0.0, 0.0])
    deadline = time.monotonic() + 30.0
    while "out of the slice" not in (state(procs)["reason"] or ""):
        assert time.monotonic() < deadline, "the jog never took the inclusion out of view"
        procs.client.put(
            procs.key("robot/command"), encode("command", t=0.0, seq=1, source="test", u=jog)
        )
        time.sleep(0.03)
    st = wait_for(
        lambda: (s := state(procs))["counts"]["recovering"] >= 1 and s,
        timeout=15,
        what="the controller to go back",
    )
    assert st["last_good_pose"] is not None
    converged(procs)


def test_switching_method_at_run_time_keeps_the_loop_going(procs):
    start_stack(procs, "beam", method="broyden")
    converged(procs)
    ok, out = procs.query(
        "estimator/control?format=json", json.dumps({"op": "switch", "method": "kalman"})
    )
    assert ok and out["from"] == "broyden" and out["method"] == "kalman"
    procs.client.put(procs.key("controller/target"), msgpack.packb({"target": [-5.0, -0.2]}))
    converged(procs)
    e = estimator(procs)
    assert e["method"] == "kalman" and e["switches"] == 1
    ok, out = procs.query(
        "estimator/control?format=json", json.dumps({"op": "switch", "method": "newton"})
    )
    assert not ok and "method" in out["error"]


def test_the_estimator_reloads_its_snapshot_after_a_restart(procs, tmp_path):
    snap = tmp_path / "estimator.msgpack"
    args = ("--snapshot", str(snap), "--snapshot-every", "0.5")
    start_stack(procs, "beam", estimator_args=args)
    converged(procs)
    before = estimator(procs)
    procs.stop("estimator")
    assert snap.exists()
    procs.start("estimator", "--scene", "beam", *args)
    procs.wait_alive("estimator")
    after = estimator(procs)
    assert after["snapshots"]["loaded"] == 1
    assert after["updates"] >= before["updates"]
    assert any(e["event"] == "restored" for e in after["events"])
    np.testing.assert_allclose(after["jacobian"], before["jacobian"], rtol=0.5, atol=5.0)
    procs.client.put(procs.key("controller/target"), json.dumps({"target": [-5.0, -0.2]}))
    converged(procs)


def test_malformed_payloads_are_rejected_counted_and_answered(procs):
    start_stack(procs, "beam")
    k = procs.key
    procs.client.put(k("sensors/camera/features"), b"\x00garbage")
    procs.client.put(
        k("estimator/jacobian"),
        encode(
            "jacobian",
            t=0.0,
            seq=1,
            source="x",
            method="m",
            features=["a"],
            names=["b"],
            jacobian=np.zeros((1, 1)),
            updates=0,
        ),
    )
    procs.client.put(k("controller/target"), json.dumps({"target": [1.0, 2.0, 3.0]}))
    procs.client.put(k("controller/target"), b'{"target": [1, NaN]}')
    # answered errors
    ok, out = procs.query("controller/target?format=json", json.dumps({"target": [1.0]}))
    assert not ok and "target" in out["error"]
    ok, out = procs.query("controller/control?format=json", json.dumps({"gian": 1}))
    assert not ok and "gian" in out["error"]
    ok, out = procs.query("estimator/control?format=json", json.dumps({"op": "explode"}))
    assert not ok and "op" in out["error"]
    ok, out = procs.query("estimator/control?format=json", b"\xc1")
    assert not ok
    st = wait_for(
        lambda: (s := state(procs))["rejected_messages"]["target"] >= 2 and s, what="rejections"
    )
    assert st["rejected_messages"]["jacobian"] >= 1 and st["counts"]["rejected_targets"] >= 2
    assert estimator(procs)["rejected_messages"]["features"] >= 1
    # the gains change at run time; and the loop still converges
    ok, out = procs.query("controller/control?format=json", json.dumps({"gain": 0.5}))
    assert ok and out["gains"]["gain"] == 0.5
    converged(procs)


def test_sensorimotor_up_runs_the_whole_stack_and_ctrl_c_stops_it(port):
    endpoint = f"tcp/127.0.0.1:{port}"
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            "--scene",
            "beam",
            "--router",
            endpoint,
            "--robot",
            "uptest",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**__import__("os").environ, "PYTHONPATH": f"{ROOT}:{ROOT / 'shared'}"},
    )
    from tests.integration.conftest import Procs

    p = Procs("uptest")
    p.endpoint = endpoint
    try:
        p.connect(timeout=30)
        p.wait_alive("router", "sim", "camera", "estimator", "controller", timeout=60)
        converged(p)
    finally:
        p.client.close()
        p.client = None
        up.send_signal(signal.SIGINT)
        out, _ = up.communicate(timeout=30)
    assert up.returncode == 0, out
    assert "[up] stopped:" in out
    for name in ("sim", "camera", "estimator", "controller", "router"):
        assert f"{name} (0)" in out, out[-2000:]  # every one exited cleanly


@pytest.mark.parametrize("method", ["distributed", "combined"])
def test_the_units_survive_relocation_swap_and_restore_over_zenoh(procs, tmp_path, method):
    """The paper's distributed estimation on the beam through every path that forgets:
    an announced relocation, a sensor swap, a snapshot saved and loaded.  (Each killed
    the estimator once: the units' forgetting factor shadowed forget(rows).)"""
    import time

    t0 = time.monotonic()
    snap = str(tmp_path / "estimator.msgpack")
    start_stack(procs, "beam", method=method, estimator_args=("--snapshot", snap))
    converged(procs)
    times = {"converged": time.monotonic() - t0}
    ok, out = procs.query(
        "sensors/camera/control?format=json",
        json.dumps({"op": "relocate", "rotate": [0, 0, 0.3], "about": [0.64, 0.0, 0.3]}),
    )
    assert ok, out
    t1 = time.monotonic()
    wait_for(
        lambda: any(e["event"] == "recalibrated" for e in estimator(procs)["events"]),
        timeout=10,
        what="the recalibration event",
    )
    converged(procs)
    times["relocated"] = time.monotonic() - t1
    adopt(procs, "tracker")
    procs.stop("camera")
    t2 = time.monotonic()
    procs.start("tracker", "--scene", "beam")
    procs.wait_alive("tracker", "estimator")
    wait_for(
        lambda: estimator(procs)["owners"] == {"kappa": "tracker", "theta": "tracker"},
        timeout=20,
        what="the tracker's takeover",
    )
    converged(procs)
    times["swapped"] = time.monotonic() - t2
    for op in ("save", "load"):
        ok, out = procs.query("estimator/control?format=json", json.dumps({"op": op}))
        assert ok and out["op"] == op, out
    e = estimator(procs)
    assert e["method"] == method and e["snapshots"]["loaded"] == 1
    assert e["counters"]["unreached"] == 0  # the box covers where the beam went
    assert procs.procs["estimator"].poll() is None  # alive throughout
    converged(procs)
    print(f"{method}: seconds to converge {times}")
    # a unit's own Jacobian, asked for at its centre (in feature units: × the scale; the
    # units in the same reply, as they learn between replies)
    k = 7
    at = ",".join(repr(v) for v in e["units"]["centres"][k])
    ok, out = procs.query(f"estimator/state?format=json;x={at}")
    assert ok and out["at"]["unit"] == k and out["at"]["x"] == e["units"]["centres"][k]
    scale = np.asarray(BeamScene.feature_set().scale)[:, None]
    unit = np.asarray(out["units"]["jacobians"][k]) * scale
    np.testing.assert_allclose(out["at"]["jacobian"], unit, rtol=1e-12)
    for bad in ("1,2,3", "1,2,3,nan", "a,b,c,d"):
        ok, out = procs.query(f"estimator/state?format=json;x={bad}")
        assert not ok and out["error"].startswith("x: expected"), out
    assert procs.procs["estimator"].poll() is None
