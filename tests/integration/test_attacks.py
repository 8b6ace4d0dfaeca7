"""The single-message kills an attack on the landed tree found (issue 24), each sent to a
running stack: each is refused by name, and every service goes on, in the same process.

The stack is the planar arm in lockstep (its tracker, Kalman estimator with a snapshot
folder, controller); the ultrasound cases run a sim of their own.  ``f(names, y, cal)``
is a features message for the newest robot state + 1, stamped as the tracker's.
"""

from __future__ import annotations

import json
import os
import time

import msgpack
import numpy as np
import pytest
import zenoh

from sensorimotor import arrays
from sensorimotor.logic.fusion import Fusion
from sensorimotor.messages import decode, encode
from tests.harness import LocalStack, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SERVICES = ("sim", "tracker", "estimator", "controller")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("snapshots")


@pytest.fixture(scope="module")
def stack(folder):
    s = LocalStack("attack")
    s.start("router")
    s.start("sim", "--scene", "planar", "--mode", "lockstep")
    s.start("tracker", "--scene", "planar")
    s.start("estimator", "--scene", "planar", "--snapshot", str(folder / "estimator.msgpack"))
    s.start("controller", "--scene", "planar", "--state-file", str(folder / "controller.state"))
    try:
        s.connect()
        s.wait_alive(*SERVICES, timeout=40)
        wait_for(lambda: controller(s)["features"] is not None, 40, "the loop running")
        yield s
    finally:
        s.close()


def controller(stack) -> dict:
    return stack.query("controller/state?format=json")[1]


def estimator(stack) -> dict:
    return stack.query("estimator/state?format=json")[1]


def pids(stack) -> dict[str, int]:
    return {n: stack.procs[n].pid for n in SERVICES}


def alive_and_same(stack, before: dict[str, int]) -> None:
    """Every service still runs, in the same process, and answers."""
    for name in SERVICES:
        assert stack.procs[name].poll() is None, stack.output()
    assert pids(stack) == before
    assert stack.query("estimator/state?format=json")[0]
    assert stack.query("controller/state?format=json")[0]
    assert stack.query("sim/control?format=json", b'{"op": "status"}')[0]


def newest_state(stack) -> tuple[int, str]:
    got = []
    sub = stack.client.declare_subscriber(
        stack.key("robot/state"), lambda s: got.append(decode("robot_state", s.payload.to_bytes()))
    )
    try:
        wait_for(lambda: got, 10, "a robot state")
    finally:
        sub.undeclare()
    return got[-1].seq, got[-1]["boot"]


def features(stack, names, y, cal="tracker:0", sigma=None) -> bytes:
    seq, boot = newest_state(stack)
    return encode(
        "features",
        t=0.0,
        seq=10**6,
        source="tracker",
        validate=False,
        sensor="tracker",
        modality="points",
        names=names,
        y=np.asarray(y, dtype=float),
        sigma=np.full(len(names), 0.5) if sigma is None else sigma,
        calibration=cal,
        state_seq=seq + 1,
        reason=None,
        boot=boot,
    )


def rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_1_an_overflowing_target_is_refused_and_never_kept(stack, folder):
    before, target = pids(stack), controller(stack)["target"]
    stack.client.put(stack.key("controller/target"), json.dumps({"target": [0, 1e308]}))
    ok, out = stack.query("controller/target?format=json", json.dumps({"target": [0, 1e308]}))
    assert not ok and "target: v1 beyond 1e+06 times the feature's scale" in out["error"], out
    time.sleep(1.0)
    alive_and_same(stack, before)
    assert controller(stack)["target"] == target
    if (folder / "controller.state").exists():
        assert b"1e+308" not in (folder / "controller.state").read_bytes()


def test_2_a_measurement_that_overflows_the_law_holds_the_robot_not_the_controller(stack):
    before = pids(stack)
    errors = controller(stack)["counts"]["errors"]
    for _ in range(3):
        stack.client.put(
            stack.key("sensors/tracker/features"), features(stack, ["u1", "v1"], [0, 1.7e308])
        )
        time.sleep(0.2)
    wait_for(lambda: controller(stack)["counts"]["errors"] > errors, 10, "the hold counted")
    alive_and_same(stack, before)


def test_3_a_feature_named_twice_is_refused_by_the_estimator(stack):
    before = pids(stack)
    rejected = estimator(stack)["rejected_messages"]["features"]
    for _ in range(2):
        stack.client.put(
            stack.key("sensors/tracker/features"), features(stack, ["u1", "u1"], [1, 2], "evil")
        )
    wait_for(
        lambda: estimator(stack)["rejected_messages"]["features"] >= rejected + 2,
        10,
        "both refused",
    )
    alive_and_same(stack, before)


def test_5_a_method_with_unbounded_work_is_refused_at_once(stack):
    before = pids(stack)
    t0 = time.monotonic()
    ok, out = stack.query(
        "estimator/control?format=json",
        json.dumps(
            {
                "op": "switch",
                "method": "parametric",
                "params": {"solver": "gradient", "iterations": 1e9},
            }
        ),
    )
    assert time.monotonic() - t0 < 3.0
    assert not ok and "params.iterations: expected 1 to 1000" in out["error"], out
    assert estimator(stack)["method"] == "kalman"
    alive_and_same(stack, before)


def _crafted(folder, name: str, change) -> str:
    snap = Fusion("planar", "kalman").snapshot()
    change(snap)
    (folder / name).write_bytes(msgpack.packb(snap, use_bin_type=True))
    return name


def _huge(snap):
    X = arrays.decode("X", snap["estimator"]["arrays"]["X"])
    snap["estimator"]["arrays"]["X"] = arrays.encode(np.full_like(X, 1.7e308))


def _nonexistent(snap):
    snap["method"] = "nonexistent"


def test_6_crafted_snapshots_are_refused_and_saves_have_a_quota(stack, folder):
    before = pids(stack)
    cases = {
        _crafted(folder, "huge", _huge): "its Jacobian is not finite in feature units",
        _crafted(folder, "nonexistent", _nonexistent): "snapshot.method: expected one of",
    }
    units = Fusion("planar", "distributed").snapshot()
    units["estimator"]["config"]["centres"] = np.zeros((60_000, 2)).tolist()
    (folder / "units").write_bytes(msgpack.packb(units, use_bin_type=True))
    cases["units"] = "centres: 60000 units, expected 1 to 20000"
    outside = folder.parent / "outside.msgpack"
    outside.write_bytes((folder / "huge").read_bytes())
    os.symlink(outside, folder / "link")
    cases["link"] = "a symbolic link, not read"
    rss = rss_mb(stack.procs["estimator"].pid)
    for name, why in cases.items():
        t0 = time.monotonic()
        ok, out = stack.query(
            "estimator/control?format=json", json.dumps({"op": "load", "path": name})
        )
        assert not ok and why in out["error"], (name, out)
        assert time.monotonic() - t0 < 5.0, name
    assert rss_mb(stack.procs["estimator"].pid) < rss + 100
    assert estimator(stack)["method"] == "kalman"
    saved = 0
    for i in range(40):
        ok, out = stack.query(
            "estimator/control?format=json", json.dumps({"op": "save", "path": f"s{i}"})
        )
        saved += ok
        assert ok or "at most one save a 1 s" in out["error"], out
    assert 1 <= saved <= 3, saved
    alive_and_same(stack, before)


def test_7_a_sensor_that_is_not_part_of_the_stack_takes_nothing_over(stack):
    """A client declares alive/rogue, answers its info with the scene's other feature
    set (4 features), and streams them: the estimator and the controller ignore it."""
    before = pids(stack)
    seq, boot = newest_state(stack)
    info = {"id": "rogue", "kind": "tracker", "features": ["u1", "v1", "u2", "v2"]}

    def answer(query):
        query.reply(stack.key("sensors/rogue/info"), json.dumps(info))

    rogue = zenoh.open(_conf(stack))
    try:
        token = rogue.liveliness().declare_token(stack.key("alive/rogue"))
        q = rogue.declare_queryable(stack.key("sensors/rogue/info"), answer)
        for i in range(40):
            seq, boot = newest_state(stack)
            rogue.put(
                stack.key("sensors/rogue/features"),
                encode(
                    "features",
                    t=0.0,
                    seq=i + 1,
                    source="rogue",
                    sensor="rogue",
                    modality="points",
                    names=["u1", "v1", "u2", "v2"],
                    y=np.array([100.0, 100.0, 200.0, 200.0]),
                    sigma=np.full(4, 0.5),
                    calibration="rogue",
                    state_seq=seq,
                    boot=boot,
                ),
            )
            time.sleep(0.05)
        e, c = estimator(stack), controller(stack)
        assert e["features"] == ["u1", "v1"], e["features"]
        assert "rogue" not in e["sensors"]
        assert e["roster"]["strangers"].get("rogue", 0) > 0
        assert c["roster"]["strangers"].get("rogue", 0) > 0
        assert c["names"] == ["u1", "v1"]
        q.undeclare()
        token.undeclare()
    finally:
        rogue.close()
    alive_and_same(stack, before)


def _numbers(tree) -> list[float]:
    if isinstance(tree, dict):
        return [v for x in tree.values() for v in _numbers(x)]
    if isinstance(tree, list):
        return [v for x in tree for v in _numbers(x)]
    return [float(tree)] if isinstance(tree, int | float) and not isinstance(tree, bool) else []


def _conf(stack):
    from tests.harness import client_config

    return client_config(stack.endpoint)


def test_8_memory_bombs_are_refused_before_they_are_kept(stack):
    before = pids(stack)
    rss = {n: rss_mb(stack.procs[n].pid) for n in ("estimator", "controller")}
    many = [f"n{i}" for i in range(200_000)]
    for _ in range(8):
        stack.client.put(
            stack.key("sensors/tracker/features"), features(stack, many, np.zeros(len(many)))
        )
    for _ in range(50):
        stack.client.put(
            stack.key("sensors/tracker/features"),
            features(stack, ["u1", "v1"], [340.0, 170.0], cal="x" * (1 << 20)),
        )
    time.sleep(2.0)
    t0 = time.monotonic()
    ok, _ = stack.query("controller/state?format=json")
    assert ok and time.monotonic() - t0 < 2.0
    raw = next(iter(stack.client.get(stack.key("estimator/state"), timeout=5.0))).ok.payload
    assert len(raw.to_bytes()) < 1 << 20
    for n, mb in rss.items():
        assert rss_mb(stack.procs[n].pid) < mb + 60, (n, mb, rss_mb(stack.procs[n].pid))
    alive_and_same(stack, before)


def test_9_absurd_requests_are_refused(stack):
    before = pids(stack)
    for body, why in (
        ({"op": "relocate", "rotate": [1e308, 0, 0]}, "rotate: expected a length of at most 6.28"),
        ({"op": "relocate", "shift": [1.7e308, 0, 0]}, "shift: expected a length of at most 10"),
    ):
        ok, out = stack.query("sensors/tracker/control?format=json", json.dumps(body))
        assert not ok and why in out["error"], out
    ok, info = stack.query("sensors/tracker/info?format=json")
    assert ok and np.isfinite(_numbers(info["calibration"])).all(), info["calibration"]
    # the sim/jacobian flood of 3 MB requests: refused before they queue
    rss = rss_mb(stack.procs["sim"].pid)
    big = b"x" * (3 << 20)
    for _ in range(50):
        replies = list(stack.client.get(stack.key("sim/jacobian"), payload=big, timeout=2.0))
        assert replies and all(r.ok is None for r in replies)
        assert b"more than the 65536 a request may carry" in replies[0].err.payload.to_bytes()
    assert rss_mb(stack.procs["sim"].pid) < rss + 60
    status = stack.query("sim/control?format=json", b'{"op": "status"}')[1]
    assert status["oversized"] >= 50
    # one wildcard control query may not reset every service at once
    t_before = stack.query("sim/control?format=json", b'{"op": "status"}')[1]["t"]
    replies = list(
        stack.client.get(stack.key("*/control"), payload=b'{"op": "reset"}', timeout=5.0)
    )
    assert replies and all(r.ok is None for r in replies)
    assert all(b"not through the wildcard" in r.err.payload.to_bytes() for r in replies)
    assert stack.query("sim/control?format=json", b'{"op": "status"}')[1]["t"] >= t_before
    alive_and_same(stack, before)


@pytest.fixture(scope="module")
def ultrasound():
    s = LocalStack("attack-us")
    s.start("router")
    s.start("sim", "--scene", "ultrasound", "--mode", "lockstep")
    try:
        s.connect()
        s.wait_alive("sim", timeout=40)
        yield s
    finally:
        s.close()


@pytest.mark.parametrize(
    ("params", "why"),
    [
        ({"indentation": 0.3}, "params.indentation: expected 0.00015 to 0.06"),
        ({"tissue_stiffness": 1e300}, "params.tissue_stiffness: expected 150 to 60000"),
    ],
)
def test_4_scene_parameters_out_of_reach_are_refused_and_the_truth_still_answers(
    ultrasound, params, why
):
    pid = ultrasound.procs["sim"].pid
    ok, out = ultrasound.query(
        "sim/control?format=json", json.dumps({"op": "set", "params": params})
    )
    assert not ok and why in out["error"], out
    ok, truth = ultrasound.query("sim/jacobian?format=json")
    assert ok and np.isfinite(truth["jacobian"]).all()
    assert ultrasound.procs["sim"].poll() is None and ultrasound.procs["sim"].pid == pid
    ok, status = ultrasound.query("sim/control?format=json", b'{"op": "status"}')
    assert status["params"]["tissue_stiffness"] == 3000.0 and status["instabilities"] == 0


def test_a_snapshot_whose_last_start_did_not_survive_is_moved_aside(tmp_path):
    """Whatever made it fatal: the marker of a restore that never ended its trial."""
    snap = tmp_path / "estimator.msgpack"
    snap.write_bytes(msgpack.packb(Fusion("planar", "kalman").snapshot(), use_bin_type=True))
    (tmp_path / "estimator.msgpack.loading").write_text("1234")
    s = LocalStack("probation")
    try:
        s.start("router")
        s.start("estimator", "--scene", "planar", "--snapshot", str(snap))
        s.connect()
        s.wait_alive("estimator", timeout=40)
        wait_for(lambda: "did not survive" in s.log_of("estimator"), 20, "the warning")
        e = s.query("estimator/state?format=json")[1]
        assert e["snapshots"]["loaded"] == 0
        assert any(p.name.startswith("estimator.msgpack.bad-") for p in tmp_path.iterdir())
        assert not (tmp_path / "estimator.msgpack.loading").exists()
    finally:
        s.close()
